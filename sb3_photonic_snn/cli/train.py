"""Command line training in the rl-zoo style.

    python -m sb3_photonic_snn.train --env Pendulum-v1 [--pipeline software|hybrid] [-n STEPS] [--seed S]

``--pipeline hybrid`` pretrains for ``n_timesteps`` (the yaml's ``hardware.map_step``), maps the MZI layer
onto the simulated chip, then fine-tunes ``hardware.finetune_steps`` more with it on the chip.  Runs go to
``LOG_FOLDER/photonic_snn_td3/ENV_k/``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_photonic_snn.callbacks import HardwareEvalCallback, HybridFineTuneCallback
from sb3_photonic_snn.cli.common import check_env_id, run_cli
from sb3_photonic_snn.cli.config import ConfigError, apply_overrides, load_hyperparams
from sb3_photonic_snn.photonics import SimulatedChip
from sb3_photonic_snn.td3 import PhotonicSNNTD3

ALGO = "photonic_snn_td3"
TD3_ARGS = (
    "learning_starts", "gamma", "buffer_size", "batch_size", "learning_rate", "train_freq", "gradient_steps",
    "tau", "policy_delay", "target_policy_noise", "target_noise_clip",
)  # fmt: skip


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m sb3_photonic_snn.train", description=__doc__.split("\n")[0])
    p.add_argument("--algo", default=ALGO, choices=[ALGO], help="kept for zoo familiarity")
    p.add_argument("--env", required=True, help="environment id, e.g. Pendulum-v1")
    p.add_argument("-n", "--n-timesteps", type=int, default=-1, help="overrides n_timesteps of the yaml")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-freq", type=int, default=25_000, help="evaluate every N steps (-1: never)")
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("-f", "--log-folder", default="logs")
    p.add_argument(
        "--yaml-file", default=None, help="hyperparameter file (default: hyperparams/photonic_snn_td3.yml)"
    )
    p.add_argument("-params", "--hyperparams", nargs="+", default=[], metavar="KEY:VALUE", help="overrides")
    p.add_argument("--tensorboard-log", default="", help="TensorBoard log dir")
    p.add_argument("-P", "--progress", action="store_true", help="show a progress bar")
    p.add_argument("-i", "--trained-agent", default="", help="continue training this model zip")
    p.add_argument("--save-freq", type=int, default=-1, help="checkpoint (with replay buffer) every N steps")
    p.add_argument("--pipeline", default="software", choices=["software", "hybrid"])
    p.add_argument("--device", default="auto")
    p.add_argument("--verbose", type=int, default=1)
    return p.parse_args(argv)


def next_run_dir(log_folder: str, env_id: str) -> Path:
    base = Path(log_folder) / ALGO
    base.mkdir(parents=True, exist_ok=True)
    taken = [
        int(m.group(1)) for d in base.iterdir() if (m := re.fullmatch(re.escape(env_id) + r"_(\d+)", d.name))
    ]
    run = base / f"{env_id}_{max(taken, default=0) + 1}"
    run.mkdir()
    return run


def action_noise(entry: dict[str, Any], n_actions: int):
    kind, std = entry.get("noise_type"), float(entry.get("noise_std", 0.1))
    if kind in (None, "none"):
        return None
    if kind == "normal":
        return NormalActionNoise(np.zeros(n_actions), std * np.ones(n_actions))
    if kind == "ornstein-uhlenbeck":
        return OrnsteinUhlenbeckActionNoise(np.zeros(n_actions), std * np.ones(n_actions))
    raise ConfigError(f"unknown noise_type {kind!r}; use 'normal', 'ornstein-uhlenbeck' or 'none'")


def build_model(args: argparse.Namespace, entry: dict[str, Any], env, run_dir: Path) -> PhotonicSNNTD3:
    tb = args.tensorboard_log or None
    if args.trained_agent:
        path = Path(args.trained_agent)
        if not path.is_file():
            raise ConfigError(f"trained agent not found: {path}")
        model = PhotonicSNNTD3.load(path, env=env, device=args.device, tensorboard_log=tb)
        buffers = sorted(path.parent.glob("*replay_buffer*.pkl"), key=lambda p: p.stat().st_mtime)
        if buffers:  # SB3's replay buffer format (its own pickle), written by --save-freq checkpoints
            model.load_replay_buffer(buffers[-1])
            print(f"continuing from {path} with replay buffer {buffers[-1].name}")
        return model
    kwargs = {k: entry[k] for k in TD3_ARGS if k in entry}
    for k in ("buffer_size", "learning_starts", "batch_size", "gradient_steps"):
        if k in kwargs:
            kwargs[k] = int(kwargs[k])
    return PhotonicSNNTD3(
        entry.get("policy", "SpikingMlpPolicy"),
        env,
        action_noise=action_noise(entry, env.action_space.shape[0]),
        policy_kwargs=entry.get("policy_kwargs") or None,
        tensorboard_log=tb,
        seed=args.seed,
        device=args.device,
        verbose=args.verbose,
        **kwargs,
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    check_env_id(args.env)
    entry, note = load_hyperparams(args.env, args.yaml_file)
    print(note)
    entry = apply_overrides(entry, args.hyperparams)
    run_dir = next_run_dir(args.log_folder, args.env)
    (run_dir / "command.txt").write_text(" ".join(["python -m sb3_photonic_snn.train", *sys.argv[1:]]) + "\n")
    (run_dir / "args.yml").write_text(yaml.safe_dump(vars(args), sort_keys=True))
    (run_dir / "config.yml").write_text(yaml.safe_dump(_plain(entry), sort_keys=True))
    n_steps = int(args.n_timesteps if args.n_timesteps > 0 else entry["n_timesteps"])
    hw = dict(entry.get("hardware") or {})
    hybrid = args.pipeline == "hybrid"
    map_step = int(args.n_timesteps if args.n_timesteps > 0 else hw.get("map_step", n_steps))
    total = map_step + int(hw.get("finetune_steps", 0)) if hybrid else n_steps

    env = make_vec_env(args.env, n_envs=1, seed=args.seed, monitor_dir=str(run_dir))
    model = build_model(args, entry, env, run_dir)
    eval_env = Monitor(gym.make(args.env))
    eval_env.reset(seed=args.seed + 1000)
    states = _probe_states(args.env, args.seed, 200)
    callbacks: list[BaseCallback] = []
    if args.eval_freq > 0:
        callbacks.append(
            HardwareEvalCallback(
                eval_env,
                states=states,
                best_model_save_path=str(run_dir),
                log_path=str(run_dir),
                eval_freq=args.eval_freq,
                n_eval_episodes=args.eval_episodes,
                deterministic=True,
                verbose=args.verbose,
            )
        )
    if args.save_freq > 0:
        callbacks.append(
            CheckpointCallback(args.save_freq, str(run_dir), "rl_model", save_replay_buffer=True)
        )
    chip = None
    if hybrid:
        if not getattr(model.policy, "has_mzi_layer", False):
            raise ConfigError("--pipeline hybrid needs a spiking actor with a hidden-to-hidden layer to map")
        topology = hw.get("topology", "paper")
        if hw.get("hardware_aware") and model.hardware_mode is None:
            model.enable_hardware_aware(topology)
        chip = SimulatedChip(
            topology,
            model.policy.actor.mzi_shape[0],
            hw.get("preset", "typical"),
            seed=int(hw.get("chip_seed", 0)),
        )
        calibration = dict(hw.get("calibration") or {})
        callbacks.append(
            HybridFineTuneCallback(
                chip, at_step=map_step, mode=hw.get("mode", "static"), verbose=args.verbose, **calibration
            )
        )
    t0 = time.perf_counter()
    model.learn(
        total,
        callback=callbacks,
        progress_bar=args.progress,
        tb_log_name=args.env,
        reset_num_timesteps=not args.trained_agent,
    )
    wall = time.perf_counter() - t0
    model.save(run_dir / f"{args.env}.zip")
    return summarize(model, args, run_dir, states, wall, hybrid)


def _probe_states(env_id: str, seed: int, n: int) -> np.ndarray:
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed + 2000)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()
    return np.asarray(out, dtype=np.float32)


def _plain(value: Any) -> Any:
    """yaml-safe copy (tuples to lists, classes to their names)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, type):
        return f"{value.__module__}.{value.__name__}"
    return value


