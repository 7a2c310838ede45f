"""Command line training in the rl-zoo style.

    python -m sb3_photonic_snn.train --env Pendulum-v1 [--pipeline software|hybrid] [-n STEPS] [--seed S]

``--pipeline hybrid`` pretrains for ``n_timesteps`` (the yaml's ``hardware.map_step``), maps the MZI layer
onto the simulated chip, then fine-tunes ``hardware.finetune_steps`` more with it on the chip.  Runs go to
``LOG_FOLDER/photonic_snn_td3/ENV_k/``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import re
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from sb3_photonic_snn.callbacks import HardwareEvalCallback
from sb3_photonic_snn.cli.checks import check_entry
from sb3_photonic_snn.cli.common import check_env_id, run_cli
from sb3_photonic_snn.cli.config import ConfigError, apply_overrides, load_hyperparams, resolve_hardware
from sb3_photonic_snn.cli.summary import summarize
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
    p.add_argument("--preset", default=None, help="a named entry ENV:PRESET of the yaml, e.g. best or paper")
    p.add_argument("-params", "--hyperparams", nargs="+", default=[], metavar="KEY:VALUE", help="overrides")
    p.add_argument("--tensorboard-log", default="", help="TensorBoard log dir")
    p.add_argument("-P", "--progress", action="store_true", help="show a progress bar")
    p.add_argument("-i", "--trained-agent", default="", help="continue training this model zip")
    p.add_argument("--save-freq", type=int, default=-1, help="checkpoint every N steps")
    p.add_argument(
        "--save-replay-buffer",
        action="store_true",
        help="save the replay buffer with checkpoints and at the end",
    )
    p.add_argument("--pipeline", default="software", choices=["software", "hybrid"])
    p.add_argument("--device", default="auto")
    p.add_argument(
        "--num-threads",
        type=int,
        default=1,
        help="torch threads (default 1: the paper's sizes run fastest on one; -1 keeps torch's default)",
    )
    p.add_argument("--verbose", type=int, default=1)
    args = p.parse_args(argv)
    args.command_line = list(sys.argv[1:] if argv is None else argv)  # for command.txt
    return args


def next_run_dir(log_folder: str, env_id: str) -> Path:
    """``LOG_FOLDER/photonic_snn_td3/ENV_k`` for the next free k; a run started at the same moment in the
    same folder takes the number after (mkdir is the lock)."""
    base = Path(log_folder) / ALGO
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"cannot create the log folder {base}: {err}") from err
    taken = [
        int(m.group(1)) for d in base.iterdir() if (m := re.fullmatch(re.escape(env_id) + r"_(\d+)", d.name))
    ]
    for k in itertools.count(max(taken, default=0) + 1):
        run = base / f"{env_id}_{k}"
        try:
            run.mkdir()
        except FileExistsError:
            continue
        except OSError as err:
            raise ConfigError(f"cannot create the run folder {run}: {err}") from err
        return run
    raise AssertionError("unreachable")


def replay_buffer_for(model_path: Path) -> Path:
    """The replay buffer saved with a model, the zoo's way: ``rl_model_replay_buffer_N_steps.pkl`` for
    the checkpoint ``rl_model_N_steps.zip``, else ``replay_buffer.pkl`` beside the model."""
    m = re.fullmatch(r"(.+)_(\d+)_steps\.zip", model_path.name)
    if m:
        return model_path.with_name(f"{m.group(1)}_replay_buffer_{m.group(2)}_steps.pkl")
    return model_path.parent / "replay_buffer.pkl"


def action_noise(entry: dict[str, Any], n_actions: int):
    kind, std = entry.get("noise_type"), float(entry.get("noise_std", 0.1))
    if kind in (None, "none"):
        return None
    if kind == "normal":
        return NormalActionNoise(np.zeros(n_actions), std * np.ones(n_actions))
    if kind == "ornstein-uhlenbeck":
        return OrnsteinUhlenbeckActionNoise(np.zeros(n_actions), std * np.ones(n_actions))
    raise ConfigError(f"unknown noise_type {kind!r}; use 'normal', 'ornstein-uhlenbeck' or 'none'")


def build_model(args: argparse.Namespace, entry: dict[str, Any], env) -> PhotonicSNNTD3:
    tb = args.tensorboard_log or None
    if args.trained_agent:
        return _resume(Path(args.trained_agent), env, args, tb)
    kwargs = {k: entry[k] for k in TD3_ARGS if k in entry}
    for k in ("buffer_size", "learning_starts", "batch_size", "gradient_steps"):
        if k in kwargs:
            kwargs[k] = int(kwargs[k])
    try:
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
    except TypeError as err:  # an unknown policy_kwargs key reaches a constructor
        raise ConfigError(f"bad policy_kwargs or hyperparameter: {err}") from err


def _resume(path: Path, env, args: argparse.Namespace, tb: str | None) -> PhotonicSNNTD3:
    """The model to continue (``run`` checked that it exists), with its own replay buffer if one was
    saved with it (and only that one)."""
    model = PhotonicSNNTD3.load(path, env=env, device=args.device, tensorboard_log=tb)
    buffer = replay_buffer_for(path)
    if buffer.is_file():  # SB3's replay buffer format, its own pickle: see the README's security note
        try:
            model.load_replay_buffer(buffer)
        except Exception as err:
            raise ConfigError(f"cannot read the replay buffer {buffer}: {type(err).__name__}: {err}") from err
        print(f"continuing from {path} with its replay buffer {buffer.name}")
    else:
        print(f"continuing from {path} with an empty replay buffer ({buffer.name} not found)")
    return model


def run(args: argparse.Namespace) -> dict[str, Any]:
    check_env_id(args.env)
    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)
    entry, note = load_hyperparams(args.env, args.yaml_file, args.preset)
    print(note)
    entry = apply_overrides(entry, args.hyperparams)
    check_entry(entry, note.split(": ", 1)[-1])
    if args.trained_agent and not Path(args.trained_agent).is_file():
        raise ConfigError(f"trained agent not found: {args.trained_agent}")
    run_dir = next_run_dir(args.log_folder, args.env)
    try:
        return _train(args, entry, run_dir)
    except BaseException as err:  # an interrupt too: the folder says what happened and what it kept
        _mark_failed(run_dir, err)
        raise


def _train(args: argparse.Namespace, entry: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    (run_dir / "command.txt").write_text(
        shlex.join(["python", "-m", "sb3_photonic_snn.train", *args.command_line]) + "\n"
    )
    (run_dir / "args.yml").write_text(yaml.safe_dump(vars(args), sort_keys=True))
    (run_dir / "config.yml").write_text(yaml.safe_dump(_plain(entry), sort_keys=True))
    n_steps = int(args.n_timesteps if args.n_timesteps > 0 else entry["n_timesteps"])
    hw = resolve_hardware(dict(entry.get("hardware") or {}))
    hybrid = args.pipeline == "hybrid"
    pretrain = (
        int(args.n_timesteps if args.n_timesteps > 0 else hw.get("map_step", n_steps)) if hybrid else n_steps
    )
    env = make_vec_env(args.env, n_envs=1, seed=args.seed, monitor_dir=str(run_dir))
    model = build_model(args, entry, env)
    states = _probe_states(args.env, args.seed, 200)
    callbacks = _callbacks(args, run_dir, states)
    chip = _chip(model, hw) if hybrid else None
    learn = dict(callback=callbacks, progress_bar=args.progress, tb_log_name=args.env)
    t0 = time.perf_counter()
    model.learn(pretrain, reset_num_timesteps=not args.trained_agent, **learn)
    stages: dict[str, Any] = {}
    if chip is not None:
        model.save(run_dir / f"{args.env}_pretrained.zip")  # a failure while mapping loses nothing
        stages = _map_and_finetune(model, chip, hw, args, states, learn)
    wall = time.perf_counter() - t0
    model.save(run_dir / f"{args.env}.zip")
    if args.save_replay_buffer:
        model.save_replay_buffer(run_dir / "replay_buffer.pkl")
    return summarize(model, args, run_dir, states, wall, hw["mapping"] if hybrid else None, stages)


def _map_and_finetune(
    model: PhotonicSNNTD3, chip: SimulatedChip, hw: dict[str, Any], args, states: np.ndarray, learn: dict
) -> dict[str, Any]:
    """Map, fine-tune, and what the summary reports of the stages: the rewards before mapping and right
    after it, and the pre-mapping network's actions (for the change that mapping and fine-tuning made)."""
    from sb3_photonic_snn.evaluation import episode_rewards

    n, seed = max(args.eval_episodes, 1), args.seed + 3000
    stages = {"before_mapping": episode_rewards(model, args.env, n, seed)}
    stages["pre_mapping_actions"] = model.predict(states, deterministic=True)[0]
    model.train_with_read_noise = bool(hw.get("read_noise", False))
    result = model.map_to_chip(chip, install=hw.get("mode", "static"), **dict(hw["calibration"]))
    if args.verbose:
        print(f"mapped the MZI layer: cosine {result.cosine:.4f}, {result.n_measurements} measurements")
    stages["after_mapping"] = episode_rewards(model, args.env, n, seed)
    mapped_at = stages["mapped_at_step"] = model.num_timesteps
    model.learn(int(hw.get("finetune_steps", 0)), reset_num_timesteps=False, **learn)
    model.logger.record("hardware/calibration_cosine", result.cosine)  # learn() made a new logger
    model.logger.record("hardware/calibration_measurements", result.n_measurements)
    model.logger.dump(mapped_at)
    return stages


