"""The train command's engine: rl_zoo3's ``ExperimentManager`` with our algorithm registered.

What the zoo does (flags, env creation, vec envs, normalization, wrappers, callbacks, schedules, action
noise, checkpoints, evaluation, Optuna) is the zoo's own code.  We change four things:

- **parsing**: yaml and ``-params`` go through :mod:`sb3_photonic_snn.cli.config`, which never ``eval``s
  (the zoo ``eval``s ``policy_kwargs``, ``normalize``, ``monitor_kwargs``, ``replay_buffer_*`` and every
  ``-params`` value); ``replay_buffer_class`` is a named import, like ``env_wrapper`` and ``callback``;
- **the hybrid pipeline**: pretraining, the mapping (:class:`HybridPipelineCallback`) and fine-tuning run
  in one ``learn()``; a summary (``summary.json``) and a learning-curve plot follow it;
- **resuming** loads the checkpoint's own replay buffer and keeps counting steps;
- **files** we write are yaml-safe (``config.yml``, ``args.yml``) and ``command.txt`` is shell-quoted.
"""

from __future__ import annotations

import argparse
import itertools
import re
import shlex
import shutil
import time
from pathlib import Path
from typing import Any

import yaml
from rl_zoo3 import ALGOS
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import get_class_by_name
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback, ProgressBarCallback
from stable_baselines3.common.vec_env import sync_envs_normalization
from stable_baselines3.her import HerReplayBuffer

from sb3_photonic_snn.callbacks import HardwareEvalCallback
from sb3_photonic_snn.cli.checks import check_entry
from sb3_photonic_snn.cli.common import EVAL_SEED_OFFSET, PRETRAINED_SUFFIX, relative_to, remote_kwargs
from sb3_photonic_snn.cli.config import (
    DEFAULT_YAML,
    ConfigError,
    apply_overrides,
    load_hyperparams,
)
from sb3_photonic_snn.cli.optimize import convert_photonic_params, sample_photonic_params, trial_model
from sb3_photonic_snn.pipeline import HardwareConfig
from sb3_photonic_snn.pipeline.chips import make_chip
from sb3_photonic_snn.pipeline.hybrid import (
    HybridPipelineCallback,
    HybridStages,
    chip_settings,
    mapping_order,
    probe_states,
    split_steps,
    stages_of_mapped_checkpoint,
    start_hardware_aware,
    unmapped_layers,
)
from sb3_photonic_snn.td3 import PhotonicSNNTD3

ALGO = "photonic_snn_td3"
OBSERVATION_KEYS = ("normalize", "frame_stack", "env_wrapper", "vec_env_wrapper")  # keys that change obs
BUFFERS = {
    "ReplayBuffer": ReplayBuffer,
    "DictReplayBuffer": DictReplayBuffer,
    "HerReplayBuffer": HerReplayBuffer,
}


def register() -> None:
    """Our algorithm in the zoo's tables (``ALGOS``, the Optuna sampler and its converter)."""
    ALGOS[ALGO] = PhotonicSNNTD3
    HYPERPARAMS_SAMPLER[ALGO] = sample_photonic_params
    HYPERPARAMS_CONVERTER[ALGO] = convert_photonic_params


