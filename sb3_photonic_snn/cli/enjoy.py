"""Watch or record a trained agent, the zoo's ``enjoy`` and ``record_video`` for our runs.

    python -m sb3_photonic_snn.enjoy --env HalfCheetah-v4 -f logs [--exp-id K] [--load-best]
        [--load-checkpoint N] [--record VIDEO_FOLDER --video-length STEPS] [--no-render]

The env comes from the zoo's ``create_test_env`` (wrappers, saved ``VecNormalize`` statistics), the video
from SB3's ``VecVideoRecorder`` (what the zoo's ``record_video`` uses).  The run's ``config.yml`` is read
with our safe parser: the zoo's enjoy reads it with ``yaml.UnsafeLoader`` and ``eval``s ``normalize``.
Headless machines render MuJoCo with ``MUJOCO_GL=egl`` (or ``osmesa``).  Gymnasium's HalfCheetah and
Ant look from a fixed free camera, so the agent runs out of the picture within two seconds; where the
env's model has a ``track`` camera and no camera is named, the picture comes from that one.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_photonic_snn.cli.common import (
    BACKEND_HELP,
    add_remote_flags,
    add_version,
    load_hint,
    remote_kwargs,
    run_cli,
    run_file,
)
from sb3_photonic_snn.cli.config import ConfigError, parse_dict_strings, parse_kwargs
from sb3_photonic_snn.cli.experiment import ALGO, register
from sb3_photonic_snn.pipeline.chips import chip_from_flag


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m sb3_photonic_snn.enjoy", description=__doc__.split("\n")[0])
    add_version(p)
    add_remote_flags(p)
    add = p.add_argument
    add("--env", required=True)
    add("--algo", default=ALGO)
    add("-f", "--log-folder", default="logs", help="the train command's log folder")
    add("--exp-id", type=int, default=0, help="run number ENV_K (0: the latest); in zoo/: the seed folder")
    add("--preset", default=None, help="in zoo/'s layout (ENV_PRESET/seed_K): the preset (default: best)")
    add("--model", default=None, help="a model zip (instead of -f/--exp-id)")
    add("--load-best", action="store_true", help="the run's best_model.zip")
    add("--load-checkpoint", type=int, default=None, help="the run's rl_model_N_steps.zip")
    add("-n", "--n-timesteps", type=int, default=1000, help="steps to play")
    add("--seed", type=int, default=0)
    add("--stochastic", action="store_true", help="sample actions (default: deterministic)")
    add("--no-render", action="store_true", help="play without a window (prints the returns)")
    add("--record", default=None, metavar="FOLDER", help="record an mp4 into FOLDER instead of a window")
    add("--video-length", type=int, default=200, help="steps to record")
    add("--env-kwargs", nargs="+", metavar="KEY:VALUE", help="env constructor arguments (over the run's)")
    add("--backend", default=None, metavar="MODULE:FACTORY", help=BACKEND_HELP)
    add("--trust-pickle", action="store_true", help="load with SB3's unpickling loader (default: without)")
    add(
        "--hardware",
        default=None,
        choices=["live", "static"],
        help="the mapped layers' mode: live (default: every forward measured, as deployed) or static",
    )
    add("--device", default="auto", help="torch device of the networks (auto, cpu, cuda ...)")
    return p.parse_args(argv)


def play_mode(model: Any, args: argparse.Namespace) -> str | None:
    """The mode the mapped layers play in, said on the terminal: ``--hardware``, live by default (as
    evaluate's report leads with); static where the model's chip cannot be had (a lab's driver without
    ``--backend``), which ``--hardware live`` refuses.  None for a model with nothing on a chip."""
    mapped = model.hardware.mapped() if hasattr(model, "hardware") else []
    if not mapped:
        print("playing in software: nothing of this model is on a chip")
        return None
    chipless = [slot.name for slot in mapped if slot.backend is None]
    mode = args.hardware or "live"
    if chipless and mode == "live":
        if args.hardware == "live":
            raise ConfigError(
                f"{chipless} have no chip here (a lab's driver): pass --backend, or --hardware static"
            )
        mode = "static"
    where = "every forward measured on its chip" if mode == "live" else "the saved hardware-equivalent matrix"
    chips = ", ".join(repr(slot.backend) for slot in mapped if slot.backend is not None) or "no chip here"
    print(f"playing with {', '.join(slot.name for slot in mapped)} in {mode} mode ({where}; {chips})")
    return mode


def find_model(args: argparse.Namespace) -> Path:
    """The model file the flags name, in the zoo's run layout."""
    from rl_zoo3.utils import get_latest_run_id

    if args.model:
        path = Path(args.model)
    else:
        base = Path(args.log_folder) / args.algo
        k = args.exp_id or get_latest_run_id(str(base), args.env)
        run = base / f"{args.env}_{k}"
        if not run.is_dir() or args.preset:
            run = zoo_run(base, args) or run
        if not run.is_dir():
            raise ConfigError(f"no run folder {run} (train one, or give --model)")
        name = f"{args.env}.zip"
        if args.load_best:
            name = "best_model.zip"
        elif args.load_checkpoint is not None:
            name = f"rl_model_{args.load_checkpoint}_steps.zip"
        path = run / name
    if not path.is_file():
        raise ConfigError(f"model not found: {path}")
    return path


def zoo_run(base: Path, args: argparse.Namespace) -> Path | None:
    """The run folder in ``zoo/``'s layout, ``ENV_PRESET/seed_K`` or a single run ``ENV_PRESET``
    (``--preset``, default ``best`` or the env's only preset; ``--exp-id`` K, default 0), or None when
    ``base`` has none for the env (numbered runs ``ENV_k`` are the zoo's own layout, not presets)."""
    folders = {d.name.removeprefix(f"{args.env}_"): d for d in base.glob(f"{args.env}_*") if d.is_dir()}
    presets = sorted(
        name for name, d in folders.items()
        if not name.isdigit() and ((d / "seed_0").is_dir() or (d / f"{args.env}.zip").is_file())
    )  # fmt: skip
    if not presets:
        return None
    preset = args.preset or ("best" if "best" in presets or len(presets) != 1 else presets[0])
    if preset not in presets:
        raise ConfigError(f"no preset {preset!r} for {args.env} in {base}: choose --preset from {presets}")
    folder = folders[preset]
    seeds = sorted(d.name.removeprefix("seed_") for d in folder.glob("seed_*"))
    if not seeds:  # one run, no seed folders
        return folder
    run = folder / f"seed_{args.exp_id}"
    if not run.is_dir():
        raise ConfigError(f"no {run.name} in {folder}: choose --exp-id from {seeds}")
    return run


def _recorded(run: Path, name: str) -> dict[str, Any]:
    """A run's ``config.yml`` or ``args.yml`` as a dict (empty where the run has none)."""
    path = run_file(run, name)
    return dict((yaml.safe_load(path.read_text()) or {}) if path.is_file() else {})


def _hyperparams(run: Path) -> dict[str, Any]:
    entry = parse_dict_strings(_recorded(run, "config.yml"))
    return {"normalize": bool(entry.get("normalize")), "env_wrapper": entry.get("env_wrapper")} | (
        {"frame_stack": entry["frame_stack"]} if entry.get("frame_stack") else {}
    )


def env_kwargs(args: argparse.Namespace, run: Path) -> dict[str, Any]:
    """The run's ``--env-kwargs`` (its ``args.yml``), then this command's, then the render mode and,
    where the model has one and nothing else is named, its tracking camera."""
    kwargs = dict(_recorded(run, "args.yml").get("env_kwargs") or {})
    kwargs |= parse_kwargs(args.env_kwargs, "--env-kwargs") or {}
    mode = "rgb_array" if args.record else (None if args.no_render else "human")
    if mode is None:
        return kwargs
    camera = {} if {"camera_id", "camera_name"} & kwargs.keys() else tracking_camera(args.env, kwargs)
    return kwargs | {"render_mode": mode} | camera


def tracking_camera(env_id: str, kwargs: dict[str, Any]) -> dict[str, str]:
    """``{"camera_name": "track"}`` for a MuJoCo env whose model has a camera of that name, else ``{}``."""
    import gymnasium as gym

    env = gym.make(env_id, **kwargs)
    try:
        model = getattr(env.unwrapped, "model", None)
        if model is None or not hasattr(model, "camera"):
            return {}
        try:
            model.camera("track")
        except KeyError:
            return {}
        return {"camera_name": "track"}
    finally:
        env.close()


def make_env(args: argparse.Namespace, run: Path):
    from rl_zoo3.utils import create_test_env
    from stable_baselines3.common.vec_env import VecVideoRecorder

    hyperparams = {k: v for k, v in _hyperparams(run).items() if v is not None}
    stats = run_file(run, "config.yml").parent
    kwargs = env_kwargs(args, run)
    env = create_test_env(
        args.env, 1, str(stats), args.seed, None, "render_mode" in kwargs, hyperparams, kwargs
    )  # fmt: skip
    if args.record:
        Path(args.record).mkdir(parents=True, exist_ok=True)
        prefix = f"{args.algo}-{args.env}"
        env = VecVideoRecorder(env, args.record, lambda step: step == 0, args.video_length, prefix)
    return env


def enjoy(args: argparse.Namespace) -> dict[str, Any]:
    from rl_zoo3 import ALGOS

    register()
    if args.algo not in ALGOS:
        raise ConfigError(f"unknown --algo {args.algo!r}")
    path = find_model(args)
    env = make_env(args, path.parent)
    backend = chip_from_flag(args.backend, **remote_kwargs(args))
    extra = {} if backend is None else {"backend": backend}
    if backend is not None and args.algo != ALGO:
        raise ConfigError(f"--backend needs --algo {ALGO} (the chip is ours), got {args.algo!r}")
    if args.algo != ALGO and not args.trust_pickle:
        raise ConfigError(
            f"--algo {args.algo} models load only through SB3's unpickling loader: pass --trust-pickle for a "
            "file you trust"
        )
    if args.algo == ALGO and not args.trust_pickle:
        extra["safe"] = True  # nothing unpickled: the file's JSON description
    try:
        model = ALGOS[args.algo].load(path, env=env, device=args.device, **extra)
    except ValueError as err:
        raise ConfigError(f"cannot load {path}: {err}{load_hint(err, bool(extra.get('safe')))}") from err
    mode = play_mode(model, args)
    steps = args.video_length if args.record else args.n_timesteps
    obs, returns, total = env.reset(), [], 0.0
    with contextlib.ExitStack() as stack:
        if mode is not None:
            stack.enter_context(model.hardware.every_chip(mode))
        for _ in range(steps):
            action, _ = model.predict(obs, deterministic=not args.stochastic)
            obs, reward, done, _ = env.step(action)
            total += float(reward[0])
            if done[0]:
                returns.append(total)
                total = 0.0
    env.close()
    videos = sorted(Path(args.record).glob("*.mp4")) if args.record else []
    print(f"{path}: {steps} steps, {len(returns)} finished episodes" + (
        f", mean return {np.mean(returns):.1f}" if returns else f", return so far {total:.1f}"
    ))  # fmt: skip
    for video in videos:
        print(f"video: {video}")
    return {"model": str(path), "returns": returns, "videos": [str(v) for v in videos]}


def main(argv: list[str] | None = None) -> int:
    return run_cli(enjoy, parse_args(argv))[0]


if __name__ == "__main__":
    raise SystemExit(main())
