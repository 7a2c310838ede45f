"""The paper's pipeline end to end: pretrain in software, map the MZI layer onto a simulated chip,
fine-tune with it on the chip, then compare hardware with software.

    python benchmarks/pipeline.py [--env Pendulum-v1] [--pretrain 30000] [--finetune 10000] [--seed 0]
    python benchmarks/pipeline.py --env HalfCheetah-v4 --pretrain 20000 --finetune 5000 --variants paper
    python benchmarks/pipeline.py --map characterize --tag _char   # model-based mapping, in situ table

Variants (``--variants``): ``paper`` (paper topology, typical chip, SPGD from random voltages: the paper's
procedure), ``svd`` (svd topology, same chip, same procedure) and ``aware`` (hardware-aware: the MZI
layer trained in the paper topology's phase parametrization from the start, then mapped the same way).
``--map characterize`` maps instead with an offset table measured in situ
(``offsets='characterize'``): the target programmed by the ideal model plus Gauss-Newton steps, or,
for ``aware``, the trained phases programmed with the table; then SPGD refines.
Writes ``benchmarks/out/pipeline_<env><tag>.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.noise import NormalActionNoise

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.callbacks import HybridFineTuneCallback
from sb3_photonic_snn.evaluation import (
    action_deviation,
    collect_states,
    compare_actions,
    compare_rewards,
    layer_output_error,
)
from sb3_photonic_snn.photonics import SimulatedChip

SETTINGS = {
    "Pendulum-v1": dict(time_steps=1, gamma=0.98, buffer_size=200_000, learning_starts=10_000),
    "HalfCheetah-v4": dict(time_steps=4, gamma=0.99, buffer_size=1_000_000, learning_starts=10_000),
}


def make_model(env_id: str, seed: int) -> PhotonicSNNTD3:
    s = SETTINGS[env_id]
    probe = PhotonicSNNTD3("MlpPolicy", env_id, _init_setup_model=False)
    n_act = probe.action_space.shape[0]
    return PhotonicSNNTD3(
        "SpikingMlpPolicy",
        env_id,
        learning_rate=1e-3,
        gamma=s["gamma"],
        buffer_size=s["buffer_size"],
        learning_starts=min(s["learning_starts"], 10_000),
        action_noise=NormalActionNoise(np.zeros(n_act), 0.1 * np.ones(n_act)),
        policy_kwargs=dict(time_steps=s["time_steps"], net_arch=dict(pi=[16, 16], qf=[32, 32])),
        seed=seed,
    )


def hardware_figures(model: PhotonicSNNTD3, env_id: str, states: np.ndarray, episodes: int) -> dict:
    err = layer_output_error(model, states)
    return {
        "rewards": compare_rewards(model, env_id, episodes),
        "action_deviation": action_deviation(model, states),
        "layer_error_mean": err["mean"],
        "layer_error_std": err["std"],
    }


def run_variant(variant: str, args: argparse.Namespace, pretrained: Path | None) -> dict:
    t0 = time.perf_counter()
    topology = "svd" if variant == "svd" else "paper"
    chip = SimulatedChip(topology, 16, "typical", seed=args.seed)
    if pretrained is not None and variant != "aware":
        model = PhotonicSNNTD3.load(pretrained, env=make_model(args.env, args.seed).get_env())
        model.load_replay_buffer(pretrained.with_suffix(".buffer.pkl"))  # SB3's own format, temp file
    else:
        model = make_model(args.env, args.seed)
        if variant == "aware":
            model.enable_hardware_aware(topology)
        model.learn(args.pretrain)
    software_only = compare_rewards(model, args.env, args.episodes)  # aware: the phase layer in software
    states = collect_states(model, args.env, args.states, seed=args.seed)
    model.learning_starts = 0
    how = {"init": "random"}  # the paper's procedure
    if args.map == "characterize":  # aware: no init, so the callback programs the trained phases
        how = (
            {"offsets": "characterize"}
            if variant == "aware"
            else {"init": "model", "offsets": "characterize"}
        )
    mapping = HybridFineTuneCallback(
        chip, at_step=0, mode=args.mode, iterations=args.iterations, seed=args.seed, **how
    )
    model.learn(0, callback=mapping, reset_num_timesteps=False)  # map + swap only: measure before fine-tuning
    before = hardware_figures(model, args.env, states, args.episodes)
    model.learn(args.finetune, reset_num_timesteps=False)
    after = hardware_figures(model, args.env, states, args.episodes)
    if args.mode == "live":  # compare in static form too: the same model with the frozen equivalent
        model.install_hardware(model.hardware_layer("static"))
    static_model = model
    live = PhotonicSNNTD3.load(_save_tmp(model, variant, args))  # also checks the round trip
    live.install_hardware(live.hardware_layer("live"))
    static_vs_live = compare_actions(static_model, live, states)
    deployed_states = collect_states(static_model, args.env, args.states, seed=args.seed, deployed=True)
    static_vs_live_deployed = compare_actions(static_model, live, deployed_states)
    return {
        "variant": variant,
        "topology": topology,
        "calibration_cosine": model.calibration.cosine,
        "calibration_measurements": model.calibration.n_measurements,
        "pretrained_software_reward": software_only["software"],
        "mapped_before_finetune": before,
        "after_finetune": after,
        "static_vs_live_action_deviation": static_vs_live,  # on the pretrained policy's states
        "static_vs_live_on_deployed_states": static_vs_live_deployed,
        "wall_s": time.perf_counter() - t0,
    }


def _save_tmp(model: PhotonicSNNTD3, variant: str, args: argparse.Namespace) -> Path:
    path = Path("benchmarks/out/tmp") / f"pipeline_{args.env}_{variant}_{args.seed}{args.tag}.zip"
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Pendulum-v1", choices=sorted(SETTINGS))
    p.add_argument("--pretrain", type=int, default=30_000)
    p.add_argument("--finetune", type=int, default=10_000)
    p.add_argument("--iterations", type=int, default=2000, help="SPGD iterations of the mapping")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--states", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variants", nargs="+", default=["paper", "svd", "aware"])
    p.add_argument("--tag", default="", help="suffix of the output file")
    p.add_argument(
        "--map",
        default="random",
        choices=["random", "characterize"],
        help="mapping: SPGD from random voltages (the paper's) or from a characterized model start",
    )
    p.add_argument(
        "--mode", default="static", choices=["static", "live"], help="the chip path during fine-tuning"
    )
    args = p.parse_args()
    th.set_num_threads(1)
    pretrained = None
    if any(v != "aware" for v in args.variants):
        model = make_model(args.env, args.seed)
        model.learn(args.pretrain)
        pretrained = Path("benchmarks/out/tmp") / f"pretrained_{args.env}_{args.seed}{args.tag}.zip"
        pretrained.parent.mkdir(parents=True, exist_ok=True)
        model.save(pretrained)
        model.save_replay_buffer(pretrained.with_suffix(".buffer.pkl"))
    results = []
    for variant in args.variants:
        r = run_variant(variant, args, pretrained)
        results.append(r)
        a = r["after_finetune"]
        print(
            f"{variant}: calibration cos {r['calibration_cosine']:.3f}; pretrained software "
            f"{r['pretrained_software_reward']['mean']:.1f}; hardware before fine-tune "
            f"{r['mapped_before_finetune']['rewards']['hardware']['mean']:.1f}, after "
            f"{a['rewards']['hardware']['mean']:.1f} +- {a['rewards']['hardware']['std']:.1f}; action dev "
            f"before {r['mapped_before_finetune']['action_deviation']['mean_pct']:.2f}% after "
            f"{a['action_deviation']['mean_pct']:.2f}%; static vs live "
            f"{r['static_vs_live_action_deviation']['mean_pct']:.2f}% (on the hardware policy's own states "
            f"{r['static_vs_live_on_deployed_states']['mean_pct']:.2f}%)",
            flush=True,
        )
    out = write_json(
        f"pipeline_{args.env}{args.tag}.json",
        {"command": " ".join(sys.argv), "args": vars(args), "results": results},
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
