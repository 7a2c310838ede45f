"""The hybrid pipeline through the train command itself, per seed and mapping variant, with the paper's
metric measured on the chip policy's own states and on the pretrained policy's states.

    python benchmarks/pipeline.py [--env Pendulum-v1] [--seeds 0 1 2] [--variants best exact paper]

Variants (each one ``python -m sb3_photonic_snn.train --env ENV --pipeline hybrid --seed S`` plus):
``best`` (the defaults: hardware-aware training, characterized mapping, fine-tuning with the chip's read
noise), ``exact`` (the same with exact fine-tuning: ``hardware.read_noise:false``; the default before
session 8) and ``paper`` (the paper's procedure: ``hardware.mapping:paper``); other settings through
``--params`` (e.g. the membrane margin, ``--params hardware.margin:2``).  ``--params`` adds ``-params``
to every run and ``--extra`` other flags (e.g. ``--extra='-n 20000'``).  Runs go to ``--log-folder`` (default
``benchmarks/out/runs``, not committed).
Writes ``benchmarks/out/pipeline_<env><tag>.json`` and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli import train
from sb3_photonic_snn.cli.common import run_file
from sb3_photonic_snn.evaluation import chip_in_slot, collect_states, hardware_vs_twin
from sb3_photonic_snn.photonics.heater_power import naive_heater_power_w

VARIANTS = {
    "best": [],
    "exact": ["hardware.read_noise:false"],
    "paper": ["hardware.mapping:paper"],
}


def run_one(env_id: str, seed: int, variant: str, args: argparse.Namespace) -> dict:
    t0 = time.perf_counter()
    params = [*VARIANTS[variant], *args.params]
    argv = ["--env", env_id, "--pipeline", "hybrid", "--seed", str(seed), "-f", args.log_folder]
    argv += [*shlex.split(args.extra), "--verbose", "0", *(["-params", *params] if params else [])]
    summary = train.run(train.parse_args(argv))
    return {"variant": variant, "argv": argv, **measure(Path(summary["run_dir"]), args.states, t0)}


def measure(run_dir: Path, n_states: int, t0: float | None = None) -> dict:
    """The figures of one finished hybrid run folder (``--measure RUN_DIR`` redoes them)."""
    summary = json.loads((run_dir / "summary.json").read_text())
    env_id, seed = summary["env"], int(yaml.safe_load(run_file(run_dir, "args.yml").read_text())["seed"])
    model = PhotonicSNNTD3.load(run_dir / f"{env_id}.zip")
    pretrained = PhotonicSNNTD3.load(run_dir / f"{env_id}_pretrained.zip")
    own = collect_states(model, env_id, n_states, seed=seed + 5000, deployed=True)
    theirs = collect_states(pretrained, env_id, n_states, seed=seed + 5000)
    chip = model.backend
    return {
        "seed": seed,
        "run_folder": str(run_dir),
        "mapping": summary["mapping"],
        "calibration_cosine": model.calibration.cosine,
        "rewards": summary["rewards"],
        "hardware_vs_twin_own_states": hardware_vs_twin(model, own),
        "hardware_vs_twin_pretrained_states": hardware_vs_twin(model, theirs),
        "near_threshold": near_threshold(model, own),
        "heater_power_w": chip.heater_power_w(),
        "naive_heater_power_w": naive_heater_power_w(chip.config, chip.n_controls),
        "wall_s": summary["wall_s"] if t0 is None else time.perf_counter() - t0,
    }


def near_threshold(model: PhotonicSNNTD3, states: np.ndarray) -> dict | None:
    """T=1 only, where LIF2's membrane is L2's output: the fraction of those values within one read-noise
    std of the threshold (where one reading can flip the spike), and of states with any such value."""
    actor = model.spiking_policy.actor
    if actor.time_steps != 1 or model.calibration.read_noise_std is None:
        return None
    x = th.as_tensor(model.mzi_layer_inputs(states), dtype=th.float32)
    with chip_in_slot(model, "static"), th.no_grad():
        y = actor.mzi_layer.eval()(x).numpy()
    close = np.abs(y - actor.neurons[1].config.v_threshold) < np.asarray(model.calibration.read_noise_std)
    return {"values_within_1_std": float(close.mean()), "states_with_any": float(close.any(1).mean())}


def table(results: list[dict]) -> str:
    head = (
        "| variant | seed | cosine | reward before mapping | chip right after mapping | chip after "
        "fine-tuning (live) | its twin | hw vs twin, own states: mean / p95 / flips | pretrained states: "
        "mean / p95 / flips | heaters (naive) | wall |"
    )
    lines = [head, "|" + "---|" * 11]
    for r in results:
        rw = r["rewards"]
        cells = [r["variant"], str(r["seed"]), f"{r['calibration_cosine']:.4f}"]
        for key in (
            "software_before_mapping",
            "chip_right_after_mapping",
            "chip_after_finetuning_live",
            "chip_after_finetuning_twin",
        ):
            cells.append(f"{rw[key]['mean']:.1f} +- {rw[key]['std']:.1f}")
        for key in ("hardware_vs_twin_own_states", "hardware_vs_twin_pretrained_states"):
            t = r[key]
            cells.append(
                f"{t['mean_pct']:.2f}% / {t['p95_pct']:.2f}% / {100 * t['spike_flip_fraction']:.1f}%"
            )
        cells.append(f"{r['heater_power_w']:.2f} W ({r['naive_heater_power_w']:.2f} W)")
        cells.append(f"{r['wall_s']:.0f} s")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--states", type=int, default=1000)
    p.add_argument("--params", nargs="*", default=[], help="-params for every run")
    p.add_argument("--extra", default="", help="other train flags for every run, e.g. --extra='-n 20000'")
    p.add_argument("--log-folder", default="benchmarks/out/runs")
    p.add_argument("--tag", default="")
    p.add_argument("--measure", nargs=2, metavar=("VARIANT", "RUN_DIR"), help="only measure a finished run")
    args = p.parse_args()
    if args.measure:
        r = {"variant": args.measure[0], **measure(Path(args.measure[1]), args.states)}
        write_json(f"pipeline_{args.env}{args.tag}.json", {"command": " ".join(sys.argv), "results": [r]})
        print(table([r]))
        return
    out = f"pipeline_{args.env}{args.tag}.json"
    results: list[dict] = []
    for seed in args.seeds:
        for variant in args.variants:
            results.append(run_one(args.env, seed, variant, args))
            path = write_json(out, {"command": " ".join(sys.argv), "args": vars(args), "results": results})
            print(table(results[-1:]).splitlines()[-1], flush=True)
    print(table(results))
    print(json.dumps({"file": str(path)}))


if __name__ == "__main__":
    main()
