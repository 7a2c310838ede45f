"""Hand-written forward and backward passes for TD3's small networks.

At the paper's sizes (16x16 actor, 32x32 critics, batch 256) a gradient step is a few hundred tiny torch ops,
and autograd's bookkeeping (graph nodes, saved tensors, gradient accumulation, zeroing) costs more than the
arithmetic.  The backward passes of these networks are short and fixed, so they are written out here:

* :class:`TwinCritic` -- SB3's twin ``ContinuousCritic`` Q networks as one stacked network.  Their weights
  (and those of the target critics) are rebound as views into one flat tensor per network, so the twin
  forward is one ``baddbmm`` per layer without stacking, the gradients of both land in one ``bmm`` per
  layer, and Polyak averaging of all critic weights is one ``lerp_``.
* :class:`MlpActor` -- SB3's ANN ``Actor`` (``Linear/ReLU ... Linear/Tanh``).
* :class:`SpikingActorPass` -- :class:`~sb3_photonic_snn.policies.SpikingActor` with software or static
  (frozen chip-equivalent) layers, LIF neurons with the surrogate derivative, reset detached.

Every pass computes exactly what autograd computes on the modules (tests compare them); networks they do
not cover (other activations, live or phase-parametrized chip layers, frozen parameters) make
:func:`actor_pass` return None, and the caller uses autograd.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.td3.policies import Actor
from torch import nn

from sb3_photonic_snn.fast.layers import (
    LinearStep,
    as_input,
    make_step,
    relu_backward,
    supported_linear,
    written,
)
from sb3_photonic_snn.policies import SpikingActor
from sb3_photonic_snn.snn import (
    LIF,
    LIFConfig,
    PopulationEncoder,
    RunningNormalizer,
    lif_unroll,
    surrogate_derivative,
    unroll_values,
)

Tensor = th.Tensor


class MlpActor:
    """SB3's ANN actor ``Linear/ReLU ... Linear/Tanh`` on flat observations."""

    def __init__(self, actor: Actor) -> None:
        mods = list(actor.mu)
        self._container, self._modules = actor.mu._modules, mods
        self.steps = [LinearStep(m) for m in mods[0:-1:2]]

    @staticmethod
    def supports(actor: nn.Module) -> bool:
        if type(actor) is not Actor or not isinstance(actor.features_extractor, FlattenExtractor):
            return False
        mods = list(actor.mu)
        if len(mods) < 2 or len(mods) % 2 or not isinstance(mods[-1], nn.Tanh):
            return False
        linears, acts = mods[0:-1:2], mods[1:-1:2]
        return all(isinstance(m, nn.Linear) and supported_linear(m) for m in linears) and all(
            isinstance(m, nn.ReLU) for m in acts
        )

    def valid(self) -> bool:
        """Still the modules it was built from (the MZI slot may have been swapped since)."""
        return list(self._container.values()) == self._modules

    def parameters_written(self) -> list[nn.Parameter]:
        return written(self.steps)

    def forward(self, obs: Tensor, keep: list[Tensor] | None = None) -> Tensor:
        h = obs.flatten(1)
        last = len(self.steps) - 1
        for i, step in enumerate(self.steps):
            if keep is not None:
                keep.append(h)
            h = step.forward(h)
            h = h.tanh_() if i == last else h.relu_()
        return h

    def forward_numpy(self, obs: np.ndarray) -> np.ndarray:
        h = as_input(obs, self.steps[0])
        last = len(self.steps) - 1
        for i, step in enumerate(self.steps):
            h = step.forward_numpy(h)
            h = np.tanh(h, out=h) if i == last else np.maximum(h, 0, out=h)
        return h

    def backward(self, keep: list[Tensor], action: Tensor, grad_action: Tensor) -> None:
        g = grad_action * (1 - action * action)
        for i in range(len(self.steps) - 1, -1, -1):
            g = self.steps[i].backward(g, keep[i], need_input_grad=i > 0)
            if i:
                g = relu_backward(g, keep[i])


