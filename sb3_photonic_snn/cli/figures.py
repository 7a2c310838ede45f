"""Command line: the paper's Fig. 4 from a hybrid run folder.

    python -m sb3_photonic_snn.figures --run logs/photonic_snn_td3/ENV_k [--states 1000] [--out DIR]

Panels: (a) pre-training reward, raw episodes and their moving average; (b) the mapping curve (cosine
similarity against measurements); (c) the co-training reward with L2 on the chip; (d) the error
distribution of the L2 outputs (live chip against the target layer, on the same input spikes, every
state and time step) with a normal fit; (e) chip against target traces of a few channels, with a zoomed
inset.  Writes ``fig4.png`` and ``fig4.json`` (the figures behind the panels) to DIR (default: the run
folder).  A run resumed with ``-i`` continues the curves of the run it started from.
"""

from __future__ import annotations

import argparse
import json
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_photonic_snn.cli.common import (
    PRETRAINED_SUFFIX,
    add_version,
    load_model,
    recorded,
    run_cli,
    run_file,
    writable_folder,
)
from sb3_photonic_snn.cli.config import ConfigError
from sb3_photonic_snn.pipeline import HardwareConfig
from sb3_photonic_snn.pipeline.hybrid import STAGES_FILE


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m sb3_photonic_snn.figures", description=__doc__.split("\n")[0])
    add_version(p)
    p.add_argument("--run", required=True, help="a hybrid run folder (it holds ENV.zip and summary.json)")
    p.add_argument("--states", type=int, default=1000, help="states for the error distribution")
    p.add_argument("--window", type=int, default=10, help="episodes in the moving average")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="folder for fig4.png and fig4.json (default: the run)")
    p.add_argument("--trust-pickle", action="store_true", help="load with SB3's unpickling loader")
    return p.parse_args(argv)


