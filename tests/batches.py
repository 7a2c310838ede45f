"""Replay batches and saved copies of small models, shared by the tests of the TD3 update and of the
actor's features."""

from __future__ import annotations

from pathlib import Path

import torch as th
from stable_baselines3.common.logger import configure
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


def train_on_one_batch(models: list, monkeypatch, folder: Path, gradient_steps: int = 6) -> None:
    """Each model's ``train`` on the first one's :func:`fixed_batch` (batch 64), from one torch seed: the
    fast path's own sampler switched off, so every update path reads the same samples."""
    from sb3_photonic_snn.fast import kernels

    batch = fixed_batch(models[0])
    monkeypatch.setattr(kernels, "sample", lambda *a, **k: None)
    for m in models:
        m.replay_buffer.sample = lambda *a, **k: batch
        m.set_logger(configure(str(folder), []))
        th.manual_seed(3)
        m.train(gradient_steps=gradient_steps, batch_size=64)


def assert_same_policies(a, b) -> None:
    """Every entry of the two models' policy state dicts equal to 1e-5 (the fast path against SB3's)."""
    for (name, p), (_, q) in zip(a.policy.state_dict().items(), b.policy.state_dict().items(), strict=True):
        th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6, msg=name)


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
