"""Leaky integrate-and-fire neurons with surrogate gradients, and input encoders.

The LIF here is hand-written rather than taken from snntorch: the actor unrolls each spiking layer over all
T steps in one tight loop (layer-major), which needs a neuron that works on a whole ``(T, batch, n)`` tensor
at once.  ``benchmarks/lif_speed.py`` measures it against ``snntorch.Leaky``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


def heaviside(x: th.Tensor, threshold: float = 0.0, out: th.Tensor | None = None) -> th.Tensor:
    """``x >= threshold`` as 0/1 floats, in one op: comparisons into bool tensors, and bool-to-float
    casts, are several times slower than float ops on CPU at these sizes."""
    return th.ge(x.detach(), threshold, out=th.empty_like(x) if out is None else out)


def lif_unroll(current: th.Tensor, time_steps: int | None, config: LIFConfig) -> tuple[th.Tensor, th.Tensor]:
    """Spikes and pre-reset membranes, both ``(T, batch, n)``, without autograd.

    The loop writes straight into preallocated outputs (2 ops a step, plus the reset): ``v <- beta v + I``,
    spike where ``v >= v_th``, then ``v -= v_th`` (soft) or ``v <- v_reset`` (hard).  The backward pass in
    :mod:`sb3_photonic_snn.manual` reuses the membranes; :class:`LIF` gives the same values with autograd.
    """
    T = current.shape[0] if time_steps is None else time_steps
    shape = (T, *current.shape[(1 if time_steps is None else 0) :])
    membranes = current.new_empty(shape)
    spikes = current.new_empty(shape)
    beta, v_th, v_reset = config.beta, config.v_threshold, config.v_reset
    rest = 0.0 if v_reset is None else v_reset
    v: th.Tensor | None = None
    for t in range(T):
        cur = current[t] if time_steps is None else current
        m = membranes[t]
        if v is None:
            th.add(cur, beta * rest, out=m)
        else:
            th.add(cur, v, alpha=beta, out=m)
        th.ge(m, v_th, out=spikes[t])
        if t + 1 == T:
            break
        if v_reset is None:
            v = th.add(m, spikes[t], alpha=-v_th)
        elif v_reset == 0:
            v = th.addcmul(m, m, spikes[t], value=-1)  # m - m s: exactly 0 where it fired
        else:
            v = (m * (1 - spikes[t])).add_(spikes[t], alpha=v_reset)
    return spikes, membranes


def spike(x: th.Tensor, surrogate: str = "atan", alpha: float | None = None) -> th.Tensor:
    """Heaviside ``x >= 0`` forward, surrogate derivative backward.

    Written as ``H(x) + (g(x) - g(x).detach())`` with ``g`` a primitive of the surrogate: the value is
    exactly the step, the gradient exactly the surrogate, and autograd stays in C++ (no Python
    ``autograd.Function``), which is what costs time at these sizes.
    """
    step = heaviside(x)
    if not (x.requires_grad and th.is_grad_enabled()):  # inference: the surrogate would be dead weight
        return step
    g = _PRIMITIVES[surrogate](x, DEFAULT_ALPHA[surrogate] if alpha is None else alpha)
    return step + (g - g.detach())


@dataclass(frozen=True)
class LIFConfig:
    """Parameters of one LIF population; ``v_reset=None`` selects a soft (subtractive) reset."""

    tau_mem: float = 2.0
    v_threshold: float = 1.0
    v_reset: float | None = 0.0
    surrogate: str = "atan"
    alpha: float | None = None

    def __post_init__(self) -> None:
        if self.surrogate not in SURROGATES:
            raise ValueError(f"unknown surrogate {self.surrogate!r}; choose one of {SURROGATES}")
        if not self.tau_mem >= 1.0:
            raise ValueError(f"tau_mem must be >= 1 (decay 1 - 1/tau in [0, 1)), got {self.tau_mem}")
        if not self.v_threshold > 0:
            raise ValueError(f"v_threshold must be > 0, got {self.v_threshold}")
        if self.alpha is not None and not self.alpha > 0:
            raise ValueError(f"surrogate alpha must be > 0, got {self.alpha}")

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

    The time loop carries only the membrane; the spikes of all T steps, with their surrogate gradient,
    are formed afterwards in one pass over the stacked pre-reset membranes.  Without autograd the
    forward is :func:`lif_unroll`, with the same values.
    """

    def __init__(self, config: LIFConfig | None = None) -> None:
        super().__init__()
        self.config = config or LIFConfig()
        self._alpha = self.config.surrogate_alpha

    def forward(self, current: th.Tensor, time_steps: int | None = None) -> th.Tensor:
        """``current``: ``(T, batch, n)`` or, with ``time_steps`` given, a constant ``(batch, n)`` input."""
        cfg = self.config
        if not (current.requires_grad and th.is_grad_enabled()):
            return lif_unroll(current, time_steps, cfg)[0]
        steps = current.unbind(0) if time_steps is None else (current,) * time_steps
        beta, v_th, v_reset = cfg.beta, cfg.v_threshold, cfg.v_reset
        rest = 0.0 if v_reset is None else v_reset
        membranes = []
        v: th.Tensor | None = None
        for cur in steps:
            v = cur + beta * rest if v is None else th.add(cur, v, alpha=beta)
            membranes.append(v)
            fired = heaviside(v, v_th)  # no gradient: the reset is detached
            if v_reset is None:
                v = th.add(v, fired, alpha=-v_th)
            else:
                v = (v * (1 - fired)).add_(fired, alpha=v_reset)
        return spike(th.stack(membranes, 0) - v_th, cfg.surrogate, self._alpha)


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