def episodes(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """(cumulative step at the end of each episode, episode return) from the run's monitor files,
    preceded by those of the runs it was resumed from (``-i``, recorded in args.yml), each up to the
    checkpoint it was resumed from."""
    steps, rewards, offset = [], [], 0
    for folder, until in resume_chain(run):
        for monitor in sorted(folder.glob("*monitor.csv")):
            with warnings.catch_warnings():  # a run stopped before its first episode: an empty file
                warnings.simplefilter("ignore", UserWarning)
                data = np.genfromtxt(monitor, delimiter=",", skip_header=2, usecols=(0, 1), ndmin=2)
            if data.size:
                ends = offset + np.cumsum(data[:, 1])
                rewards.append(data[ends <= until, 0])
                steps.append(ends[ends <= until])
        if steps and steps[-1].size:
            offset = int(until) if np.isfinite(until) else int(steps[-1][-1])
    if not steps or not sum(s.size for s in steps):
        raise ConfigError(f"no episodes in the monitor files of {run}: is it a training run folder?")
    return np.concatenate(steps), np.concatenate(rewards)


def resume_chain(run: Path) -> list[tuple[Path, float]]:
    """The run and the runs it was resumed from, oldest first, each with the last step it contributes:
    the step of the checkpoint the next run started from (``rl_model_N_steps.zip``), else all."""
    chain: list[tuple[Path, float]] = [(run, np.inf)]
    seen = {run.resolve()}
    while True:
        args_file = run_file(chain[0][0], "args.yml")
        found = yaml.safe_load(args_file.read_text()) if args_file.is_file() else None
        agent = str((found or {}).get("trained_agent") or "")
        parent = _resolved(Path(agent), chain[0][0]).parent
        if not agent or not parent.is_dir() or parent.resolve() in seen:
            return chain
        seen.add(parent.resolve())
        chain.insert(0, (parent, _last_step(parent, Path(agent).name)))


def _last_step(run: Path, model_name: str) -> float:
    """The last step of ``run`` that a run resumed from its model ``model_name`` continues: the
    checkpoint's step, the mapping's for the model saved just before it (from the mapping's record,
    which a run stopped during fine-tuning has, or its summary), else all of them."""
    step = re.fullmatch(r".+_(\d+)_steps\.zip", model_name)
    if step:
        return float(step.group(1))
    if model_name.endswith(PRETRAINED_SUFFIX):
        for name in (STAGES_FILE, "summary.json"):
            if (found := run_file(run, name)).is_file():
                return float(mapped_at(run, json.loads(found.read_text())))
    return np.inf


def _resolved(agent: Path, run: Path) -> Path:
    """``-i``'s path as the run recorded it: relative to the run folder (as train records it), absolute,
    or, in runs recorded before, relative to the folder the command ran in, which is the current folder
    or, for a run under it, one of the folders above the run (the checkpoint itself may have been
    deleted since: its folder is enough)."""
    if not agent.is_absolute() and (run / agent).parent.is_dir() and agent.parent != Path("."):
        return run / agent
    if agent.is_absolute() or agent.parent.is_dir():
        return agent
    return next((up / agent for up in run.resolve().parents if (up / agent).parent.is_dir()), agent)


def mapped_at(run: Path, summary: dict[str, Any]) -> int:
    """The step at which L2 went onto the chip."""
    if "mapped_at_step" in summary:
        return int(summary["mapped_at_step"])
    config = yaml.safe_load(run_file(run, "config.yml").read_text())
    args = yaml.safe_load(run_file(run, "args.yml").read_text())
    map_step = HardwareConfig.parse(config.get("hardware"), str(run_file(run, "config.yml"))).map_step
    n = int(args.get("n_timesteps", -1))
    return n if n > 0 else int(map_step if map_step is not None else config["n_timesteps"])


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at each point (fewer at the start)."""
    c = np.cumsum(np.insert(np.asarray(values, dtype=np.float64), 0, 0.0))
    k = np.minimum(np.arange(1, len(values) + 1), window)
    return (c[1:] - c[np.arange(1, len(values) + 1) - k]) / k


def steps_to(run: Path, threshold: float, window: int) -> int | None:
    """The end step of the first training episode at which the moving average of ``window`` episodes
    reaches ``threshold`` (only once ``window`` episodes exist), or None."""
    steps, rewards = episodes(run)
    average = moving_average(rewards, window)
    reached = np.flatnonzero((average >= threshold) & (np.arange(len(average)) >= window - 1))
    return int(steps[reached[0]]) if reached.size else None


def training_curve(run: Path, path: Path, split: int | None = None, window: int = 10) -> Path:
    """The run's learning curve: every training episode's return and its moving average, the
    evaluations (mean and std) and, for a hybrid run, the step of the mapping."""
    from sb3_photonic_snn.cli import plots

    steps, rewards = episodes(run)
    evaluations = None
    if (run / "evaluations.npz").is_file():
        data = np.load(run / "evaluations.npz")
        evaluations = (data["timesteps"], data["results"].mean(axis=1), data["results"].std(axis=1))
    if split is None and (run / "summary.json").is_file():
        split = json.loads((run / "summary.json").read_text()).get("mapped_at_step")
    curve = (steps, rewards, moving_average(rewards, window), window)
    return plots.learning_curve(curve, evaluations, split, path, f"{run.parent.name}: {run.name}")


def figure4(args: argparse.Namespace) -> dict[str, Any]:
    from sb3_photonic_snn.cli import plots
    from sb3_photonic_snn.evaluation import chip_in_slot, collect_states, layer_output_error

    run = Path(args.run)
    summary_file = run / "summary.json"
    if not summary_file.is_file():
        raise ConfigError(f"{run} has no summary.json: not a finished run folder")
    summary = json.loads(summary_file.read_text())
    if summary.get("pipeline") != "hybrid" or summary.get("status") == "failed":
        raise ConfigError(f"{run} is not a finished hybrid run (Fig. 4 needs the mapping)")
    if args.states < 1 or args.window < 1:
        raise ConfigError("--states and --window must be >= 1")
    out = writable_folder(args.out or run)
    model = load_model(run / f"{summary['env']}.zip", safe=not args.trust_pickle)
    steps, rewards = episodes(run)
    split = mapped_at(run, summary)
    states = collect_states(model, summary["env"], args.states, seed=args.seed, deployed=True)
    with chip_in_slot(model, "live"):
        err = layer_output_error(model, states)
    cal = model.calibration
    figures = {
        "run": str(run),
        "mapped_at_step": split,
        "episodes": len(rewards),
        "pretraining_last_average": float(moving_average(rewards[steps <= split], args.window)[-1]),
        "cotraining_last_average": float(moving_average(rewards[steps > split], args.window)[-1])
        if np.any(steps > split)
        else None,
        "calibration_cosine": cal.cosine,
        "calibration_measurements": cal.n_measurements,
        "error_values": int(err["errors"].size),
        "error_mean": err["mean"],
        "error_std": err["std"],
    }
    plots.figure4(
        (steps, rewards, moving_average(rewards, args.window), split),
        (cal.measurements_history, cal.cosine_history, cal.cosine),
        (err["errors"], err["mean"], err["std"]),
        (err["software"], err["hardware"]),
        out / "fig4.png",
        f"{summary['env']}: Fig. 4 ({run.name})",
    )
    (out / "fig4.json").write_text(json.dumps(recorded(figures, out, ("run",)), indent=1))  # from its folder
    return figures


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    code, figures = run_cli(figure4, args)
    if figures is not None:
        print(
            f"fig4: {Path(args.out or args.run) / 'fig4.png'}; L2 error over {figures['error_values']} "
            f"values: mean {figures['error_mean']:.4f}, std {figures['error_std']:.4f}"
        )
    return code


if __name__ == "__main__":
    raise SystemExit(main())
