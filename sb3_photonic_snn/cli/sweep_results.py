"""A finished sweep's table (``results.csv``, ``results.md``, ``results.json``) and its Fig. 5-style plots."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from sb3_photonic_snn.cli.config import ConfigError


def configurations(sweep, trials: list[dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    """The trials grouped by their grid labels (one group per configuration, its seeds inside)."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for t in trials:
        groups[tuple(t[key] for key in sweep.grid)].append(t)
    return in_file_order(sweep, list(sweep.grid), groups)


def in_file_order(sweep, keys: list[str], groups: dict[tuple, Any]) -> dict[tuple, Any]:
    """``groups`` keyed by the labels of grid ``keys``, sorted as the sweep file lists the labels (not
    by their text: "128" after "16" and "64")."""
    order = [list(sweep.grid[k]) for k in keys]
    return dict(
        sorted(groups.items(), key=lambda item: [o.index(v) for o, v in zip(order, item[0], strict=True)])
    )


def _mean_std(values: list[float]) -> tuple[float, float] | None:
    return (float(np.mean(values)), float(np.std(values))) if values else None


def rows(sweep, trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for labels, group in configurations(sweep, trials).items():
        reached = [t["steps_to_threshold"] for t in group if t.get("steps_to_threshold") is not None]
        out.append(
            {
                **{sweep.axis(k): v for k, v in zip(sweep.grid, labels, strict=True)},
                "seeds": sorted(t["seed"] for t in group),
                "final_reward": _mean_std([t["final_reward"] for t in group]),
                "best_reward": _mean_std([t["best_reward"] for t in group]),
                "steps_to_threshold": _mean_std(reached),
                "reached_threshold": f"{len(reached)} of {len(group)}",
                "wall_s": _mean_std([t["wall_s"] for t in group]),
            }
        )
    return out


def _fmt(value: Any, digits: int = 0) -> str:
    if isinstance(value, tuple):
        return f"{value[0]:.{digits}f} +- {value[1]:.{digits}f}"
    return "-" if value is None else str(value)


def write_results(
    sweep,
    trials: list[dict[str, Any]],
    failed: int,
    wall: float,
    out: Path,
    wall_label: str = "sweep wall time",
) -> dict[str, Any]:
    table = rows(sweep, trials)
    axes = [sweep.axis(k) for k in sweep.grid]
    cols = [
        *axes,
        "seeds",
        "final_reward",
        "best_reward",
        "steps_to_threshold",
        "reached_threshold",
        "wall_s",
    ]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in table:
            w.writerow([_fmt(r[c], 1) if isinstance(r[c], tuple) else r[c] for c in cols])
    thr = (
        f" (threshold {sweep.threshold:g}, moving average of {sweep.window} episodes)"
        if sweep.threshold is not None
        else ""
    )
    head = [
        f"# Sweep {sweep.name}: {sweep.env}, {sweep.pipeline}, {sweep.n_timesteps:,} steps, "
        f"seeds {sweep.seeds}",
        "",
        f"{len(trials)} of {sweep.total_trials} trials finished, {failed} failed; {wall_label} {wall:.0f} s. "
        "Rewards: mean +- std "
        f"over seeds of the deterministic evaluation every {sweep.eval_freq} steps; steps to threshold{thr}.",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    body = ["| " + " | ".join(_fmt(r[c]) for c in cols) + " |" for r in table]
    plots = [str(curves(sweep, trials, key, out)) for key in sweep.grid]
    md = [*head, *body, "", *(f"![{Path(p).stem}]({Path(p).name})" for p in plots), ""]
    (out / "results.md").write_text("\n".join(md))
    result = {"sweep": sweep.name, "trials": len(trials), "of": sweep.total_trials, "failed": failed}
    result |= {"wall_s": wall, "rows": table}
    (out / "results.json").write_text(json.dumps({**result, "runs": trials}, indent=1, default=str))
    print("\n".join([*head[4:], *body]))
    print(f"table and plots: {out}")
    return {**result, "plots": plots}


def curves(sweep, trials: list[dict[str, Any]], key: str, out: Path) -> Path:
    """Evaluation reward against steps, a line per value of ``key`` (mean over seeds, band: +- std),
    one panel per combination of the other grid keys."""
    from sb3_photonic_snn.cli import plots

    others = [k for k in sweep.grid if k != key]
    panels: dict[tuple, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for t in trials:
        panels[tuple(t[k] for k in others)][t[key]].append(t)
    data = {}
    for panel, lines in in_file_order(sweep, others, panels).items():
        title = ", ".join(f"{sweep.axis(k)}={v}" for k, v in zip(others, panel, strict=True)) or sweep.env
        data[title] = {label: _band(lines[label]) for label in sweep.grid[key] if label in lines}
    path = out / f"curves_{sweep.axis(key)}.png"
    return plots.band_panels(data, sweep.axis(key), path, f"{sweep.env}: reward per {sweep.axis(key)}")


def _band(group: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = min(len(t["eval_steps"]) for t in group)
    steps = np.asarray(group[0]["eval_steps"][:n])
    values = np.asarray([t["eval_means"][:n] for t in group])
    return steps, values.mean(axis=0), values.std(axis=0)


def included_trials(sweep, paths: list[str]) -> list[dict[str, Any]]:
    """The trials of earlier sweeps of this grid, read from their ``results.json`` (``runs``): slices of
    the grid run apart (another machine, another session, a store that is gone).  Every run must carry
    grid labels and a seed this sweep file knows."""
    keys, trials = [*sweep.grid, "seed"], []
    for path in paths:
        try:
            runs = json.loads(Path(path).read_text())["runs"]
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ConfigError(f"--include {path}: not a sweep's results.json ({err})") from err
        for run in runs:
            labels = {k: run.get(k) for k in keys}
            unknown = [k for k in sweep.grid if labels[k] not in sweep.grid[k]]
            if unknown or labels["seed"] not in sweep.seeds:
                raise ConfigError(
                    f"--include {path}: a run with {labels} is not in the grid of {sweep.name} "
                    f"(grid key(s) {unknown or ['seed']}): was it a different sweep?"
                )
            trials.append(run)
    return trials


def merged(sweep, trials: list[dict[str, Any]], included: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """This sweep's trials and the included ones; a configuration and seed found twice is an error."""
    keys = [*sweep.grid, "seed"]
    seen: set[tuple] = set()
    for t in [*trials, *included]:
        point = tuple(t[k] for k in keys)
        if point in seen:
            raise ConfigError(f"the trial {dict(zip(keys, point, strict=True))} is there twice (--include)")
        seen.add(point)
    return [*trials, *included]


def stored_trials(path: Path, keys: list[str]) -> tuple[list[dict[str, Any]], int, float]:
    """The finished trials Ray has stored in an experiment folder (each trial folder's last reported
    result and its parameters), the number that failed, and the time from the first one's start to the
    last one's end: the table of a sweep that is still running, or was killed."""
    trials, failed, spans = [], 0, []
    for folder in sorted(p for p in Path(path).iterdir() if p.is_dir()):
        result, params_file = folder / "result.json", folder / "params.json"
        lines = result.read_text().splitlines() if result.is_file() else []
        if not lines or not params_file.is_file():  # running, pending, or failed (Ray's error.txt)
            failed += (folder / "error.txt").is_file()
            continue
        metrics, params = json.loads(lines[-1]), json.loads(params_file.read_text())
        missing = [k for k in keys if k not in params]
        if missing:
            raise ConfigError(f"trial {folder.name} has no {missing}: was the sweep file's grid changed?")
        trials.append({**{k: params[k] for k in keys}, **metrics})
        spans += [metrics["timestamp"] - metrics["time_total_s"], metrics["timestamp"]]
    return trials, failed, (max(spans) - min(spans)) if spans else 0.0
