"""Matplotlib figures shared by the CLIs and benchmarks (headless: the Agg backend)."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def _steps_axis(ax, label: str = "environment steps") -> None:
    """An x axis of counts (environment steps), ticks as 150k, 1M (full numbers run into each other)."""
    from matplotlib.ticker import EngFormatter

    ax.set_xlabel(label)
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))


def _save(fig, path: str | Path, dpi: int = 120) -> Path:
    """Lay out, write and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return Path(path)


def similarity_curve(
    curves: dict[str, tuple[list[int], list[float]]],
    path: str | Path,
    xlabel: str,
    title: str,
    final: float | None = None,
    boundaries: list[int] | None = None,
) -> Path:
    """Cosine similarity against iterations or measurements, one line per label; ``final`` marks the
    result's own figure at the end (the best setting re-measured, which the title states), ``boundaries``
    where one tile's calibration ends and the next begins."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for label, (x, y) in curves.items():
        ax.plot(x, y, label=label, lw=1.4)
    for b in boundaries or []:
        ax.axvline(b, color="0.6", lw=0.6, ls=":")
    if final is not None and curves:
        last_x = max(x[-1] for x, _ in curves.values() if len(x))
        ax.plot([last_x], [final], "r*", ms=12, label=f"result: {final:.4f}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("cosine similarity (1 = the target up to a scale)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if len(curves) > 1 or final is not None:
        ax.legend(fontsize=8)
    return _save(fig, path)


def calibration_curve(cal: Any, path: str | Path, what: str) -> Path:
    """A calibration's cosine against the measurements it took, titled with what the curve shows: one
    chip's steps and its result (the best setting re-measured, starred), or a tiled layer's tiles in
    turn (dotted lines between them) and the whole layer's cosine."""
    tiles = cal.tiles or []
    xlabel = "measurements (input vectors sent through the chip)"
    if tiles:
        import numpy as np

        ends = list(itertools.accumulate(t["n_measurements"] for t in tiles))[:-1]
        x, y = np.asarray(cal.measurements_history, float), np.asarray(cal.cosine_history, float)
        cuts = np.searchsorted(x, ends, side="right")  # a gap between tiles: no line joins two of them
        x, y = np.insert(x, cuts, ends), np.insert(y, cuts, np.nan)
        curve = {"each tile's cosine, the tiles calibrated in turn": (list(x), list(y))}
        title = f"{what} on {len(tiles)} tiles: the whole layer's cosine {cal.cosine:.4f}"
        return similarity_curve(curve, path, xlabel, title, boundaries=ends)
    curve = {"one reading of the setting at each step": (cal.measurements_history, cal.cosine_history)}
    title = f"{what}: cosine {cal.cosine:.4f} (the best setting, re-measured)"
    return similarity_curve(curve, path, xlabel, title, final=cal.cosine)


