"""Replay batches and saved copies of small models, shared by the tests of the TD3 update and of the
actor's features."""

from __future__ import annotations

from pathlib import Path

import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_photonic_snn import PhotonicSNNTD3


def fixed_batch(model, n: int = 64, seed: int = 5, scale: th.Tensor | None = None) -> ReplayBufferSamples:
    """A replay batch drawn from ``seed`` for ``model``'s spaces; ``scale`` multiplies the observations."""
    g = th.Generator().manual_seed(seed)
    obs_dim, act_dim = model.observation_space.shape[0], model.action_space.shape[0]
    factor = 1.0 if scale is None else scale
    return ReplayBufferSamples(
        th.randn(n, obs_dim, generator=g) * factor,
        th.rand(n, act_dim, generator=g) * 2 - 1,
        th.randn(n, obs_dim, generator=g) * factor,
        (th.rand(n, 1, generator=g) < 0.1).float(),
        th.randn(n, 1, generator=g),
    )


def trained_and_reloaded(
    policy_kwargs: dict, folder: Path, safe: bool, steps: int = 120, learning_starts: int = 50
) -> tuple[PhotonicSNNTD3, PhotonicSNNTD3]:
    """A Pendulum-v1 model trained ``steps`` steps, and the model ``load`` (``safe`` or SB3's) gives back
    from its zip."""
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy",
        "Pendulum-v1",
        policy_kwargs=policy_kwargs,
        learning_starts=learning_starts,
        seed=0,
    )
    model.learn(steps)
    model.save(folder / "m.zip")
    return model, PhotonicSNNTD3.load(folder / "m.zip", safe=safe)
