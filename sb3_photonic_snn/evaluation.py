"""Software-vs-hardware comparisons (metric definitions: ``docs/design.md``).

:func:`hardware_vs_twin` is the paper's metric: the live chip against the deployed network's software
twin.  :func:`action_deviation` and :func:`layer_output_error` compare the installed hardware module with
the model's software MZI layer (after hybrid fine-tuning that layer is stale: the figure then measures
how far mapping and fine-tuning moved the network, not chip error).
"""

from __future__ import annotations

import contextlib
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv

from sb3_photonic_snn.td3 import PhotonicSNNTD3


def collect_states(
    model: PhotonicSNNTD3, env: gym.Env | str, n: int = 1000, seed: int = 0, deployed: bool = False
) -> np.ndarray:
    """``n`` observations visited by the model's deterministic policy, from ``seed``: its software path,
    or with ``deployed=True`` whatever is installed (after hybrid fine-tuning the software L2 is stale, so
    the states the chip policy really visits can differ a lot)."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    env = gym.make(env) if isinstance(env, str) else env
    states = []
    obs, _ = env.reset(seed=seed)
    with contextlib.nullcontext() if deployed else model.software_path():
        while len(states) < n:
            states.append(np.asarray(obs, dtype=np.float32))
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                obs, _ = env.reset()
    return np.stack(states)


def _actions(model: PhotonicSNNTD3, states: np.ndarray) -> np.ndarray:
    return model.predict(states, deterministic=True)[0]


def deviation_stats(a: np.ndarray, b: np.ndarray, action_space: gym.spaces.Box) -> dict[str, float]:
    """``|a - b| / (high - low)`` in percent over samples and action dimensions: mean, p95, max."""
    dev = 100.0 * np.abs(a - b) / (action_space.high - action_space.low)
    return {
        "mean_pct": float(dev.mean()),
        "p95_pct": float(np.percentile(dev, 95)),
        "max_pct": float(dev.max()),
    }


def action_deviation(model: PhotonicSNNTD3, states: np.ndarray) -> dict[str, Any]:
    """``|a_hw - a_sw| / (high - low)`` in percent over states and action dimensions: mean, p95, max."""
    if model.hardware_mode is None:
        raise ValueError("no hardware layer is installed: there is nothing to compare with software")
    hw = _actions(model, states)
    with model.software_path():
        sw = _actions(model, states)
    span = model.action_space.high - model.action_space.low
    return {
        **deviation_stats(hw, sw, model.action_space),
        "per_dimension_mean_pct": (100.0 * np.abs(hw - sw) / span).mean(0).tolist(),
        "n_states": len(states),
    }


def compare_actions(model_a: PhotonicSNNTD3, model_b: PhotonicSNNTD3, states: np.ndarray) -> dict[str, Any]:
    """Action deviation between two models' installed paths (e.g. static vs live hardware)."""
    return deviation_stats(_actions(model_a, states), _actions(model_b, states), model_a.action_space)


def layer_output_error(model: PhotonicSNNTD3, states: np.ndarray) -> dict[str, Any]:
    """Per-channel error of the MZI layer's output, normalized by that channel's software range, with a
    normal fit (mean, std) of all errors.  The layer sees the same (software) input spikes both ways."""
    if model.hardware_mode is None:
        raise ValueError("no hardware layer is installed: there is nothing to compare with software")
    actor = model.spiking_policy.actor
    with model.software_path():
        spikes = model.mzi_layer_inputs(states)
        x = th.as_tensor(spikes, dtype=th.float32, device=model.device)
        with th.no_grad():
            y_sw = actor.mzi_layer(x).double().cpu().numpy()
    with th.no_grad():
        y_hw = actor.mzi_layer(x).double().cpu().numpy()
    span = y_sw.max(0) - y_sw.min(0)
    span = np.where(span > 0, span, 1.0)
    err = (y_hw - y_sw) / span
    return {
        "mean": float(err.mean()),
        "std": float(err.std()),
        "per_channel_mean": err.mean(0).tolist(),
        "per_channel_std": err.std(0).tolist(),
        "errors": err,
        "software": y_sw,
        "hardware": y_hw,
    }