class PhotonicExperimentManager(ExperimentManager):
    """``ExperimentManager`` plus ``pipeline`` (``software`` or ``hybrid``), ``preset`` (the yaml entry
    ``ENV:PRESET``) and ``overrides`` (``-params`` strings, parsed by us)."""

    def __init__(self, args: argparse.Namespace, pipeline: str, preset: str | None, **kwargs: Any) -> None:
        register()
        self.pipeline, self.preset, self.overrides = pipeline, preset, list(args.hyperparams or [])
        self.hardware = HardwareConfig.parse({})  # the yaml's block, parsed in _preprocess_hyperparams
        self.hybrid_callback: HybridPipelineCallback | None = None
        self.resumed_stages: HybridStages | None = None  # -i on a checkpoint already on the chip
        self.split = (0, 0)
        self.states, self.probe_seed = None, None  # the hardware metrics' fixed states, and their seed
        self.wall_s = 0.0
        self.started_at, self.interrupted = 0, False  # the step learn() began at; a Ctrl-C stopped it
        self.uuid_str = kwargs.get("uuid_str", "")
        super().__init__(args, hyperparams=None, **kwargs)
        if self.algo == ALGO and kwargs.get("config") is None:
            self.config = str(DEFAULT_YAML)
        if pipeline == "hybrid" and self.algo != ALGO:
            raise ConfigError(f"--pipeline hybrid needs --algo {ALGO}, not {self.algo}")

    @property
    def tb_log_name(self) -> str:
        """The TensorBoard run's name: ``ALGO_ENV`` (``_PRESET`` with a preset); SB3 appends ``_k``."""
        return f"{self.algo}_{self.env_name.gym_id}" + (f"_{self.preset}" if self.preset else "")

    @property
    def photonic(self) -> bool:
        return self.algo == ALGO

    def summary_env(self, model: BaseAlgorithm):
        """The env the summary's rewards are measured on: the env id itself, or, where the yaml wraps
        or normalizes observations, the zoo's eval env with the training statistics."""
        if not (self.normalize or self.frame_stack or self.env_wrapper or self.vec_env_wrapper):
            return self.env_name.gym_id
        env = self.create_envs(1, eval_env=True)
        if self.normalize:
            sync_envs_normalization(model.get_env(), env)
        return env

    # --- reading: our parser, never eval ---
    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        print(f"Loading hyperparameters from: {self.config}")
        entry, note = load_hyperparams(self.env_name.gym_id, self.config, self.preset)
        print(note)
        if self.storage and self.study_name and self.trial_id is not None:
            found = self.load_trial(self.storage, self.study_name, self.trial_id)
            found["hardware"] = {**(entry.get("hardware") or {}), **found.get("hardware", {})}
            entry.update(found)
        entry = apply_overrides(entry, self.overrides)
        if "hardware" in entry and not self.photonic:
            raise ConfigError(f"the 'hardware' block is for --algo {ALGO}; --algo {self.algo} has no chip")
        check_entry(entry, note.split(": ", 1)[-1])
        if self.env_kwargs:  # the command line's env kwargs win over the yaml's, as in the zoo
            entry["env_kwargs"] = self.env_kwargs
            if self._eval_env_kwargs_args is None:
                self.eval_env_kwargs = self.env_kwargs
        saved = {k: entry[k] for k in sorted(entry)}
        return dict(entry), saved

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]):
        if isinstance(hyperparams.get("replay_buffer_class"), str):
            name = hyperparams["replay_buffer_class"]
            hyperparams["replay_buffer_class"] = BUFFERS.get(name) or get_class_by_name(name)
        if "env_kwargs" in hyperparams:  # the zoo reads them here; keep the eval env's in step
            self.eval_env_kwargs = self._eval_env_kwargs_args or hyperparams["env_kwargs"]
        self.hardware = HardwareConfig.parse(hyperparams.pop("hardware", None), "the hyperparameters")
        wrapping = [k for k in OBSERVATION_KEYS if hyperparams.get(k)]
        if self.pipeline == "hybrid" and wrapping:
            raise ConfigError(f"{wrapping} cannot be used with --pipeline hybrid: the hardware metrics "
                              "and the mapping are measured on the env's own observations")  # fmt: skip
        processed = super()._preprocess_hyperparams(hyperparams)
        if self.pipeline == "hybrid":  # before any folder is made
            self.resumed_stages = stages_of_mapped_checkpoint(self.trained_agent)
            if self.resumed_stages is not None:  # already on the chip: fine-tuning only
                self.split = (0, self.n_timesteps)
            else:
                self.split = split_steps(self.n_timesteps, self.hardware, bool(self.trained_agent))
        return processed

    # --- files: yaml-safe, command shell-quoted ---
    def _save_config(self, saved_hyperparams: dict[str, Any]) -> None:
        params = Path(self.params_path)
        (params / "config.yml").write_text(yaml.safe_dump(plain(saved_hyperparams), sort_keys=True))
        agent = relative_to(self.save_path, self.args.trained_agent) if self.args.trained_agent else ""
        args = vars(self.args) | {"trained_agent": agent}  # the resume chain, from the run folder
        (params / "args.yml").write_text(yaml.safe_dump(plain(args), sort_keys=True))
        command = shlex.join(["python", "-m", "sb3_photonic_snn.train", *self.args.command_line])
        (params / "command.txt").write_text(command + "\n")
        print(f"Log path: {self.save_path}")

    def create_log_folder(self) -> None:
        run = next_run_dir(self.log_folder, self.algo, str(self.env_name), self.uuid_str)
        self.save_path, self.params_path = str(run), str(run / str(self.env_name))
        Path(self.params_path).mkdir()

    # --- callbacks: ours for evaluation and checkpoints, plus the hybrid pipeline ---
    def create_callbacks(self) -> None:
        if self.show_progress:
            self.callbacks.append(ProgressBarCallback())
        if self.save_freq > 0:
            every = max(self.save_freq // self.n_envs, 1)
            buffers = self.save_replay_buffer
            self.callbacks.append(
                CheckpointCallback(every, self.save_path, "rl_model", save_replay_buffer=buffers)
            )
        if self.photonic:  # a run resumed on the chip measures on the states its mapping recorded
            resumed = self.resumed_stages.probe_seed if self.resumed_stages is not None else None
            self.probe_seed = self.seed if resumed is None else resumed
            self.states = probe_states(self.env_name.gym_id, self.probe_seed, 200, self.env_kwargs)
        if self.eval_freq > 0 and not self.optimize_hyperparameters:
            self.callbacks.append(self._eval_callback())

    def _eval_callback(self) -> EvalCallback:
        from rl_zoo3.callbacks import SaveVecNormalizeCallback

        kind, extra = (HardwareEvalCallback, {"states": self.states}) if self.photonic else (EvalCallback, {})
        return kind(
            self.create_envs(self.n_eval_envs, eval_env=True),
            callback_on_new_best=SaveVecNormalizeCallback(save_freq=1, save_path=self.params_path),
            best_model_save_path=self.save_path,
            log_path=self.save_path,
            eval_freq=max(self.eval_freq // self.n_envs, 1),
            n_eval_episodes=self.n_eval_episodes,
            deterministic=self.deterministic_eval,
            verbose=self.verbose,
            **extra,
        )

    def setup_experiment(self):
        try:
            results = super().setup_experiment()
        except TypeError as err:  # an unknown policy_kwargs key reaches a constructor
            raise ConfigError(f"bad policy_kwargs or hyperparameter: {err}") from err
        if results is None:  # --optimize: the trials log elsewhere; the run folder only got a monitor file
            self._drop_unused_run_folder()
        elif self.pipeline == "hybrid":
            self._add_hybrid(results[0])
        return results

    def _drop_unused_run_folder(self) -> None:
        run = Path(self.save_path)
        files = [p for p in run.rglob("*") if p.is_file()]
        if all(p.name.endswith("monitor.csv") for p in files):
            shutil.rmtree(run)

    @property
    def hybrid_stages(self) -> HybridStages | None:
        """What the summary reports of the mapping: this run's, or that of the run it continues."""
        if self.resumed_stages is not None:
            return self.resumed_stages
        return self.hybrid_callback.stages if self.hybrid_callback is not None else None

    def _add_hybrid(self, model: PhotonicSNNTD3) -> None:
        pretrain, finetune = self.split
        stages = self.resumed_stages
        if stages is not None:
            chip_settings(model, self.hardware)
            stages.save(Path(self.save_path))  # a later -i on this run finds it
            pending = unmapped_layers(model, self.hardware)
            names = [model.hardware.slot(i).name for i in pending]
            then = f", mapping {', '.join(names)} as its schedule goes on" if names else ""
            print(f"hybrid pipeline: {self.trained_agent} is already on the chip (mapped at step "
                  f"{stages.mapped_at_step}): {finetune} more steps of fine-tuning{then}")  # fmt: skip
            if pending:
                self.hybrid_callback = self._pipeline_callback(model, at_step=1)
                done = len(mapping_order(model, self.hardware)) - len(pending)
                self.hybrid_callback.resume(stages, pending, done)
                self.callbacks.append(self.hybrid_callback)
            return
        before = "in the chips' phases (hardware-aware)" if self.hardware.hardware_aware else "in software"
        print(f"hybrid pipeline: {pretrain} steps {before}, then the chip for the last {finetune}")
        self.hybrid_callback = self._pipeline_callback(model, at_step=pretrain)
        self.hybrid_callback.stages.probe_seed = self.probe_seed  # the states of pre_mapping_actions
        self.callbacks.append(self.hybrid_callback)

    def _pipeline_callback(self, model: PhotonicSNNTD3, at_step: int) -> HybridPipelineCallback:
        """The callback that maps at ``at_step`` (hardware-aware training, if asked, starts here)."""
        chip = make_chip(model, self.hardware, **remote_kwargs(self.args))
        start_hardware_aware(model, self.hardware)
        return HybridPipelineCallback(
            chip,
            self.hardware,
            at_step=at_step,
            env_id=self.env_name.gym_id,
            states=self.states,
            pretrained_path=Path(self.save_path) / f"{self.env_name}{PRETRAINED_SUFFIX}",
            episodes=self.n_eval_episodes,
            seed=self.seed + EVAL_SEED_OFFSET,
            verbose=self.verbose,
        )

    # --- training: one learn(), steps keep counting on a resume ---
    def learn(self, model: BaseAlgorithm) -> None:
        kwargs: dict[str, Any] = {"callback": self.callbacks, "tb_log_name": self.tb_log_name}
        if self.log_interval > -1:
            kwargs["log_interval"] = self.log_interval
        elif self.log_interval < -1:
            kwargs["log_interval"] = None
        t0, self.started_at = time.perf_counter(), model.num_timesteps
        try:
            model.learn(self.n_timesteps, reset_num_timesteps=not self.continue_training, **kwargs)
        except KeyboardInterrupt:  # as the zoo: keep what was learnt (train saves it, says how to resume)
            self.interrupted, self.save_replay_buffer = True, True
        finally:
            self.wall_s = time.perf_counter() - t0
            model.env.close()

    def _load_pretrained_agent(self, hyperparams: dict[str, Any], env) -> BaseAlgorithm:
        """The zoo's continue-training, with the checkpoint's own replay buffer (and only that one)."""
        path = Path(self.trained_agent)
        kwargs = {k: v for k, v in hyperparams.items() if k not in ("policy", "policy_kwargs")}
        model = ALGOS[self.algo].load(
            path, env=env, seed=self.seed, tensorboard_log=self.tensorboard_log, verbose=self.verbose,
            device=self.device, **kwargs,
        )  # fmt: skip
        buffer = replay_buffer_for(path)
        if not buffer.is_file():
            print(f"continuing from {path} with an empty replay buffer ({buffer.name} not found)")
            return model
        try:  # SB3's replay buffer format, its own pickle: see the README's security note
            model.load_replay_buffer(buffer, truncate_last_traj=self.truncate_last_trajectory)
        except Exception as err:
            raise ConfigError(f"cannot read the replay buffer {buffer}: {type(err).__name__}: {err}") from err
        print(f"continuing from {path} with its replay buffer {buffer.name}")
        return model

    # --- Optuna: our sampler's hardware-aware switch needs a model factory for the trials ---
    def hyperparameters_optimization(self) -> None:
        ALGOS[self.algo] = trial_model(ALGOS[self.algo], self.hardware.topology)
        try:
            super().hyperparameters_optimization()
        finally:
            register()


def next_run_dir(log_folder: str, algo: str, env_id: str, suffix: str = "") -> Path:
    """``LOG_FOLDER/ALGO/ENV_k`` for the next free k; a run started at the same moment in the same
    folder takes the number after (mkdir is the lock, where the zoo counts and hopes)."""
    base = Path(log_folder) / algo
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"cannot create the log folder {base}: {err}") from err
    pattern = re.escape(env_id) + r"_(\d+)"
    taken = [int(m.group(1)) for d in base.iterdir() if (m := re.match(pattern, d.name))]
    for k in itertools.count(max(taken, default=0) + 1):
        run = base / f"{env_id}_{k}{suffix}"
        try:
            run.mkdir()
        except FileExistsError:
            continue
        except OSError as err:
            raise ConfigError(f"cannot create the run folder {run}: {err}") from err
        return run
    raise AssertionError("unreachable")


def replay_buffer_for(model_path: Path) -> Path:
    """The replay buffer saved with a model: ``rl_model_replay_buffer_N_steps.pkl`` for the checkpoint
    ``rl_model_N_steps.zip``, ``ENV_pretrained_replay_buffer.pkl`` for the hybrid pipeline's model at the
    mapping (which saves none), else ``replay_buffer.pkl`` beside the model (the zoo's name)."""
    m = re.fullmatch(r"(.+)_(\d+)_steps\.zip", model_path.name)
    if m:
        return model_path.with_name(f"{m.group(1)}_replay_buffer_{m.group(2)}_steps.pkl")
    if model_path.name.endswith(PRETRAINED_SUFFIX):  # the run's replay_buffer.pkl is from after it
        return model_path.with_name(model_path.name.removesuffix(".zip") + "_replay_buffer.pkl")
    return model_path.parent / "replay_buffer.pkl"


def plain(value: Any) -> Any:
    """yaml-safe copy (tuples to lists, classes and objects to their names)."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, type):
        return f"{value.__module__}.{value.__name__}"
    if value is None or isinstance(value, str | int | float | bool):
        return value
    return repr(value)
