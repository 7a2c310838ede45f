"""Optuna search for ``photonic_snn_td3`` in the zoo's style (``train --optimize``).

The zoo calls ``sample_photonic_params(trial, n_actions, n_envs, additional_args)`` for each trial and
builds the model from what it returns.  Beyond TD3's own settings (learning rate, batch size, tau, gamma,
exploration noise, network sizes) it samples the spiking and chip settings: T, ``tau_mem``,
``v_threshold``, the surrogate, and hardware-aware training (L2 trained in the chip's phases) on or off.
``convert_photonic_params`` turns a finished trial's parameters back into a yaml entry (``--trial-id``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import optuna
from stable_baselines3.common.noise import NormalActionNoise

from sb3_photonic_snn.snn import SURROGATES

ACTOR_SIZES = (16, 32, 64)  # the paper's Fig. 5 range that fits a chip of this size class
CRITIC_SIZES = (32, 64, 128, 256)


def sample_photonic_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict:
    params = {
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.05, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", 6, 9),
        "tau": trial.suggest_float("tau", 0.001, 0.05, log=True),
        "noise_std": trial.suggest_float("noise_std", 0.0, 0.4),
        "actor_size": trial.suggest_categorical("actor_size", list(ACTOR_SIZES)),
        "critic_size": trial.suggest_categorical("critic_size", list(CRITIC_SIZES)),
        "time_steps": trial.suggest_categorical("time_steps", [1, 2, 4]),
        "tau_mem": trial.suggest_float("tau_mem", 1.2, 4.0),
        "v_threshold": trial.suggest_float("v_threshold", 0.5, 1.5),
        "surrogate": trial.suggest_categorical("surrogate", list(SURROGATES)),
        "hardware_aware": trial.suggest_categorical("hardware_aware", [False, True]),
    }
    kwargs = convert_photonic_params(params)
    kwargs.pop("hardware")  # the yaml form of the draw below, for the trial's saved config
    std = kwargs.pop("noise_std")
    kwargs.pop("noise_type")
    noise = NormalActionNoise(np.zeros(n_actions), std * np.ones(n_actions)) if std > 0 else None
    kwargs["action_noise"] = noise  # replaces the yaml's
    kwargs["hardware_aware"] = params["hardware_aware"]  # consumed by trial_model
    return kwargs


def convert_photonic_params(params: dict[str, Any]) -> dict[str, Any]:
    """A trial's sampled parameters as a yaml entry (the keys our config reader takes)."""
    actor, critic = int(params["actor_size"]), int(params["critic_size"])
    return {
        "gamma": 1 - params["one_minus_gamma"],
        "learning_rate": params["learning_rate"],
        "batch_size": 2 ** int(params["batch_size_pow"]),
        "tau": params["tau"],
        "noise_type": "normal",
        "noise_std": params["noise_std"],
        "policy_kwargs": {
            "time_steps": int(params["time_steps"]),
            "tau_mem": params["tau_mem"],
            "v_threshold": params["v_threshold"],
            "surrogate": params["surrogate"],
            "net_arch": {"pi": [actor, actor], "qf": [critic, critic]},
        },
        "hardware": {"hardware_aware": bool(params["hardware_aware"])},
    }


def trial_model(cls: type, topology: str) -> Callable[..., Any]:
    """The model factory the zoo's objective calls during a search: ``cls(**kwargs)``, then, if the
    trial drew ``hardware_aware``, the MZI layer trained in ``topology``'s phases."""

    def build(*args: Any, hardware_aware: bool = False, **kwargs: Any) -> Any:
        model = cls(*args, **kwargs)
        if hardware_aware and getattr(model.policy, "has_mzi_layer", False):
            model.enable_hardware_aware(topology)
        return model

    return build