@dataclass
class Margin:
    """A hinge on the membranes of one LIF population (one that a chip layer feeds), added to the actor's
    loss: ``weight * mean(relu(1 - |v - v_th| / width))`` over steps, batch and neurons.  ``width``
    (``(T, 1, n)``) is a few read-noise stds of each chip output, grown over the steps as the noise
    integrates in the membrane; the term pushes membranes out of the band where one reading flips a spike.
    ``band_fraction``: the share of membranes inside the band at the last backward."""

    layer: int
    width: np.ndarray
    weight: float
    band_fraction: float = 0.0

    def grad(self, membranes: np.ndarray, v_threshold: float) -> np.ndarray:
        """``d loss / d v`` on arrays of the membranes' shape."""
        d = membranes - v_threshold
        inside = np.abs(d) < self.width
        self.band_fraction = float(inside.mean())
        grad = np.divide(-np.sign(d), self.width, out=np.zeros_like(d), where=inside)
        return grad * (self.weight / d.size)


def margin_widths(read_noise_std: np.ndarray, sigmas: float, beta: float, T: int) -> np.ndarray:
    """``sigmas`` times the std of the read noise integrated in a membrane at each step (no reset:
    ``sqrt(sum_k<=t beta^2k)`` readings' worth), ``(T, 1, n)``."""
    growth = np.sqrt(np.cumsum(beta ** (2 * np.arange(T))))
    return (sigmas * growth[:, None, None] * np.asarray(read_noise_std)[None, None, :]).astype(np.float32)


def _lif_backward(
    grad_spikes: Tensor, unrolled: tuple, config: LIFConfig, scale: float = 1.0, margin: Margin | None = None
) -> Tensor:
    """``dL/dI_t`` from ``scale * dL/ds_t`` (plus ``margin``'s term on the membranes): the surrogate at
    each step plus the membrane carried to the next through the detached reset (soft: passed on; hard:
    blocked where the neuron fired).

    On arrays, like the forward kernel (:func:`sb3_photonic_snn.snn.lif_unroll`): these are a dozen
    small elementwise ops, where numpy's per-call cost is a fraction of torch's."""
    _, membranes, gates = unrolled
    v = membranes.cpu().numpy()
    extra = None if margin is None else margin.grad(v, config.v_threshold)
    g = surrogate_derivative(v - config.v_threshold, config, scale)
    g *= grad_spikes.cpu().numpy()
    if extra is not None:
        g += extra
    beta = config.beta
    carry = None if config.v_reset is None else gates.cpu().numpy()  # hard reset: 1 where quiet
    for t in range(g.shape[0] - 2, -1, -1):
        nxt = g[t + 1] * beta
        if carry is not None:
            nxt *= carry[t]
        g[t] += nxt
    return th.from_numpy(g).to(grad_spikes.device)


