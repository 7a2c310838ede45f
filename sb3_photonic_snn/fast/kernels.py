"""The plumbing of the fast TD3 step, with TD3's math unchanged (the networks' own passes are in
:mod:`sb3_photonic_snn.fast.passes`).

What costs time at the paper's sizes is per-op overhead, not arithmetic, so every lever removes ops or
Python: the replay sample is one ``index_select`` per array on zero-copy views of SB3's buffer, Adam is
its two fused kernels without ``Optimizer.step``'s wrapper, Polyak averaging is one ``_foreach_lerp_``,
and train/eval mode switches that change nothing are skipped (the nets have no dropout or batch norm;
checked once).
"""

from __future__ import annotations

import weakref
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
    discounts: th.Tensor | None = None  # per sample, from an n-step buffer; None: gamma for all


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


# per buffer, kept beside it (not on it: pickling the buffer must not pickle the views)
_VIEWS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _flat(array: np.ndarray) -> th.Tensor:
    """A zero-copy torch view of a replay array, rows = (position, env) pairs."""
    return th.from_numpy(array.reshape(array.shape[0] * array.shape[1], -1))


def sample(buffer: ReplayBuffer, batch_size: int) -> Batch | None:
    """Same draws as ``ReplayBuffer.sample`` (no VecNormalize), gathered by torch from zero-copy views of
    the buffer's arrays; None for buffers it cannot read."""
    if type(buffer) is not ReplayBuffer or buffer.device.type != "cpu":
        return None
    views = _VIEWS.get(buffer)
    if views is None or views[0] is not buffer.observations:
        arrays = [buffer.observations, buffer.actions, buffer.rewards, buffer.dones, buffer.timeouts]
        if not buffer.optimize_memory_usage:
            arrays.append(buffer.next_observations)
        views = _VIEWS[buffer] = (buffer.observations, [_flat(a) for a in arrays])
    obs, actions, rewards, dones, timeouts, *rest = views[1]
    upper = buffer.buffer_size if buffer.full else buffer.pos
    if buffer.optimize_memory_usage:
        if buffer.full:
            idx = (
                np.random.randint(1, buffer.buffer_size, size=batch_size) + buffer.pos
            ) % buffer.buffer_size
        else:
            idx = np.random.randint(0, buffer.pos, size=batch_size)
    else:
        idx = np.random.randint(0, upper, size=batch_size)
    env_idx = np.random.randint(0, buffer.n_envs, size=batch_size)  # drawn even for one env, as SB3 does
    n = buffer.n_envs
    rows_np = idx if n == 1 else idx * n + env_idx
    rows = th.from_numpy(rows_np)
    next_rows = th.from_numpy(((idx + 1) % buffer.buffer_size) * n + env_idx) if not rest else rows
    next_source = rest[0] if rest else obs
    done = dones.index_select(0, rows)
    return Batch(
        _float(obs.index_select(0, rows)),
        _float(actions.index_select(0, rows)),
        _float(next_source.index_select(0, next_rows)),
        _float(done.sub_(done * timeouts.index_select(0, rows))),
        _float(rewards.index_select(0, rows)),
    )


def _float(t: th.Tensor) -> th.Tensor:
    return t if t.dtype is th.float32 else t.float()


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


_STEPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_ADAM: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _shared_steps(
    optimizer: th.optim.Optimizer, params: list, steps: list[th.Tensor]
) -> tuple[th.Tensor, list[th.Tensor]]:
    """One tensor whose elements are the optimizer's per-parameter ``step`` counters (as views), so that
    advancing them all is one op; rebuilt when the state was replaced (e.g. by ``load_state_dict``)."""
    known = _STEPS.get(optimizer)
    if (
        known is None
        or len(known[1]) != len(steps)
        or any(a is not b for a, b in zip(known[1], steps, strict=True))
    ):
        flat = th.stack([s.detach() for s in steps]).clone()
        views = list(flat.unbind(0))
        for p, view in zip(params, views, strict=True):
            optimizer.state[p]["step"] = view
        known = _STEPS[optimizer] = (flat, views)
    return known


def adam_step(optimizer: th.optim.Optimizer) -> None:
    """``optimizer.step()`` for a fused single-group Adam, as the two kernels it runs.

    ``Optimizer.step`` spends ~0.1-0.2 ms per call in Python (hooks, grouping, checks) around kernels that
    take ~0.02 ms at these sizes.  This reads the optimizer's own state and hyperparameters and calls the
    same kernels, so the result, the state and ``state_dict`` are exactly those of ``step()``.  Anything
    else (first step, other optimizers, amsgrad, decoupled weight decay) goes through ``step()``.
    """
    groups = optimizer.param_groups
    group = groups[0]
    if (
        type(optimizer) is not th.optim.Adam
        or len(groups) != 1
        or not group.get("fused")
        or group["amsgrad"]
        or group.get("decoupled_weight_decay")
        or group.get("capturable")
    ):
        optimizer.step()
        return
    cached = _ADAM.get(optimizer)
    if cached is not None and _still_valid(optimizer, cached):
        _run_fused_adam(group, *cached)
        return
    params, grads, exp_avgs, exp_avg_sqs, steps = [], [], [], [], []
    state = optimizer.state
    for p in group["params"]:
        if p.grad is None:
            continue
        s = state.get(p)
        if not s:  # first step: let Adam create its state
            optimizer.step()
            return
        params.append(p)
        grads.append(p.grad)
        exp_avgs.append(s["exp_avg"])
        exp_avg_sqs.append(s["exp_avg_sq"])
        steps.append(s["step"])
    if not params:
        return
    counter = None
    if len(params) == len(group["params"]):
        # every parameter has a gradient: one counter tensor for all, and lists that hold until a
        # gradient or the optimizer's state is replaced
        counter, steps = _shared_steps(optimizer, params, steps)
        _ADAM[optimizer] = (params, grads, exp_avgs, exp_avg_sqs, steps, counter)
    _run_fused_adam(group, params, grads, exp_avgs, exp_avg_sqs, steps, counter)


def _still_valid(optimizer: th.optim.Optimizer, cached: tuple) -> bool:
    """The cached lists still name the live parameters, gradients and the optimizer's present state."""
    params, grads, steps = cached[0], cached[1], cached[4]
    group_params = optimizer.param_groups[0]["params"]
    if len(group_params) != len(params) or group_params[0] is not params[0]:
        return False
    if any(p.grad is not g for p, g in zip(params, grads, strict=True)):
        return False
    return optimizer.state[params[0]]["step"] is steps[0]


def _run_fused_adam(group, params, grads, exp_avgs, exp_avg_sqs, steps, counter) -> None:
    beta1, beta2 = group["betas"]
    if counter is not None:
        counter.add_(1)  # every step counter in one op
    else:
        th._foreach_add_(steps, 1)
    th._fused_adam_(
        params,
        grads,
        exp_avgs,
        exp_avg_sqs,
        [],
        steps,
        amsgrad=False,
        lr=group["lr"],
        beta1=beta1,
        beta2=beta2,
        weight_decay=group["weight_decay"],
        eps=group["eps"],
        maximize=group["maximize"],
        grad_scale=None,
        found_inf=None,
    )
