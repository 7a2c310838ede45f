"""Training throughput: environment steps per second of ``learn()`` after ``learning_starts``, one
gradient step per environment step, as a ratio to SB3's TD3 with the same network sizes in the same run.

    python benchmarks/throughput.py [--envs HalfCheetah-v4 Pendulum-v1] [--steps 3000] [--sizes small large]

Variants: (a) SB3 TD3 MlpPolicy; (b) PhotonicSNNTD3 MlpPolicy; (c) PhotonicSNNTD3 SpikingMlpPolicy,
T=1 and T=4; (d) the same spiking T=4 with hardware-aware training of L2 in the paper topology's phases
(``model.enable_hardware_aware("paper")``; small sizes only), also as a ratio to (c) T=4.
Sizes: ``small`` = actor 16x16, critics 32x32; ``h64`` = actor 64x64, critics 64x64x64 (Fig. 5(b)'s
hidden 64); ``large`` = 256x256 both; ``suite`` = actor 64x64, critics 256x256, where (e) is the suite
preset's actor (T=4, ``obs_norm``, population coding, the proxy target), (f) the same without the proxy
(as ``--preset suite`` is now) and (g) that actor with every layer trained hardware-aware in the phases of
16x16 paper tiles (``--preset suite_all_phases`` before its mappings), also as a ratio to (f); only (a),
(c) T=4, (e), (f) and (g) run there.  Also reports the
floor: one env step plus one forward/backward of the nets.  Writes ``benchmarks/out/throughput{TAG}.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.callbacks import BaseCallback

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn import PhotonicSNNTD3

SIZES = {
    "small": dict(pi=[16, 16], qf=[32, 32]),
    "h64": dict(pi=[64, 64], qf=[64, 64, 64]),  # Fig. 5(b)'s hidden 64: actor h x h, critic h x h x h
    "large": dict(pi=[256, 256], qf=[256, 256]),
    "suite": dict(pi=[64, 64], qf=[256, 256]),  # the suite preset's sizes (hyperparams: ENV:suite)
}
# the suite preset's actor beyond its sizes (variant e: T=4, normalization, population coding, the proxy)
SUITE = dict(time_steps=4, obs_norm=True, encoding="population", proxy_target=[256, 256])
PRESET = {k: v for k, v in SUITE.items() if k != "proxy_target"}  # --preset suite's actor
TILE = 16  # (g): every layer in the phases of tiles of this size
WARMUP = 1000


class Clock(BaseCallback):
    """Wall time between the first training step and the end of learn()."""

    def __init__(self, start_at: int) -> None:
        super().__init__()
        self.start_at, self.t0, self.t1 = start_at, None, None

    def _on_step(self) -> bool:
        if self.num_timesteps == self.start_at:
            self.t0 = time.perf_counter()
        return True

    def _on_training_end(self) -> None:
        self.t1 = time.perf_counter()


def steps_per_s(
    algo, policy: str, env_id: str, arch: dict, steps: int, aware: bool | int = False, **policy_kwargs
) -> float:
    """``aware``: True, L2 in one chip's phases; a tile size, every layer in the phases of its tiles."""
    model = algo(
        policy, env_id, learning_starts=WARMUP, policy_kwargs=dict(net_arch=arch, **policy_kwargs), seed=0
    )
    if aware is True:
        model.enable_hardware_aware("paper")
    elif aware:
        for layer in range(model.policy.actor.n_layers):
            model.enable_hardware_aware("paper", layer=layer, tile_size=aware)
    clock = Clock(WARMUP)
    model.learn(WARMUP + steps, callback=clock)
    return (steps) / (clock.t1 - clock.t0)