def _callbacks(args: argparse.Namespace, run_dir: Path, states: np.ndarray) -> list[BaseCallback]:
    callbacks: list[BaseCallback] = []
    if args.eval_freq > 0:
        eval_env = Monitor(gym.make(args.env))
        eval_env.reset(seed=args.seed + 1000)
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
        save_buffer = args.save_replay_buffer
        callbacks.append(
            CheckpointCallback(args.save_freq, str(run_dir), "rl_model", save_replay_buffer=save_buffer)
        )
    return callbacks


def _chip(model: PhotonicSNNTD3, hw: dict[str, Any]) -> SimulatedChip:
    """The simulated chip of the hybrid pipeline (hardware-aware training, if asked, starts here)."""
    if not getattr(model.policy, "has_mzi_layer", False):
        raise ConfigError("--pipeline hybrid needs a spiking actor with a hidden-to-hidden layer to map")
    topology = hw.get("topology", "paper")
    if hw.get("hardware_aware") and model.hardware_mode is None:
        model.enable_hardware_aware(topology)
    n = model.policy.actor.mzi_shape[0]
    return SimulatedChip(topology, n, hw.get("preset", "typical"), seed=int(hw.get("chip_seed", 0)))


def _mark_failed(run_dir: Path, err: BaseException) -> None:
    kept = sorted(p.name for p in run_dir.iterdir() if p.name != "summary.json")
    summary = {"status": "failed", "error": f"{type(err).__name__}: {err}", "files": kept}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"the run failed; {run_dir / 'summary.json'} says so and lists what it kept", file=sys.stderr)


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


def main(argv: list[str] | None = None) -> int:
    return run_cli(run, parse_args(argv))[0]


if __name__ == "__main__":
    raise SystemExit(main())
