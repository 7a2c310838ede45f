"""Ray Tune's overhead: one trial of a sweep under Ray against the same train command run alone.

    python benchmarks/sweep_overhead.py [--steps 5000] [--repeats 2]

Both are timed as whole processes from outside (interpreter start, imports, training, summary):
``python -m sb3_photonic_snn.train ARGV`` with the trial's own arguments, and
``python -m sb3_photonic_snn.sweep`` on a one-trial sweep file (Ray's start and shutdown included).  The
training inside each (``summary.json``'s ``wall_s``) is reported too, so the fixed cost of Ray's start is
told apart from any slowdown of the training itself.  Alternates the two ``--repeats`` times.  Writes
``benchmarks/out/sweep_overhead.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn.cli.sweep import load_sweep, trial_argv


def _timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _training_wall(logs: Path) -> float:
    (summary,) = logs.glob("photonic_snn_td3/*/summary.json")
    return float(json.loads(summary.read_text())["wall_s"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    spec = {
        "name": "overhead", "env": "Pendulum-v1", "n_timesteps": args.steps, "seeds": [0],
        "grid": {"policy_kwargs.time_steps": [1]}, "params": ["learning_starts:1000"],
        "eval_freq": 1000, "eval_episodes": 5,
    }  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "overhead.yml"
        config.write_text(yaml.safe_dump(spec))
        sweep = load_sweep(config)
        for k in range(args.repeats):
            alone, ray = Path(tmp) / f"alone{k}", Path(tmp) / f"ray{k}"
            argv = trial_argv(sweep, {"policy_kwargs.time_steps": "1", "seed": 0}, str(alone))
            row = {"alone_process_s": _timed([sys.executable, "-m", "sb3_photonic_snn.train", *argv])}
            row["alone_training_s"] = _training_wall(alone)
            sweep_cmd = ["--config", str(config), "-f", str(ray), "--storage", str(Path(tmp) / f"store{k}")]
            row["ray_process_s"] = _timed(
                [sys.executable, "-m", "sb3_photonic_snn.sweep", *sweep_cmd, "--cpus", "1"]
            )
            row["ray_training_s"] = _training_wall(ray)
            rows.append(row)
            print(row)
    mean = {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}
    result = {
        "command": " ".join(sys.argv),
        "steps": args.steps,
        "repeats": rows,
        "mean": mean,
        "process_ratio_ray_over_alone": mean["ray_process_s"] / mean["alone_process_s"],
        "training_ratio_ray_over_alone": mean["ray_training_s"] / mean["alone_training_s"],
        "fixed_cost_s": mean["ray_process_s"] - mean["alone_process_s"],
    }
    print(json.dumps({k: v for k, v in result.items() if k != "repeats"}, indent=1))
    write_json("sweep_overhead.json", result)


if __name__ == "__main__":
    main()
