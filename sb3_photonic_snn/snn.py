"""Leaky integrate-and-fire neurons with surrogate gradients, and input encoders.

The LIF here is hand-written rather than taken from snntorch: the actor unrolls each spiking layer over all
T steps in one tight loop (layer-major), which needs a neuron that works on a whole ``(T, batch, n)`` tensor
at once.  ``benchmarks/lif_speed.py`` measures it against ``snntorch.Leaky``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch as th
from torch import nn

SURROGATES = ("atan", "sigmoid")
DEFAULT_ALPHA = {"atan": 2.0, "sigmoid": 4.0}
ENCODINGS = ("direct", "population")


def _atan_primitive(x: th.Tensor, alpha: float) -> th.Tensor:
    """``atan(pi/2 alpha x) / pi``, whose derivative is the ATan surrogate
    ``alpha/2 / (1 + (pi/2 alpha x)^2)``."""
    return th.atan(x * (math.pi / 2 * alpha)) * (1 / math.pi)


def _sigmoid_primitive(x: th.Tensor, alpha: float) -> th.Tensor:
    """``sigmoid(alpha x)``: its derivative is the sigmoid surrogate ``alpha s (1 - s)``."""
    return th.sigmoid(x * alpha)


_PRIMITIVES = {"atan": _atan_primitive, "sigmoid": _sigmoid_primitive}


def surrogate_derivative(x: np.ndarray, config: LIFConfig, scale: float = 1.0) -> np.ndarray:
    """``scale`` times the derivative of the primitive above (what :func:`spike` gives the step at
    ``x = v - v_th``), on arrays and in place on ``x``: the hand-written backward of
    :mod:`sb3_photonic_snn.fast.passes` uses it, so the two definitions of each surrogate sit together."""
    alpha = config.surrogate_alpha
    if config.surrogate == "atan":
        x *= math.pi / 2 * alpha
        np.square(x, out=x)
        x += 1
        return np.divide(alpha / 2 * scale, x, out=x)
    x *= -alpha
    np.exp(x, out=x)
    x += 1
    np.reciprocal(x, out=x)  # sigmoid(alpha v)
    return np.multiply(x, np.subtract(1, x), out=x).__imul__(alpha * scale)


def heaviside(x: th.Tensor) -> th.Tensor:
    """``x >= 0`` as 0/1 floats, in one op: comparisons into bool tensors, and bool-to-float casts, are
    several times slower than float ops on CPU at these sizes."""
    return th.ge(x.detach(), 0.0, out=th.empty_like(x))


def unroll_values(current: np.ndarray, T: int, sequence: bool, config: LIFConfig) -> tuple[np.ndarray, ...]:
    """The LIF recursion on arrays (numpy: a small op costs ~1-3 us here against ~4-10 us in torch).

    Hard reset: the gate is the 0/1 "quiet" mask ``v < v_th`` and the next membrane is
    ``I + beta * (quiet * (v - r) + r)``; soft reset: the gate is the spike and the next membrane is
    ``I + beta * (v - v_th * spike)``.
    """
    shape = (T, *current.shape[1:]) if sequence else (T, *current.shape)
    membranes = np.empty(shape, current.dtype)
    gates = np.empty(shape, current.dtype)
    beta, v_th, v_reset = config.beta, config.v_threshold, config.v_reset
    hard, rest = v_reset is not None, v_reset or 0.0
    np.add(current[0] if sequence else current, beta * rest, out=membranes[0])
    for t in range(T):
        m, gate = membranes[t], gates[t]
        (np.less if hard else np.greater_equal)(m, v_th, out=gate)
        if t + 1 == T:
            break
        nxt = membranes[t + 1]
        if not hard:
            np.multiply(gate, -v_th, out=nxt)
            nxt += m
        elif rest == 0:
            np.multiply(m, gate, out=nxt)
        else:
            np.subtract(m, rest, out=nxt)
            nxt *= gate
            nxt += rest
        nxt *= beta
        nxt += current[t + 1] if sequence else current
    spikes = np.subtract(1, gates, dtype=gates.dtype) if hard else gates
    return spikes, membranes, gates


def lif_unroll(
    current: th.Tensor, time_steps: int | None, config: LIFConfig
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """Spikes, pre-reset membranes and reset gates of a LIF population, each ``(T, batch, n)``.

    ``v <- beta v + I``; spike where ``v >= v_th``; then hard reset to ``v_reset`` or soft reset
    ``v -= v_th``, the reset detached from the graph.  The values come from one array kernel whatever
    the mode, so inference, autograd and the hand-written backward of :mod:`sb3_photonic_snn.fast.passes`
    see identical spikes.  With autograd the membranes are rebuilt in the graph from the currents and the
    (constant) gates: the same recursion, differentiable in the currents.
    """
    sequence = time_steps is None
    T = current.shape[0] if sequence else int(time_steps)
    graph = current.requires_grad and th.is_grad_enabled()
    cpu = current.device.type == "cpu"
    source = current.detach() if current.requires_grad else current
    s, m, g = unroll_values((source if cpu else source.cpu()).numpy(), T, sequence, config)
    spikes, membranes, gates = th.from_numpy(s), th.from_numpy(m), th.from_numpy(g)
    if not cpu:
        spikes, membranes, gates = (v.to(current.device) for v in (spikes, membranes, gates))
    if not graph:
        return spikes, membranes, gates
    beta, v_th, v_reset = config.beta, config.v_threshold, config.v_reset
    rest = v_reset or 0.0
    m = (current[0] if sequence else current) + beta * rest
    kept = [m]
    for t in range(T - 1):
        cur = current[t + 1] if sequence else current
        if v_reset is None:
            m = th.add(cur, th.add(m, gates[t], alpha=-v_th), alpha=beta)
        elif rest == 0:
            m = th.addcmul(cur, gates[t], m, value=beta)
        else:
            m = th.add(cur, gates[t] * (m - rest) + rest, alpha=beta)
        kept.append(m)
    return spikes, th.stack(kept, 0), gates


def spike(
    x: th.Tensor, surrogate: str = "atan", alpha: float | None = None, step: th.Tensor | None = None
) -> th.Tensor:
    """Heaviside ``x >= 0`` forward, surrogate derivative backward.

    Written as ``H(x) + (g(x) - g(x).detach())`` with ``g`` a primitive of the surrogate: the value is
    exactly the step, the gradient exactly the surrogate, and autograd stays in C++ (no Python
    ``autograd.Function``), which is what costs time at these sizes.  ``step``: ``H(x)`` when the caller
    already has it.
    """
    step = heaviside(x) if step is None else step
    if not (x.requires_grad and th.is_grad_enabled()):  # inference: the surrogate would be dead weight
        return step
    g = _PRIMITIVES[surrogate](x, DEFAULT_ALPHA[surrogate] if alpha is None else alpha)
    return step + (g - g.detach())


def _finite(value: object) -> bool:
    """A real number (not a bool, not a string) that is neither inf nor nan."""
    return isinstance(value, int | float | np.number) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class LIFConfig:
    """Parameters of one LIF population; ``v_reset=None`` selects a soft (subtractive) reset.

    :param tau_mem: membrane time constant in time steps (decay ``beta = 1 - 1/tau_mem``; >= 1).
    :param v_threshold: the firing threshold (> 0).
    :param v_reset: the hard-reset potential (below the threshold), or None for a soft reset.
    :param surrogate: the surrogate gradient, ``"atan"`` or ``"sigmoid"``.
    :param alpha: its sharpness (None: the surrogate's default).
    """

    tau_mem: float = 2.0
    v_threshold: float = 1.0
    v_reset: float | None = 0.0
    surrogate: str = "atan"
    alpha: float | None = None

    def __post_init__(self) -> None:
        if self.surrogate not in SURROGATES:
            raise ValueError(f"unknown surrogate {self.surrogate!r}; choose one of {SURROGATES}")
        if not (_finite(self.tau_mem) and self.tau_mem >= 1.0):
            raise ValueError(
                f"tau_mem must be finite and >= 1 (decay 1 - 1/tau in [0, 1)), got {self.tau_mem!r}"
            )
        if not (_finite(self.v_threshold) and self.v_threshold > 0):
            raise ValueError(f"v_threshold must be finite and > 0, got {self.v_threshold!r}")
        if self.v_reset is not None and not (_finite(self.v_reset) and self.v_reset < self.v_threshold):
            raise ValueError(
                f"v_reset must be a finite number below v_threshold or None (soft), got {self.v_reset!r}"
            )
        if self.alpha is not None and not (_finite(self.alpha) and self.alpha > 0):
            raise ValueError(f"surrogate alpha must be finite and > 0, got {self.alpha!r}")

    @property
    def beta(self) -> float:
        return 1.0 - 1.0 / self.tau_mem

    @property
    def surrogate_alpha(self) -> float:
        return DEFAULT_ALPHA[self.surrogate] if self.alpha is None else float(self.alpha)


class LIF(nn.Module):
    """LIF neurons unrolled over the leading time axis.

    ``v <- beta v + I``; spike when ``v >= v_th``; then hard reset to ``v_reset`` or soft reset ``v -= v_th``.
    The reset is detached from the graph (the usual choice; the surrogate carries the gradient).
    State starts from rest on every call, so one call is one complete inference.

    The time loop (:func:`lif_unroll`) carries only the membrane; the spikes of all T steps, with their
    surrogate gradient, are formed afterwards in one pass over the stacked pre-reset membranes.

    :param config: the population's parameters (default: ``LIFConfig()``).
    """

    def __init__(self, config: LIFConfig | None = None) -> None:
        super().__init__()
        self.config = config or LIFConfig()
        self._alpha = self.config.surrogate_alpha

    def forward(self, current: th.Tensor, time_steps: int | None = None) -> th.Tensor:
        """``current``: ``(T, batch, n)`` or, with ``time_steps`` given, a constant ``(batch, n)`` input."""
        cfg = self.config
        spikes, membranes, _ = lif_unroll(current, time_steps, cfg)
        if not membranes.requires_grad:
            return spikes
        return spike(membranes - cfg.v_threshold, cfg.surrogate, self._alpha, step=spikes)


class PopulationEncoder(nn.Module):
    """Gaussian receptive fields: each observation dimension drives ``pop_size`` input currents.

    Centres are spread evenly over ``[-value_range, value_range]``; this is the deterministic part of
    PopSAN's encoder, injected as current at every time step.
    """

    def __init__(self, obs_dim: int, pop_size: int = 10, value_range: float = 3.0) -> None:
        super().__init__()
        if pop_size < 2:
            raise ValueError(f"pop_size must be >= 2, got {pop_size}")
        if not value_range > 0:
            raise ValueError(f"pop_range must be > 0, got {value_range}")
        centres = th.linspace(-value_range, value_range, pop_size)
        self.register_buffer("centres", centres.repeat(obs_dim, 1))
        self.sigma = float(2 * value_range / (pop_size - 1))
        self.out_dim = obs_dim * pop_size

    def forward(self, obs: th.Tensor) -> th.Tensor:
        d = (obs.unsqueeze(-1) - self.centres) / self.sigma
        return th.exp(-0.5 * d * d).flatten(-2)


class RunningNormalizer(nn.Module):
    """Observations normalized by running statistics, as the zoo's ``normalize: true`` (SB3's
    ``VecNormalize``) does them, but inside the actor: ``clip((x - mean) / sqrt(var + eps), -clip, clip)``.

    The statistics are buffers (saved in ``policy.pth`` with the weights, no pickle; not named
    ``running_*``, since SB3's TD3 copies such buffers from the actor onto the target actor with a Polyak
    step, which zeroes a buffer the two share, as they share this module), moved only by
    :meth:`update`, which the algorithm calls with each step's new observations while it trains (SB3's
    ``RunningMeanStd`` update: the batch's moments merged by count).  The critics see raw observations.

    :param dim: the observation size.
    :param clip: the bound of the normalized values (``VecNormalize``'s ``clip_obs``, 10).
    :param eps: added to the variance (``VecNormalize``'s ``epsilon``, 1e-8).
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        if not clip > 0:
            raise ValueError(f"obs_clip must be > 0, got {clip}")
        self.clip, self.eps = float(clip), float(eps)
        self.register_buffer("obs_mean", th.zeros(dim, dtype=th.float64))
        self.register_buffer("obs_var", th.ones(dim, dtype=th.float64))
        self.register_buffer("count", th.tensor(1e-4, dtype=th.float64))  # RunningMeanStd's epsilon

    def scale_shift(self) -> tuple[th.Tensor, th.Tensor]:
        """``(1 / sqrt(var + eps), mean)`` as float32, the affine part of the forward."""
        return th.rsqrt(self.obs_var + self.eps).float(), self.obs_mean.float()

    def forward(self, obs: th.Tensor) -> th.Tensor:
        scale, mean = self.scale_shift()
        return ((obs - mean) * scale).clamp(-self.clip, self.clip)

    def forward_numpy(self, obs: np.ndarray) -> np.ndarray:
        scale, mean = (t.numpy() for t in self.scale_shift())
        return np.clip((obs - mean) * scale, -self.clip, self.clip)

    @th.no_grad()
    def update(self, obs: np.ndarray | th.Tensor) -> None:
        """Merge the moments of a batch of observations (rows) into the running ones (in numpy on the
        buffers' own memory where they live on the CPU: one env step's few rows cost microseconds)."""
        on_cpu = self.obs_mean.device.type == "cpu"
        mean, var, count = (
            (t.numpy() for t in (self.obs_mean, self.obs_var, self.count))
            if on_cpu
            else (t.cpu().numpy() for t in (self.obs_mean, self.obs_var, self.count))
        )
        x = np.asarray(obs.cpu() if isinstance(obs, th.Tensor) else obs, dtype=np.float64)
        x = x.reshape(-1, mean.size)
        n, old = x.shape[0], float(count)
        delta, total = x.mean(0) - mean, old + n
        m2 = var * old + x.var(0) * n + delta * delta * (old * n / total)
        mean += delta * (n / total)
        var[...] = m2 / total
        count[...] = total
        if not on_cpu:  # the moments were merged in host copies: back onto the device
            for buffer, value in zip(
                (self.obs_mean, self.obs_var, self.count), (mean, var, count), strict=True
            ):
                buffer.copy_(th.as_tensor(value))