def episode_rewards(
    model: PhotonicSNNTD3, env: gym.Env | str, n_episodes: int = 10, seed: int = 0
) -> dict[str, Any]:
    """Return of the installed path over ``n_episodes`` deterministic episodes: mean, std, each
    episode's return and length, and ``falls``: the episodes that ended before the env's time limit (a
    termination: the robot fell; None when the env has no time limit to tell)."""
    e = Monitor(gym.make(env)) if isinstance(env, str) else env
    if isinstance(e, VecEnv):
        e.seed(seed)
    else:
        e.reset(seed=seed)
    rewards, lengths = evaluate_policy(model, e, n_episodes, deterministic=True, return_episode_rewards=True)
    limit = _time_limit(e)
    return {
        "mean": float(np.mean(rewards)),
        "std": float(np.std(rewards)),
        "episodes": list(map(float, rewards)),
        "lengths": list(map(int, lengths)),
        "falls": None if limit is None else int(sum(length < limit for length in lengths)),
    }


def _time_limit(env: Any) -> int | None:
    """The env's ``max_episode_steps`` (the outer spec's: the unwrapped env's spec has none), or None."""
    inner = env.envs[0] if isinstance(env, VecEnv) and hasattr(env, "envs") else env
    steps = getattr(getattr(inner, "spec", None), "max_episode_steps", None)
    return int(steps) if steps else None


def compare_rewards(
    model: PhotonicSNNTD3, env: gym.Env | str, n_episodes: int = 10, seed: int = 0
) -> dict[str, Any]:
    """Software vs hardware return, mean and std over ``n_episodes`` deterministic episodes each."""
    with model.software_path():
        software = episode_rewards(model, env, n_episodes, seed)
    return {"software": software, "hardware": episode_rewards(model, env, n_episodes, seed)}


def chip_in_slot(model: PhotonicSNNTD3, mode: str) -> contextlib.AbstractContextManager[None]:
    """Within the block every mapped layer (the MZI layer, and any other put on a chip) holds its chip
    in ``mode`` ('static' or 'live', built from its calibration); whatever each held before (its software
    layer included) comes back after."""
    return model.hardware.every_chip(mode)


def _actions_and_spikes(model: PhotonicSNNTD3, states: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    actions = _actions(model, states)
    spikes = [s.cpu().numpy() for s in model.spiking_policy.actor._last_spikes]  # (T, states, n) per layer
    return actions, spikes


PAPER_METRIC_STATES = 1000  # states of the deployed policy the paper's metric is measured on
DEPLOYED_STATES = "visited by the deployed policy (its chip live)"


def deployed_states(
    model: PhotonicSNNTD3, env: gym.Env | str, n: int = PAPER_METRIC_STATES, seed: int = 0
) -> np.ndarray:
    """``n`` states the deployed policy visits from ``seed``: every mapped layer on its chip live (as
    deployed: every forward measured), or, where a chip cannot be had, as installed."""
    mapped = model.hardware.mapped()
    live = bool(mapped) and all(slot.backend is not None for slot in mapped)
    with chip_in_slot(model, "live") if live else contextlib.nullcontext():
        return collect_states(model, env, n, seed, deployed=True)


def paper_metric(
    model: PhotonicSNNTD3, env: gym.Env | str, n: int = PAPER_METRIC_STATES, seed: int = 0
) -> dict[str, Any]:
    """The paper's metric, defined once: :func:`hardware_vs_twin` on :func:`deployed_states`, labelled
    with the states it was measured on (the same definition in the train summary, evaluate's report,
    the zoo and the benchmarks)."""
    return {
        **hardware_vs_twin(model, deployed_states(model, env, n, seed)),
        "states": DEPLOYED_STATES,
        "seed": seed,
    }


def hardware_vs_twin(model: PhotonicSNNTD3, states: np.ndarray) -> dict[str, Any]:
    """The paper's HW-vs-SW metric: the deployed network with the chip in the loop (live: every forward
    measured) against the same network computed in software with the calibrated equivalent matrix (its
    twin, static).  Every mapped layer takes part (the MZI layer, and any other put on a chip).  Action
    deviation (mean, p95, max, % of the action range) and the fraction of states on which any spike of
    any layer differs.  The model's installed layers are put back afterwards."""
    mapped = model.hardware.mapped()
    if not mapped or any(slot.backend is None for slot in mapped):
        raise ValueError("the paper's metric needs a calibrated model with its backend (map_to_chip)")
    with chip_in_slot(model, "live"):
        live, live_spikes = _actions_and_spikes(model, states)
    with chip_in_slot(model, "static"):
        twin, twin_spikes = _actions_and_spikes(model, states)
    flipped = np.zeros(len(states), dtype=bool)
    for a, b in zip(live_spikes, twin_spikes, strict=True):
        flipped |= (a != b).any(axis=(0, 2))
    return {
        **deviation_stats(live, twin, model.action_space),
        "spike_flip_fraction": float(flipped.mean()),
        "n_states": len(states),
    }