def reward_bars(rows: dict[str, tuple[float, float]], path: str | Path, title: str) -> Path:
    """Mean +- std of episode returns, one bar per label."""
    fig, ax = plt.subplots(figsize=(6, 4))
    labels = list(rows)
    means = [rows[k][0] for k in labels]
    stds = [rows[k][1] for k in labels]
    ax.bar(
        labels,
        means,
        yerr=stds,
        capsize=6,
        color=["tab:blue", "tab:red", "tab:orange", "tab:green"][: len(labels)],
    )
    ax.set_ylabel("episode return (mean +- std)")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def deviation_bars(rows: dict[str, dict[str, float]], path: str | Path) -> Path:
    """Action deviation (mean, p95, max, percent of the action range) per comparison."""
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 4))
    keys = ("mean_pct", "p95_pct", "max_pct")
    x = np.arange(len(keys))
    width = 0.8 / max(len(rows), 1)
    for i, (label, dev) in enumerate(rows.items()):
        ax.bar(x + i * width, [dev[k] for k in keys], width, label=label)
    ax.set_xticks(x + width * (len(rows) - 1) / 2, ["mean", "95th percentile", "max"])
    ax.set_ylabel("action deviation (% of the action range)")
    values = [dev[k] for dev in rows.values() for k in keys if dev[k] > 0]
    if values and max(values) / min(values) > 30:  # spans decades: a log axis shows the small ones
        ax.set_yscale("log")
        ax.set_ylabel("action deviation (% of the action range, log scale)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def error_histogram(errors, mean: float, std: float, path: str | Path, title: str) -> Path:
    """Histogram of normalized MZI-layer output errors with the fitted normal density."""
    import numpy as np

    fig, ax = plt.subplots(figsize=(6, 4))
    flat = np.asarray(errors).ravel()
    ax.hist(flat, bins=60, density=True, alpha=0.6, color="tab:blue", label="measured")
    if std > 0:
        xs = np.linspace(flat.min(), flat.max(), 300)
        ax.plot(
            xs,
            np.exp(-0.5 * ((xs - mean) / std) ** 2) / (std * np.sqrt(2 * np.pi)),
            "r-",
            label=f"normal fit: mean {mean:.3g}, std {std:.3g}",
        )
    ax.set_xlabel("(y_hw - y_sw) / software range of the channel")
    ax.set_ylabel("density")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def channel_traces(software, hardware, path: str | Path, channels: int = 4, samples: int = 200) -> Path:
    """Target (software) vs measured (hardware) output of the first channels over the states."""
    import numpy as np

    sw, hw = np.asarray(software)[:samples], np.asarray(hardware)[:samples]
    channels = min(channels, sw.shape[1])
    fig, axes = plt.subplots(channels, 1, figsize=(9, 1.9 * channels), sharex=True)
    axes = np.atleast_1d(axes)
    for c, ax in enumerate(axes):
        ax.plot(sw[:, c], color="black", lw=1.0, label="software (target)")
        ax.plot(hw[:, c], color="tab:red", lw=0.9, alpha=0.8, label="hardware (measured)")
        ax.set_ylabel(f"ch {c}")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("input vector (state x time step)")
    return _save(fig, path, dpi=110)


def heater_histogram(per_control_mw, naive_mean_mw: float, path: str | Path) -> Path:
    """Heater power per control, with its mean and the naive setting's expected mean."""
    import numpy as np

    fig, ax = plt.subplots(figsize=(6.4, 4))
    ax.hist(per_control_mw, bins=30, color="tab:orange", alpha=0.8, label="programmed controls")
    ax.axvline(float(np.mean(per_control_mw)), color="tab:red", lw=1.6, label="programmed mean")
    ax.axvline(naive_mean_mw, color="k", ls="--", lw=1.4, label="naive setting, expected mean")
    ax.set_xlabel("heater power per control (mW)")
    ax.set_ylabel("controls")
    ax.set_title(f"Heaters: {np.sum(per_control_mw) / 1e3:.3f} W in all")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def figure4(curve, mapping, errors, traces, path: str | Path, title: str, channels: int = 3) -> Path:
    """The paper's Fig. 4 layout: (a) pre-training and (c) co-training reward (raw and moving average,
    split at the mapping step), (b) the mapping curve, (d) the L2 error distribution with its normal fit,
    (e) chip against target traces with a zoomed inset.  Arguments: ``curve = (steps, rewards, average,
    mapped_at)``, ``mapping = (measurements, cosines, final cosine)``, ``errors = (values, mean, std)``,
    ``traces = (target, chip)``."""
    import numpy as np

    steps, rewards, average, split = curve
    fig = plt.figure(figsize=(15, 8))
    grid = fig.add_gridspec(2, 3)
    for col, (label, mask) in enumerate(
        [("(a) pre-training (software)", steps <= split), ("(c) co-training (L2 on the chip)", steps > split)]
    ):
        ax = fig.add_subplot(grid[0, 2 * col])
        dots = "." if mask.sum() < 50 else None
        ax.plot(steps[mask], rewards[mask], color="0.7", lw=0.8, marker=dots, label="episode return")
        ax.plot(steps[mask], average[mask], color="tab:blue", lw=1.6, label="moving average")
        ax.set(title=label, ylabel="episode return")
        _steps_axis(ax)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[0, 1])
    measurements, cosines, final = mapping
    ax.plot(measurements, cosines, color="tab:green", lw=1.4)
    ax.set(title=f"(b) mapping: final cosine {final:.4f}", ylabel="cosine")
    _steps_axis(ax, "measurements")
    ax.grid(alpha=0.3)
    values, mean, std = errors
    flat = np.asarray(values).ravel()
    ax = fig.add_subplot(grid[1, 0])
    ax.hist(flat, bins=80, density=True, alpha=0.6, color="tab:blue")
    if std > 0:
        xs = np.linspace(flat.min(), flat.max(), 300)
        pdf = np.exp(-0.5 * ((xs - mean) / std) ** 2) / (std * np.sqrt(2 * np.pi))
        ax.plot(xs, pdf, "r-", label=f"normal fit: mean {mean:.3g}, std {std:.3g}")
        ax.legend(fontsize=8)
    ax.set(title=f"(d) L2 output error, {flat.size} values", xlabel="(chip - target) / channel range")
    _traces(fig.add_subplot(grid[1, 1:]), *traces, channels)
    fig.suptitle(title)
    return _save(fig, path, dpi=110)