def floor_ms(env_id: str, arch: dict) -> float:
    """One env step + one forward/backward of actor and twin critics (batch 256), plain torch."""
    env = gym.make(env_id)
    env.reset(seed=0)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]

    def mlp(i, hidden, o):
        layers, d = [], i
        for h in hidden:
            layers += [th.nn.Linear(d, h), th.nn.ReLU()]
            d = h
        return th.nn.Sequential(*layers, th.nn.Linear(d, o))

    actor, q1, q2 = (
        mlp(obs_dim, arch["pi"], act_dim),
        mlp(obs_dim + act_dim, arch["qf"], 1),
        mlp(obs_dim + act_dim, arch["qf"], 1),
    )
    x, xa = th.randn(256, obs_dim), th.randn(256, obs_dim + act_dim)
    times = []
    for i in range(300):
        t0 = time.perf_counter()
        env.step(env.action_space.sample())
        (q1(xa).sum() + q2(xa).sum()).backward()
        th.tanh(actor(x)).sum().backward()
        if i >= 50:
            times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["HalfCheetah-v4", "Pendulum-v1"])
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--sizes", nargs="+", default=["small", "large"], choices=sorted(SIZES))
    p.add_argument("--tag", default="", help="suffix of the output file name")
    args = p.parse_args()
    th.set_num_threads(1)
    rows = []
    for env_id in args.envs:
        for size in args.sizes:
            arch = SIZES[size]
            base = steps_per_s(TD3, "MlpPolicy", env_id, arch, args.steps)
            row = {"env": env_id, "size": size, "a_sb3_td3": base}
            if size == "suite":
                row["c_ours_spiking_T4"] = steps_per_s(
                    PhotonicSNNTD3, "SpikingMlpPolicy", env_id, arch, args.steps, time_steps=4
                )
                row["e_ours_suite_preset"] = steps_per_s(
                    PhotonicSNNTD3, "SpikingMlpPolicy", env_id, arch, args.steps, **SUITE
                )
                row["f_ours_suite_no_proxy"] = steps_per_s(
                    PhotonicSNNTD3, "SpikingMlpPolicy", env_id, arch, args.steps, **PRESET
                )
                row["g_ours_suite_tiled_phases"] = steps_per_s(
                    PhotonicSNNTD3, "SpikingMlpPolicy", env_id, arch, args.steps, aware=TILE, **PRESET
                )
                row["tiled_phases_vs_suite"] = row["g_ours_suite_tiled_phases"] / row["f_ours_suite_no_proxy"]
                row["ratios_to_a"] = {
                    k: v / base for k, v in row.items() if k[:2] in ("c_", "e_", "f_", "g_")
                }
                rows.append(row)
                print(row, flush=True)
                continue
            row["b_ours_mlp"] = steps_per_s(PhotonicSNNTD3, "MlpPolicy", env_id, arch, args.steps)
            for T in (1, 4):
                row[f"c_ours_spiking_T{T}"] = steps_per_s(
                    PhotonicSNNTD3, "SpikingMlpPolicy", env_id, arch, args.steps, time_steps=T
                )
            if size == "small":
                row["d_ours_aware_T4"] = steps_per_s(
                    PhotonicSNNTD3, "SpikingMlpPolicy", env_id, arch, args.steps, aware=True, time_steps=4
                )
                row["aware_vs_spiking_T4"] = row["d_ours_aware_T4"] / row["c_ours_spiking_T4"]
            row["floor_ms_per_step"] = floor_ms(env_id, arch)
            row["ratios_to_a"] = {k: v / base for k, v in row.items() if k[:2] in ("b_", "c_", "d_")}
            rows.append(row)
            print(row, flush=True)
    out = write_json(
        f"throughput{args.tag}.json", {"command": " ".join(sys.argv), "args": vars(args), "rows": rows}
    )
    print(f"wrote {out}")
    print("\n| env | sizes | (a) SB3 TD3 | (b) ours MLP | (c) spiking T=1 | (c) spiking T=4 | floor |")
    print("|---|---|---|---|---|---|---|")
    aware = [r for r in rows if "d_ours_aware_T4" in r]
    suite = [r for r in rows if r["size"] == "suite"]
    for r in (r for r in rows if r["size"] != "suite"):
        q = r["ratios_to_a"]
        cells = [
            f"{r[k]:.0f}/s ({q[k]:.2f}x)" for k in ("b_ours_mlp", "c_ours_spiking_T1", "c_ours_spiking_T4")
        ]
        print(
            f"| {r['env']} | {r['size']} | {r['a_sb3_td3']:.0f}/s | "
            + " | ".join(cells)
            + f" | {r['floor_ms_per_step']:.2f} ms |"
        )
    print("\n| env | (c) spiking T=4 | (d) hardware-aware T=4 | (d) / (c) |")
    print("|---|---|---|---|")
    for r in aware:
        c, d = r["c_ours_spiking_T4"], r["d_ours_aware_T4"]
        print(f"| {r['env']} | {c:.0f}/s | {d:.0f}/s | {r['aware_vs_spiking_T4']:.2f} |")
    print(
        "\n| env | (a) SB3 TD3, actor 64x64, critics 256x256 | (c) spiking T=4 | (e) suite, proxy "
        "| (f) suite | (g) suite, every layer in tile phases | (g) / (f) |"
    )
    print("|---|---|---|---|---|---|---|")
    keys = ("c_ours_spiking_T4", "e_ours_suite_preset", "f_ours_suite_no_proxy", "g_ours_suite_tiled_phases")
    for r in suite:
        q = r["ratios_to_a"]
        cells = [f"{r[k]:.0f}/s ({q[k]:.2f}x)" for k in keys]
        ratio = r["tiled_phases_vs_suite"]
        print(f"| {r['env']} | {r['a_sb3_td3']:.0f}/s | " + " | ".join(cells) + f" | {ratio:.2f} |")


if __name__ == "__main__":
    main()
