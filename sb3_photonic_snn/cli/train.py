"""Command line training on rl_zoo3's ExperimentManager, with the zoo's flags.

    python -m sb3_photonic_snn.train --env Pendulum-v1 [--pipeline software|hybrid] [-n STEPS] [--seed S]

``--algo photonic_snn_td3`` (default) or any zoo algorithm (``--algo td3`` for the ANN baseline).
``--pipeline hybrid`` trains ``-n`` steps in all: the last ``hardware.finetune_steps`` of them with the MZI
layer mapped onto the simulated chip.  Runs go to ``LOG_FOLDER/ALGO/ENV_k/`` in the zoo's layout.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_photonic_snn import persistence
from sb3_photonic_snn.cli.common import (
    INTERRUPTED,
    add_remote_flags,
    add_version,
    check_env_id,
    rerun_command,
    run_cli,
)
from sb3_photonic_snn.cli.config import ConfigError, parse_kwargs
from sb3_photonic_snn.cli.experiment import ALGO, PhotonicExperimentManager, next_run_dir, register
from sb3_photonic_snn.cli.summary import summarize

__all__ = ["main", "next_run_dir", "parse_args", "run"]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from rl_zoo3 import ALGOS

    register()
    p = argparse.ArgumentParser(prog="python -m sb3_photonic_snn.train", description=__doc__.split("\n")[0])
    add_version(p)
    add = p.add_argument
    add("--algo", default=ALGO, choices=sorted(ALGOS), help="photonic_snn_td3, or a zoo algorithm (td3 ...)")
    add("--env", required=True, help="environment id, e.g. Pendulum-v1")
    add("--pipeline", default="software", choices=["software", "hybrid"], help="hybrid: map L2 to the chip")
    add("--preset", default=None, help="a named entry ENV:PRESET of the yaml, e.g. best or paper")
    add("-conf", "--conf-file", "--yaml-file", dest="conf_file", default=None, help="hyperparameter yaml")
    add("-params", "--hyperparams", nargs="+", default=[], metavar="KEY:VALUE", help="yaml overrides")
    add("-n", "--n-timesteps", type=int, default=-1, help="total steps (all stages), overrides the yaml")
    add("--seed", type=int, default=0, help="random seed (-1: draw one)")
    add("-f", "--log-folder", default="logs")
    add("-tb", "--tensorboard-log", default="", help="TensorBoard log dir")
    add("-i", "--trained-agent", default="", help="continue training this model zip")
    add("--truncate-last-trajectory", type=bool, default=True, help="(HER) as in the zoo")
    add("--num-threads", type=int, default=1, help="torch threads (1 is fastest here; -1: torch's default)")
    add("--log-interval", type=int, default=-1, help="-1: default, -2: no logging")
    add("--eval-freq", type=int, default=25_000, help="evaluate every N steps (-1: never)")
    add("--eval-episodes", type=int, default=5)
    add("--n-eval-envs", type=int, default=1)
    add("--save-freq", type=int, default=-1, help="checkpoint every N steps")
    add("--save-replay-buffer", action="store_true", help="save the replay buffer with every checkpoint")
    add("--vec-env", default="dummy", choices=["dummy", "subproc"])
    add("--device", default="auto")
    add("--verbose", type=int, default=0, help="the zoo's and SB3's logs: 0 quiet (default), 1 (-v), 2")
    add("-v", dest="verbose", action="store_const", const=1, help="--verbose 1: SB3's tables and evaluations")
    add("--gym-packages", nargs="+", default=[], help="modules to import so their envs register")
    add("--env-kwargs", nargs="+", metavar="KEY:VALUE", help="arguments of the env constructor")
    add("--eval-env-kwargs", nargs="+", metavar="KEY:VALUE", help="arguments of the eval env constructor")
    add("-uuid", "--uuid", action="store_true", help="append a unique id to the run folder name")
    add("-P", "--progress", action="store_true", default=None, help="a progress bar (default: on a terminal)")
    add_remote_flags(p)  # for a chip server named by -params hardware.backend:grpc://...
    _optuna_flags(add)
    _wandb_flags(add)
    args = p.parse_args(argv)
    args.command_line = list(sys.argv[1:] if argv is None else argv)  # for command.txt
    if args.progress is None:  # a bar where someone watches; a log file gets the stage lines only
        args.progress = sys.stderr.isatty()
    return args


def _optuna_flags(add) -> None:
    add("-optimize", "--optimize-hyperparameters", action="store_true", help="search with Optuna")
    add("--n-trials", type=int, default=500, help="trials for this process")
    add("--max-total-trials", type=int, default=None, help="trials for the whole study (all processes)")
    add("--n-jobs", type=int, default=1, help="parallel trials in this process")
    add("--sampler", default="tpe", choices=["random", "tpe", "auto"])
    add("--pruner", default="median", choices=["halving", "median", "none"])
    add("--n-startup-trials", type=int, default=10)
    add("--n-evaluations", type=int, default=None, help="evaluations per trial (default: 1 per 100k)")
    add("--storage", default=None, help="Optuna storage: an RDB URL (default sqlite in the log folder)")
    add("--study-name", default=None, help="Optuna study name (default ALGO_ENV)")
    add("--trial-id", type=int, default=None, help="train with this trial's hyperparameters")
    add("--optimization-log-path", default=None, help="save each trial's evaluations and best model here")
    add("--no-optim-plots", action="store_true", help="skip the Optuna plots")


def _wandb_flags(add) -> None:
    add("--track", action="store_true", help="track the run with Weights and Biases")
    add("--wandb-project-name", default="sb3")
    add("--wandb-entity", default=None)
    add("--wandb-group", default=None)
    add("-tags", "--wandb-tags", nargs="+", default=[])


def _check_env(args: argparse.Namespace) -> None:
    for module in args.gym_packages:
        importlib.import_module(module)
    check_env_id(args.env)  # gymnasium's own message suggests a near miss


def manager_for(args: argparse.Namespace) -> PhotonicExperimentManager:
    storage = args.storage
    if args.optimize_hyperparameters and storage is None:
        Path(args.log_folder).mkdir(parents=True, exist_ok=True)
        storage = f"sqlite:///{Path(args.log_folder).resolve() / 'optuna.db'}"
    return PhotonicExperimentManager(
        args, args.pipeline, args.preset, algo=args.algo, env_id=args.env, log_folder=args.log_folder,
        tensorboard_log=args.tensorboard_log, n_timesteps=args.n_timesteps, eval_freq=args.eval_freq,
        n_eval_episodes=args.eval_episodes, save_freq=args.save_freq, env_kwargs=args.env_kwargs,
        eval_env_kwargs=args.eval_env_kwargs, trained_agent=args.trained_agent,
        optimize_hyperparameters=args.optimize_hyperparameters, storage=storage,
        study_name=args.study_name or f"{args.algo}_{args.env}", n_trials=args.n_trials,
        max_total_trials=args.max_total_trials, n_jobs=args.n_jobs, sampler=args.sampler, pruner=args.pruner,
        optimization_log_path=args.optimization_log_path, n_startup_trials=args.n_startup_trials,
        n_evaluations=args.n_evaluations, truncate_last_trajectory=args.truncate_last_trajectory,
        uuid_str=f"_{uuid.uuid4()}" if args.uuid else "", seed=args.seed, log_interval=args.log_interval,
        save_replay_buffer=args.save_replay_buffer, verbose=args.verbose, vec_env_type=args.vec_env,
        n_eval_envs=args.n_eval_envs, no_optim_plots=args.no_optim_plots, device=args.device,
        config=args.conf_file, show_progress=args.progress, trial_id=args.trial_id,
    )  # fmt: skip


def run(args: argparse.Namespace) -> dict[str, Any]:
    _check_env(args)
    if args.trained_agent and not Path(args.trained_agent).is_file():
        raise ConfigError(f"trained agent not found: {args.trained_agent}")
    if args.trained_agent:  # before any run folder exists: a damaged file leaves nothing behind
        try:
            persistence.check_readable(args.trained_agent)
        except persistence.ModelFileError as err:
            raise ConfigError(f"-i {err}") from err
    if args.seed < 0:
        args.seed = int(np.random.randint(2**31 - 1))
    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)
    args.env_kwargs = parse_kwargs(args.env_kwargs, "--env-kwargs")
    args.eval_env_kwargs = parse_kwargs(args.eval_env_kwargs, "--eval-env-kwargs")
    if args.track:
        _start_wandb(args)
    manager = manager_for(args)
    if args.optimize_hyperparameters:
        manager.setup_experiment()
        manager.hyperparameters_optimization()
        return {"status": "optimized", "study": manager.study_name, "storage": manager.storage}
    try:
        model, _ = manager.setup_experiment()
        manager.learn(model)
    except BaseException as err:  # an interrupt too: the folder says what happened and what it kept
        _mark_failed(Path(manager.save_path), err)
        raise
    manager.save_trained_model(model)
    if manager.interrupted:
        return _interrupted(manager, model, args)
    return summarize(manager, model)


def resume_command(command_line: list[str], model_zip: Path, steps_left: int) -> str:
    """The train command that continues an interrupted run: its own arguments, ``-i`` on the model it
    saved and ``-n`` the steps it had left."""
    drop = {"-i", "--trained-agent", "-n", "--n-timesteps"}
    return rerun_command("train", command_line, drop, ["-i", str(model_zip), "-n", str(steps_left)])


def _interrupted(manager: PhotonicExperimentManager, model: Any, args: argparse.Namespace) -> dict[str, Any]:
    """What an interrupted run kept (the model with every chip layer mapped so far, the replay buffer),
    recorded in ``summary.json`` (names relative to the run folder) and said on the terminal."""
    run = Path(manager.save_path)
    steps_left = max(manager.n_timesteps - (model.num_timesteps - manager.started_at), 0)
    model_zip = run / f"{manager.env_name}.zip"
    summary = {
        "status": "interrupted",
        "step": int(model.num_timesteps),
        "steps_left": int(steps_left),
        "model": model_zip.name,
        "replay_buffer": "replay_buffer.pkl",
        "on_chip": [slot.name for slot in model.hardware.mapped()] if hasattr(model, "hardware") else [],
        "resume": resume_command(args.command_line, model_zip, steps_left),
    }
    (run / "summary.json").write_text(json.dumps(summary, indent=1))
    print(
        f"\ninterrupted at step {summary['step']} ({steps_left} steps left): the model, with every chip "
        f"layer mapped so far, and its replay buffer are in {run}\nresume with: {summary['resume']}",
        file=sys.stderr,
    )
    return summary


def _start_wandb(args: argparse.Namespace) -> None:
    try:
        import wandb
    except ImportError as err:
        raise ConfigError("--track needs Weights and Biases: pip install wandb") from err
    name = f"{args.env}__{args.algo}__{args.seed}"
    wandb.init(
        name=name, project=args.wandb_project_name, entity=args.wandb_entity, group=args.wandb_group,
        tags=args.wandb_tags, config=vars(args), sync_tensorboard=True, monitor_gym=True, save_code=True,
    )  # fmt: skip
    args.tensorboard_log = args.tensorboard_log or f"runs/{name}"


def _mark_failed(run_dir: Path, err: BaseException) -> None:
    if not run_dir.is_dir():
        return
    kept = sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*") if p.name != "summary.json")
    summary = {"status": "failed", "error": f"{type(err).__name__}: {err}", "files": kept}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"the run failed; {run_dir / 'summary.json'} says so and lists what it kept", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    code, result = run_cli(run, parse_args(argv))
    interrupted = isinstance(result, dict) and result.get("status") == "interrupted"
    return INTERRUPTED if interrupted else code


if __name__ == "__main__":
    raise SystemExit(main())