def summarize(
    model: PhotonicSNNTD3, args, run_dir: Path, states: np.ndarray, wall: float, hybrid: bool
) -> dict:
    from sb3_photonic_snn.evaluation import action_deviation, compare_rewards

    rewards = compare_rewards(model, args.env, max(args.eval_episodes, 1), seed=args.seed + 3000)
    summary: dict[str, Any] = {
        "env": args.env,
        "pipeline": args.pipeline,
        "steps": int(model.num_timesteps),
        "wall_s": wall,
        "software_reward": rewards["software"],
        "run_dir": str(run_dir),
        "model": str(run_dir / f"{args.env}.zip"),
    }
    if model.calibration is not None:
        cal_dir = model.calibration.save(run_dir / "calibration")
        from sb3_photonic_snn.cli.plots import similarity_curve

        cal = model.calibration
        similarity_curve(
            {"cosine similarity": (cal.measurements_history, cal.cosine_history)},
            cal_dir / "similarity.png",
            "measurements",
            f"{args.env}: final {cal.cosine:.4f}",
        )
        summary["calibration_cosine"] = cal.cosine
        summary["calibration_dir"] = str(cal_dir)
    if hybrid and model.hardware_mode is not None:
        summary["hardware_reward"] = rewards["hardware"]
        summary["action_deviation_pct"] = action_deviation(model, states)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    print_summary(summary)
    return summary


def print_summary(s: dict[str, Any]) -> None:
    rows = [
        ("env", s["env"]),
        ("pipeline", s["pipeline"]),
        ("steps", f"{s['steps']} in {s['wall_s']:.0f} s"),
        ("software reward", f"{s['software_reward']['mean']:.1f} +- {s['software_reward']['std']:.1f}"),
    ]
    if "hardware_reward" in s:
        rows.append(
            ("hardware reward", f"{s['hardware_reward']['mean']:.1f} +- {s['hardware_reward']['std']:.1f}")
        )
    if "calibration_cosine" in s:
        rows.append(("calibration similarity", f"{s['calibration_cosine']:.4f}"))
    if "action_deviation_pct" in s:
        d = s["action_deviation_pct"]
        rows.append(("hw vs sw action deviation", f"{d['mean_pct']:.2f}% mean, {d['p95_pct']:.2f}% p95"))
    rows += [("model", s["model"]), ("run folder", s["run_dir"])]
    width = max(len(k) for k, _ in rows)
    print("\n" + "-" * (width + 40))
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    print("-" * (width + 40))


def main(argv: list[str] | None = None) -> int:
    return run_cli(run, parse_args(argv))[0]


if __name__ == "__main__":
    raise SystemExit(main())
