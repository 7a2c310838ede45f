"""The paper's convergence claim: environment steps until the moving-average training reward first reaches
a threshold, hybrid runs (pretraining + co-training with L2 on the chip) against software-only runs.

    python benchmarks/convergence.py --hybrid RUN ... --software RUN ... --threshold -200 [--window 10]

Each RUN is a run folder of the train command (its monitor file gives the training episodes; runs resumed
with ``-i`` are followed back to their checkpoint).  Prints a table per run and the mean steps of each
group, and the reduction ``1 - hybrid / software`` (the paper reports 23.33 % on HalfCheetah-v2).  A run
that never reaches the threshold counts as not converged and is left out of the means (said so).
Writes ``benchmarks/out/convergence<tag>.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn.cli.figures import steps_to


def group(runs: list[Path], threshold: float, window: int) -> dict:
    found = {str(r): steps_to(r, threshold, window) for r in runs}
    done = [s for s in found.values() if s is not None]
    return {
        "runs": found,
        "mean_steps": float(np.mean(done)) if done else None,
        "std_steps": float(np.std(done)) if done else None,
        "converged": f"{len(done)} of {len(runs)}",
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hybrid", nargs="+", type=Path, required=True)
    p.add_argument("--software", nargs="+", type=Path, required=True)
    p.add_argument("--threshold", type=float, required=True)
    p.add_argument("--window", type=int, default=10, help="episodes in the moving average")
    p.add_argument("--tag", default="")
    args = p.parse_args()
    result = {
        name: group(runs, args.threshold, args.window)
        for name, runs in (("hybrid", args.hybrid), ("software", args.software))
    }
    hybrid, software = result["hybrid"]["mean_steps"], result["software"]["mean_steps"]
    result["reduction_pct"] = 100 * (1 - hybrid / software) if hybrid and software else None
    for name in ("hybrid", "software"):
        g = result[name]
        for run, steps in g["runs"].items():
            print(f"{name:8s} {steps if steps is not None else 'not reached':>12} steps  {run}")
        print(f"{name:8s} mean {g['mean_steps']} +- {g['std_steps']} ({g['converged']} converged)")
    print(f"reduction: {result['reduction_pct']} % (threshold {args.threshold}, window {args.window})")
    plain = {k: [str(x) for x in v] if isinstance(v, list) else v for k, v in vars(args).items()}
    write_json(f"convergence{args.tag}.json", {"command": " ".join(sys.argv), "args": plain, **result})


if __name__ == "__main__":
    main()