def _traces(ax, target, chip, channels: int, samples: int = 240, zoom: int = 30) -> None:
    import numpy as np

    target, chip = np.asarray(target)[:samples], np.asarray(chip)[:samples]
    inset = ax.inset_axes([0.68, 0.62, 0.3, 0.35])
    for c in range(min(channels, target.shape[1])):
        offset = 3 * c * max(float(np.ptp(target)), 1e-9) / 2
        for a, n in ((ax, samples), (inset, zoom)):
            a.plot(target[:n, c] + offset, color="black", lw=1.0, label="target" if c == 0 else None)
            a.plot(chip[:n, c] + offset, color="tab:red", lw=0.8, ls="--", label="chip" if c == 0 else None)
    inset.set_title(f"first {zoom}", fontsize=7)
    inset.tick_params(labelsize=6)
    ax.indicate_inset_zoom(inset, edgecolor="0.5")
    ax.set(
        title=f"(e) chip vs target, {min(channels, target.shape[1])} channels (offset)", xlabel="input vector"
    )
    ax.legend(fontsize=8, loc="upper left")


def learning_curve(curve, evaluations, split: int | None, path: str | Path, title: str) -> Path:
    """Training episodes (``curve``: steps, returns, moving average, window) against steps, with the
    evaluations (``evaluations``: steps, mean, std; or None) and the mapping step (``split``)."""
    steps, rewards, average, window = curve
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    ax.plot(steps, rewards, ".", ms=2.5, color="0.6", label="training episode")
    ax.plot(steps, average, lw=1.6, label=f"moving average ({window} episodes)")
    if evaluations is not None and len(evaluations[0]):
        t, mean, std = evaluations
        ax.errorbar(t, mean, yerr=std, fmt="o-", ms=3.5, lw=1.2, capsize=2, label="evaluation (mean, std)")
    if split is not None:
        ax.axvline(split, color="k", ls="--", lw=1, label="L2 mapped onto the chip")
    _steps_axis(ax)
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def band_panels(panels: dict, axis: str, path: str | Path, title: str) -> Path:
    """``panels``: {panel title: {line label: (steps, mean, std)}}, side by side, a band of +- std."""
    n = max(len(panels), 1)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n + 1, 3.8), squeeze=False, sharey=True)
    for ax, (name, lines) in zip(axes[0], panels.items(), strict=False):
        for label, (steps, mean, std) in lines.items():
            ax.plot(steps, mean, lw=1.5, label=f"{axis}={label}")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set_title(name, fontsize=9)
        _steps_axis(ax)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("evaluation reward")
    fig.suptitle(title)
    return _save(fig, path)