class SpikingActorPass:
    """:class:`SpikingActor` forward and backward, layer-major as the module computes it."""

    def __init__(self, actor: SpikingActor, read_noise: bool = False, margins: Sequence[Margin] = ()) -> None:
        self.actor, self.margins = actor, tuple(margins)
        self._container, self._modules = actor.linears._modules, [*actor.linears, actor.head]
        self.steps = [make_step(m, read_noise) for m in actor.linears]
        self.head = make_step(actor.head, read_noise)
        self.configs = [n.config for n in actor.neurons]
        self.encoder = None if isinstance(actor.encoder, nn.Identity) else actor.encoder
        self.normalizer = None if isinstance(actor.normalizer, nn.Identity) else actor.normalizer

    @staticmethod
    def supports(actor: nn.Module) -> bool:
        if type(actor) is not SpikingActor or not isinstance(actor.features_extractor, FlattenExtractor):
            return False
        if not isinstance(actor.encoder, nn.Identity | PopulationEncoder):
            return False
        if not isinstance(actor.normalizer, nn.Identity | RunningNormalizer):
            return False
        if not all(type(n) is LIF for n in actor.neurons):
            return False
        return all(supported_linear(m) for m in actor.linears) and supported_linear(actor.head)

    def valid(self) -> bool:
        """Still the modules it was built from (a chip slot may have been swapped since)."""
        return [*self._container.values(), self.actor.head] == self._modules

    def parameters_written(self) -> list[nn.Parameter]:
        return written([*self.steps, self.head])

    def forward(self, obs: Tensor, keep: list | None = None) -> Tensor:
        x = obs.flatten(1) if self.normalizer is None else self.normalizer(obs.flatten(1))
        x = x if self.encoder is None else self.encoder(x)
        if keep is not None:
            keep.append(x)
        if not self.steps:
            return self.head.forward(x).tanh_()
        T, batch = self.actor.time_steps, x.shape[0]
        unrolled = lif_unroll(self.steps[0].forward(x), T, self.configs[0])
        recorded = [unrolled]
        for step, config in zip(self.steps[1:], self.configs[1:], strict=True):
            current = step.forward(unrolled[0].reshape(T * batch, -1)).reshape(T, batch, -1)
            unrolled = lif_unroll(current, None, config)
            recorded.append(unrolled)
        self.actor.__dict__["_last_spikes"] = [
            u[0] for u in recorded
        ]  # a plain attribute: skip Module's setattr
        count = unrolled[0].sum(0)  # the head sees the rate count / T: SpikingActor's own formula
        if keep is not None:
            keep.extend(recorded)
            keep.append(count)
        return self._head(count, T).tanh_()

    def forward_numpy(self, obs: np.ndarray) -> np.ndarray:
        """The forward on arrays, for the rollout's one observation per step: at batch 1 every op is
        overhead, and numpy's is a fraction of torch's.  Direct encoding only (else the torch pass runs)."""
        obs = (
            obs
            if self.normalizer is None
            else self.normalizer.forward_numpy(np.asarray(obs).reshape(len(obs), -1))
        )
        x = as_input(obs, self.steps[0] if self.steps else self.head)
        if not self.steps:
            return np.tanh(self.head.forward_numpy(x))
        T, batch = self.actor.time_steps, x.shape[0]
        spikes = unroll_values(self.steps[0].forward_numpy(x), T, False, self.configs[0])[0]
        for step, config in zip(self.steps[1:], self.configs[1:], strict=True):
            current = step.forward_numpy(spikes.reshape(T * batch, -1)).reshape(T, batch, -1)
            spikes = unroll_values(current, T, True, config)[0]
        count = spikes.sum(0)
        z = (
            self.head.forward_numpy(count, 1 / T)
            if self.head.trainable
            else self.head.forward_numpy(count / T)
        )
        return np.tanh(z, out=z)

    def _head(self, count: Tensor, T: int) -> Tensor:
        """The output layer on the spike count: ``count / T`` folded into a software head (as the module
        does), the rate itself into a chip module's (as it receives it there)."""
        return (
            self.head.forward(count, alpha=1 / T)
            if self.head.trainable
            else self.head.forward(count * (1 / T))
        )

    def backward(self, keep: list, action: Tensor, grad_action: Tensor) -> None:
        g = grad_action * (1 - action * action)
        x = keep[0]
        if not self.steps:
            self.head.backward(g, x, need_input_grad=False)
            self.head.finish()
            return
        recorded, count = keep[1:-1], keep[-1]
        T, batch = self.actor.time_steps, x.shape[0]
        g = self.head.backward(g, count, need_input_grad=True, alpha=1 / T)
        grad_spikes = g.unsqueeze(0).expand(T, -1, -1)
        scale = 1 / T  # d count/T / d s_t, folded into the surrogate
        for i in range(len(self.steps) - 1, 0, -1):
            g_current = _lif_backward(grad_spikes, recorded[i], self.configs[i], scale, self._margin(i))
            below = recorded[i - 1][0].reshape(T * batch, -1)
            grad_spikes = self.steps[i].backward(
                g_current.reshape(T * batch, -1), below, need_input_grad=True
            )
            grad_spikes = grad_spikes.reshape(T, batch, -1)
            scale = 1.0
        g_current = _lif_backward(grad_spikes, recorded[0], self.configs[0], scale, self._margin(0)).sum(0)
        self.steps[0].backward(g_current, x, need_input_grad=False)
        for step in [*self.steps, self.head]:
            step.finish()

    def _margin(self, layer: int) -> Margin | None:
        return next((m for m in self.margins if m.layer == layer), None)


def actor_pass(
    actor: nn.Module, read_noise: bool = False, margins: Sequence[Margin] = ()
) -> MlpActor | SpikingActorPass | None:
    """The hand-written pass for ``actor``, or None when autograd has to do it; ``read_noise``: a static
    chip layer adds its read noise (the actor being updated, not its target); ``margins``: the membrane
    hinges of a spiking actor's update, one per chip-fed LIF population."""
    if MlpActor.supports(actor):
        return MlpActor(actor)  # type: ignore[arg-type]
    if SpikingActorPass.supports(actor):
        return SpikingActorPass(actor, read_noise, margins)  # type: ignore[arg-type]
    return None
