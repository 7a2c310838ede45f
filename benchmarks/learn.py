"""Learning curves: spiking actor (T=1) vs the same-size ANN actor, several seeds.

    python benchmarks/learn.py --env Pendulum-v1 --steps 50000 --seeds 0 1 2

Evaluates every ``--eval-every`` steps with 10 deterministic episodes; writes
``benchmarks/out/learn_<env>.json`` and ``.png``.  Hyperparameters are the zoo's TD3 ones for the env,
with the paper's network sizes (actor 16x16, critics 32x32).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.noise import NormalActionNoise

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, write_json

from sb3_photonic_snn import PhotonicSNNTD3

ZOO = {
    "Pendulum-v1": dict(gamma=0.98, buffer_size=200_000, learning_starts=10_000),
    "HalfCheetah-v4": dict(gamma=0.99, buffer_size=1_000_000, learning_starts=10_000),
}


class EvalEvery(BaseCallback):
    """Deterministic evaluation every ``every`` steps on a separate env."""

    def __init__(self, env_id: str, every: int, episodes: int, seed: int) -> None:
        super().__init__()
        import gymnasium as gym

        self.env = gym.make(env_id)
        self.env.reset(seed=seed + 1000)
        self.every, self.episodes = every, episodes
        self.curve: list[tuple[int, float, float]] = []

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            mean, std = evaluate_policy(self.model, self.env, self.episodes, deterministic=True)
            self.curve.append((self.num_timesteps, float(mean), float(std)))
            print(f"  step {self.num_timesteps}: {mean:.1f} +- {std:.1f}", flush=True)
        return True


def run(env_id: str, policy: str, steps: int, seed: int, every: int, time_steps: int) -> dict:
    """``policy`` is a PhotonicSNNTD3 alias, or ``sb3:MlpPolicy`` for SB3's own TD3 (the baseline)."""
    hp = ZOO.get(env_id, ZOO["HalfCheetah-v4"])
    kwargs = dict(net_arch=dict(pi=[16, 16], qf=[32, 32]))
    if policy == "SpikingMlpPolicy":
        kwargs["time_steps"] = time_steps
    probe = PhotonicSNNTD3("MlpPolicy", env_id, _init_setup_model=False)
    n_act = probe.action_space.shape[0]
    algo = PhotonicSNNTD3
    if policy.startswith("sb3:"):
        from stable_baselines3 import TD3

        algo, policy = TD3, policy.removeprefix("sb3:")
    model = algo(
        policy,
        env_id,
        learning_rate=1e-3,
        action_noise=NormalActionNoise(np.zeros(n_act), 0.1 * np.ones(n_act)),
        policy_kwargs=kwargs,
        seed=seed,
        **hp,
    )
    cb = EvalEvery(env_id, every, 10, seed)
    t0 = time.perf_counter()
    model.learn(steps, callback=cb)
    name = policy if algo is PhotonicSNNTD3 else f"sb3:{policy}"
    return {"policy": name, "seed": seed, "curve": cb.curve, "wall_s": time.perf_counter() - t0}


def plot(results: list[dict], env_id: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    colours = {"SpikingMlpPolicy": "tab:red", "MlpPolicy": "tab:blue", "sb3:MlpPolicy": "tab:gray"}
    labels = {"SpikingMlpPolicy": "spiking actor", "MlpPolicy": "ANN actor", "sb3:MlpPolicy": "SB3 TD3 (ANN)"}
    for policy, colour in colours.items():
        runs = [r for r in results if r["policy"] == policy]
        if not runs:
            continue
        steps = np.array([c[0] for c in runs[0]["curve"]])
        curves = np.array([[c[1] for c in r["curve"]] for r in runs])
        label = labels[policy]
        ax.plot(steps, curves.mean(0), color=colour, label=f"{label} (mean of {len(runs)} seeds)")
        ax.fill_between(steps, curves.min(0), curves.max(0), color=colour, alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("eval reward (10 deterministic episodes)")
    ax.set_title(f"{env_id}: actor 16x16, critics 32x32")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--eval-every", type=int, default=5_000)
    p.add_argument("--time-steps", type=int, default=1, help="T of the spiking actor")
    p.add_argument(
        "--policies",
        nargs="+",
        default=["SpikingMlpPolicy", "MlpPolicy"],
        help="aliases; sb3:MlpPolicy = SB3's TD3",
    )
    p.add_argument("--tag", default="", help="suffix for the output files")
    args = p.parse_args()
    th.set_num_threads(1)
    results = []
    for policy in args.policies:
        for seed in args.seeds:
            print(f"{policy} seed {seed}", flush=True)
            results.append(run(args.env, policy, args.steps, seed, args.eval_every, args.time_steps))
    summary = {}
    for policy in args.policies:
        runs = [r for r in results if r["policy"] == policy]
        steps = [c[0] for c in runs[0]["curve"]]
        mean = np.mean([[c[1] for c in r["curve"]] for r in runs], axis=0)
        summary[policy] = {str(s): round(float(m), 1) for s, m in zip(steps, mean, strict=True)}
    name = f"learn_{args.env}{args.tag}"
    out = write_json(
        f"{name}.json",
        {"command": " ".join(sys.argv), "args": vars(args), "mean_eval_reward": summary, "runs": results},
    )
    plot(results, args.env, OUT_DIR / f"{name}.png")
    print(f"wrote {out}")
    for policy, row in summary.items():
        print(policy, row)


if __name__ == "__main__":
    main()
