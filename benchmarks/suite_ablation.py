"""The suite's ablation: which lever of the spiking actor moves which MuJoCo env, at a small budget.

  python benchmarks/suite_ablation.py run --env Walker2d-v4 --arm proxy --seed 0 --steps 300000 -f runs/abl
  python benchmarks/suite_ablation.py report runs/abl/*/photonic_snn_td3/*_1 --out suite_ablation_walker
  python benchmarks/suite_ablation.py report zoo/photonic_snn_td3/Walker2d-v4_best/seed_0 --at 300000 --out w

``run`` trains one arm with the train command (software pipeline, checkpoints with the replay buffer, so
``-i`` resumes it); each arm is a set of ``-params`` over the env's yaml entry.  ``report`` reads each
run's ``evaluations.npz`` (5 deterministic episodes every 25k steps, the zoo's EvalCallback) and writes
``benchmarks/out/NAME.json`` and ``.png``: per run, the mean of the last two evaluations (10 episodes),
the best evaluation, and the falls (episodes that ended before the time limit) in those 10 episodes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, write_json

WIDE = "net_arch=dict(pi=[64, 64], qf=[256, 256])"
NORM_POP = "obs_norm=True, encoding='population'"
# arm -> -params over the env's entry (policy_kwargs written whole: T=4 as in the MuJoCo entries)
ARMS: dict[str, list[str]] = {
    "wide": [f"policy_kwargs:dict(time_steps=4, {WIDE})"],
    "wide_norm": ["normalize:true", f"policy_kwargs:dict(time_steps=4, {WIDE})"],
    "wide_norm_pop": ["normalize:true", f"policy_kwargs:dict(time_steps=4, encoding='population', {WIDE})"],
    "proxy": [
        "normalize:true",
        f"policy_kwargs:dict(time_steps=4, encoding='population', proxy_target=[256, 256], {WIDE})",
    ],
    "proxy_nopop": ["normalize:true", f"policy_kwargs:dict(time_steps=4, proxy_target=[256, 256], {WIDE})"],
    # the actor's own normalization (obs_norm: what the hybrid pipeline can use; the critics see raw obs)
    "actornorm_pop": [f"policy_kwargs:dict(time_steps=4, {NORM_POP}, {WIDE})"],
    "actornorm_pop_proxy": [f"policy_kwargs:dict(time_steps=4, {NORM_POP}, proxy_target=[256, 256], {WIDE})"],
}
TIME_LIMIT = 1000  # the MuJoCo envs' episode length: an episode that ends before it fell


def train_command(env: str, arm: str, seed: int, steps: int, folder: str) -> list[str]:
    """The train command's arguments for one arm (what ``run`` executes, and what the docs record)."""
    return [
        "--env", env, "--seed", str(seed), "-n", str(steps), "--num-threads", "1", "--save-freq", "100000",
        "--save-replay-buffer", "-f", folder, "--verbose", "0", "-params", *ARMS[arm],
    ]  # fmt: skip


def label(run: Path) -> str:
    """A run's name without machine paths: ``NAME/seed_k`` for a zoo agent, else the log folder's name
    (``-f FOLDER`` of ``run``)."""
    parts = Path(run).resolve().parts
    return "/".join(parts[-2:]) if parts[-1].startswith("seed_") else parts[-3]


def summarize(run: Path, at: int | None = None) -> dict:
    """One run's figures from its ``evaluations.npz`` (up to step ``at``, to compare a longer run)."""
    data = np.load(run / "evaluations.npz")
    keep = data["timesteps"] <= (at if at is not None else np.inf)
    steps, results, lengths = data["timesteps"][keep], data["results"][keep], data["ep_lengths"][keep]
    last = results[-2:].ravel()
    return {
        "run": label(run),
        "steps": int(steps[-1]),
        "final_mean": float(last.mean()),
        "final_std": float(last.std()),
        "final_falls": int((lengths[-2:] < TIME_LIMIT).sum()),
        "final_episodes": int(last.size),
        "best_eval": float(results.mean(1).max()),
        "best_eval_step": int(steps[results.mean(1).argmax()]),
        "curve": [[int(t), float(r)] for t, r in zip(steps, results.mean(1), strict=True)],
    }


def report(runs: list[Path], name: str, at: int | None = None) -> Path:
    import matplotlib.pyplot as plt

    rows = [summarize(r, at) for r in runs]
    fig, ax = plt.subplots(figsize=(7, 4))
    for row in rows:
        t, r = np.asarray(row["curve"]).T
        ax.plot(t / 1e3, r, label=row["run"])
    ax.set_xlabel("environment steps (thousands)")
    ax.set_ylabel("evaluation return (5 episodes, mean)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT_DIR / f"{name}.png", dpi=120)
    for row in rows:
        print(f"{row['run']}: final {row['final_mean']:.0f} +- {row['final_std']:.0f} "
              f"({row['final_falls']} falls in {row['final_episodes']}), best {row['best_eval']:.0f} "
              f"at {row['best_eval_step']}")  # fmt: skip
    return write_json(f"{name}.json", {"runs": rows})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    r = sub.add_parser("run")
    r.add_argument("--env", required=True)
    r.add_argument("--arm", required=True, choices=sorted(ARMS))
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--steps", type=int, default=300_000)
    r.add_argument("-f", "--log-folder", required=True)
    s = sub.add_parser("report")
    s.add_argument("runs", nargs="+", type=Path)
    s.add_argument("--out", required=True, help="the name of the json and png in benchmarks/out/")
    s.add_argument("--at", type=int, default=None, help="read each run up to this step")
    args = p.parse_args(argv)
    if args.what == "run":
        from sb3_photonic_snn.cli.train import main as train

        command = train_command(args.env, args.arm, args.seed, args.steps, args.log_folder)
        print(json.dumps(command))
        return train(command)
    print(report(args.runs, args.out, args.at))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
