"""A leaner TD3 gradient step and rollout action, with TD3's math unchanged.

What costs time at the paper's sizes is per-op overhead, not arithmetic, so every lever removes ops:
the twin critics run as one batched network (``baddbmm`` on weights stacked per step, gradients flow
back to SB3's two ``ContinuousCritic`` networks), the replay sample is one index per array and one
tensor conversion, Polyak averaging is one ``_foreach_lerp_`` per network, losses stay tensors until the
end, no train/eval mode switching (the nets have no dropout or batch norm; checked once), and rollout
actions come from the actor under ``inference_mode`` instead of ``predict``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn


@dataclass
class Batch:
    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor


def mode_free(module: nn.Module) -> bool:
    """True when train/eval mode changes nothing (no dropout, no batch norm)."""
    kinds = (nn.modules.batchnorm._BatchNorm, nn.Dropout, nn.modules.dropout._DropoutNd)
    return not any(isinstance(m, kinds) for m in module.modules())


def skip_repeated_mode_switches(policy: nn.Module) -> None:
    """Make ``policy.set_training_mode(mode)`` return at once when the policy is already in ``mode``."""
    original = policy.set_training_mode

    def set_training_mode(mode: bool) -> None:
        if policy.training != mode:
            original(mode)

    policy.set_training_mode = set_training_mode  # instance attribute: the class is SB3's


def twin_layers(critic: ContinuousCritic) -> list[tuple[list[nn.Linear], bool]] | None:
    """Per layer: the Linear of each Q network and whether a ReLU follows; None when the critics are
    not plain equal-shaped ``Linear/ReLU`` stacks on flat inputs (then the generic path is used)."""
    if critic.share_features_extractor or not isinstance(critic.features_extractor, FlattenExtractor):
        return None
    nets = list(critic.q_networks)
    if len(nets) < 2:
        return None
    layers: list[tuple[list[nn.Linear], bool]] = []
    mods = [list(n) for n in nets]
    if any(len(m) != len(mods[0]) for m in mods):
        return None
    i = 0
    while i < len(mods[0]):
        linears = [m[i] for m in mods]
        if not all(
            isinstance(lin, nn.Linear) and lin.weight.shape == linears[0].weight.shape for lin in linears
        ):
            return None
        relu = i + 1 < len(mods[0]) and all(isinstance(m[i + 1], nn.ReLU) for m in mods)
        if i + 1 < len(mods[0]) and not relu:
            return None
        layers.append((linears, relu))
        i += 2 if relu else 1
    return layers


def twin_q(layers: list[tuple[list[nn.Linear], bool]], x: th.Tensor) -> th.Tensor:
    """All Q values at once: (n_critics, batch, 1) for the flat input ``x`` = cat(obs, action)."""
    h = x.unsqueeze(0).expand(len(layers[0][0]), -1, -1)
    for linears, relu in layers:
        w = th.stack([lin.weight for lin in linears]).transpose(1, 2)
        b = th.stack([lin.bias for lin in linears]).unsqueeze(1)
        h = th.baddbmm(b, h, w)
        if relu:
            h = th.relu(h)
    return h


def sample(buffer: ReplayBuffer, batch_size: int) -> Batch | None:
    """Same distribution as ``ReplayBuffer.sample`` (no VecNormalize); None for buffers it cannot read."""
    if type(buffer) is not ReplayBuffer:
        return None
    upper = buffer.buffer_size if buffer.full else buffer.pos
    if buffer.optimize_memory_usage:
        if buffer.full:
            idx = (
                np.random.randint(1, buffer.buffer_size, size=batch_size) + buffer.pos
            ) % buffer.buffer_size
        else:
            idx = np.random.randint(0, buffer.pos, size=batch_size)
        next_idx = (idx + 1) % buffer.buffer_size
    else:
        idx = np.random.randint(0, upper, size=batch_size)
        next_idx = None
    env_idx = np.random.randint(0, buffer.n_envs, size=batch_size)
    obs = buffer.observations[idx, env_idx]
    next_obs = (
        buffer.observations[next_idx, env_idx]
        if next_idx is not None
        else buffer.next_observations[idx, env_idx]
    )
    dones = buffer.dones[idx, env_idx] * (1 - buffer.timeouts[idx, env_idx])
    f32 = th.float32
    return Batch(
        th.from_numpy(np.ascontiguousarray(obs)).to(buffer.device, f32),
        th.from_numpy(buffer.actions[idx, env_idx]).to(buffer.device, f32),
        th.from_numpy(np.ascontiguousarray(next_obs)).to(buffer.device, f32),
        th.from_numpy(dones.reshape(-1, 1)).to(buffer.device, f32),
        th.from_numpy(buffer.rewards[idx, env_idx].reshape(-1, 1)).to(buffer.device, f32),
    )


def polyak(source: list[th.Tensor], target: list[th.Tensor], tau: float) -> None:
    """``target <- (1 - tau) target + tau source`` for all tensors in two calls."""
    with th.no_grad():
        th._foreach_lerp_(target, source, tau)


def fused_adam_like(optimizer: th.optim.Optimizer) -> th.optim.Optimizer:
    """The same Adam (lr, betas, eps, weight decay, amsgrad) with the fused CPU/GPU kernel."""
    if type(optimizer) is not th.optim.Adam:
        return optimizer
    group = optimizer.param_groups[0]
    if len(optimizer.param_groups) != 1 or group.get("fused") or group.get("foreach"):
        return optimizer
    kwargs = {k: group[k] for k in ("lr", "betas", "eps", "weight_decay", "amsgrad", "maximize")}
    return th.optim.Adam(group["params"], fused=True, **kwargs)
