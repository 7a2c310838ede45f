"""Calibration cost and quality: similarity against SPGD iterations and against measurements.

    python benchmarks/calibration.py [--n 16] [--targets 5] [--random-iterations 2000] \
        [--model-iterations 500]

For each of ``--targets`` random Gaussian targets (seeds 0..k-1) at size N, runs the 2 topologies x the
``ideal`` and ``typical`` presets x the inits ``random`` (the paper's procedure: SPGD from random voltages,
no sweeps) and ``model`` (ideal-model programming assuming zero offsets + 2 coordinate sweeps + SPGD).  On
the typical chip it also runs ``model+offsets``: ideal-model programming with an offset table known to
0.05 rad (no sweeps), 8 model-Jacobian Gauss-Newton steps, then SPGD, i.e. what a one-time
characterization of the chip would buy; the simulator's true offsets plus noise stand in for that table.
On the typical chips ``model+characterize`` measures that table in situ first
(``offsets='characterize'``, every measurement counted), then the same Newton steps and SPGD.
Step sizes: the defaults of ``spgd_calibrate``.  Writes ``benchmarks/out/calibration.json`` and
``calibration.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, write_json

from sb3_photonic_snn.calibration import spgd_calibrate
from sb3_photonic_snn.photonics import SimulatedChip, expressivity_ceiling


def one_run(topology: str, preset: str, init: str, w: np.ndarray, chip_seed: int, iterations: int) -> dict:
    chip = SimulatedChip(topology, w.shape[0], preset, seed=chip_seed)
    offsets = None
    if init == "model+offsets":
        offsets = chip.offsets + np.random.default_rng(chip_seed).normal(0, 0.05, chip.n_controls)
    if init == "model+characterize":
        offsets = "characterize"
    result = spgd_calibrate(
        chip,
        w,
        iterations=iterations,
        init="random" if init == "random" else "model",
        offsets=offsets,
        seed=chip_seed,
    )
    return {
        "topology": topology,
        "preset": preset,
        "init": init,
        "cosine": result.cosine,
        "n_measurements": result.n_measurements,
        "wall_s": result.wall_time_s,
        "history": result.cosine_history,
        "measurements": result.measurements_history,
        "sweeps": result.settings["sweeps"],
    }


def plot(runs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8), sharey=True)
    styles = {"random": "-", "model": "--", "model+offsets": ":", "model+characterize": "-."}
    colours = {"ideal": "tab:blue", "typical": "tab:red"}
    for col, topology in enumerate(("paper", "svd")):
        for run in (r for r in runs if r["topology"] == topology and r["target"] == 0):
            label = f"{run['preset']}, {run['init']}"
            kw = dict(ls=styles[run["init"]], color=colours[run["preset"]], label=label, lw=1.3)
            it = np.arange(len(run["history"])) - run["sweeps"]
            axes[0, col].plot(it, run["history"], **kw)
            axes[1, col].plot(run["measurements"], run["history"], **kw)
        axes[0, col].set_title(f"{topology} topology (target 0)")
        axes[0, col].set_xlabel("SPGD iteration (sweeps at negative indices)")
        axes[1, col].set_xlabel("measurements (input vectors)")
        axes[1, col].set_xscale("log")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
            ax.set_ylabel("cosine similarity")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=16)
    p.add_argument("--targets", type=int, default=5)
    p.add_argument("--random-iterations", type=int, default=2000)
    p.add_argument("--model-iterations", type=int, default=500)
    args = p.parse_args()
    th.set_num_threads(1)
    runs, ceilings = [], []
    t0 = time.perf_counter()
    for t in range(args.targets):
        w = np.random.default_rng(t).normal(size=(args.n, args.n))
        ceilings.append(expressivity_ceiling(w, "paper"))
        for topology in ("paper", "svd"):
            for preset in ("ideal", "typical"):
                inits = ["random", "model"] + (["model+offsets"] if preset == "typical" else [])
                if preset == "typical":
                    inits.append("model+characterize")  # in situ, through the protocol
                for init in inits:
                    iters = args.random_iterations if init == "random" else args.model_iterations
                    run = one_run(topology, preset, init, w, chip_seed=t, iterations=iters)
                    run["target"] = t
                    if topology == "paper":
                        run["fraction_of_ceiling"] = run["cosine"] / ceilings[-1]
                    runs.append(run)
                    fraction = run.get("fraction_of_ceiling", run["cosine"])
                    print(
                        f"target {t} {topology:5s} {preset:7s} {init:13s} cos {run['cosine']:.4f} "
                        f"({fraction:.3f} of ceiling) after {run['n_measurements']} "
                        f"measurements, {run['wall_s']:.1f} s",
                        flush=True,
                    )
    table = {}
    for r in runs:
        key = f"{r['topology']}/{r['preset']}/{r['init']}"
        table.setdefault(key, {"cosine": [], "fraction_of_ceiling": [], "n_measurements": []})
        table[key]["cosine"].append(r["cosine"])
        table[key]["fraction_of_ceiling"].append(r.get("fraction_of_ceiling", r["cosine"]))
        table[key]["n_measurements"].append(r["n_measurements"])
    summary = {
        k: {
            "cosine_mean": float(np.mean(v["cosine"])),
            "cosine_min": float(np.min(v["cosine"])),
            "fraction_of_ceiling_mean": float(np.mean(v["fraction_of_ceiling"])),
            "measurements": int(np.mean(v["n_measurements"])),
        }
        for k, v in table.items()
    }
    out = write_json(
        "calibration.json",
        {
            "command": " ".join(sys.argv),
            "args": vars(args),
            "paper_ceilings": ceilings,
            "summary": summary,
            "runs": runs,
            "total_s": time.perf_counter() - t0,
        },
    )
    plot(runs, OUT_DIR / "calibration.png")
    print(f"wrote {out}")
    print(f"paper-topology ceilings: {[round(c, 4) for c in ceilings]}")
    print("\n| topology / preset / init | mean cos | min cos | mean fraction of ceiling | measurements |")
    print("|---|---|---|---|---|")
    for k, s in summary.items():
        print(
            f"| {k} | {s['cosine_mean']:.4f} | {s['cosine_min']:.4f} | {s['fraction_of_ceiling_mean']:.4f} "
            f"| {s['measurements']} |"
        )


if __name__ == "__main__":
    main()
