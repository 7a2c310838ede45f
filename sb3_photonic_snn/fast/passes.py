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

import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.td3.policies import Actor
from torch import nn

from sb3_photonic_snn.mzi_layers import StaticMZILayer
from sb3_photonic_snn.policies import SpikingActor
from sb3_photonic_snn.snn import (
    LIF,
    LIFConfig,
    PopulationEncoder,
    lif_unroll,
    surrogate_derivative,
    unroll_values,
)

Tensor = th.Tensor


_threshold_backward = th.ops.aten.threshold_backward.default


def _relu_backward(grad: Tensor, output: Tensor) -> Tensor:
    """``grad`` where the ReLU output is positive, else 0 (autograd's own kernel; a bool mask is slower)."""
    return _threshold_backward(grad, output, 0)


def _grad_buffer(p: nn.Parameter) -> Tensor:
    """``p.grad``, allocated once and then overwritten in place by the backward passes."""
    if p.grad is None:
        p.grad = th.empty_like(p)
    return p.grad


class TwinCritic:
    """The ``n`` Q networks of a critic and its target as stacked networks on flat storage.

    ``layers``/``target_layers`` come from :func:`sb3_photonic_snn.fast.twin_layers`.  After construction
    the critics' parameters are views into ``self.flat`` (and ``self.target_flat``); values are kept, and
    SB3's modules, optimizer, ``state_dict`` and save/load go on working on the same parameter objects.
    """

    def __init__(self, layers: list, target_layers: list) -> None:
        self.relu = [relu for _, relu in layers]
        self.params = [p for linears, _ in layers for lin in linears for p in (lin.weight, lin.bias)]
        self.flat, self.w, self.b = self._bind(layers)
        self.target_flat, self.tw, self.tb = self._bind(target_layers)
        self.grad = th.zeros_like(self.flat)
        self.gw, self.gb = self._views(self.grad, layers)
        self._bind_grads(layers)
        self._layers = layers
        self._q1: tuple | None = None
        # cached views: they follow every in-place update of the flat storage
        self.wt = [w.transpose(1, 2) for w in self.w]
        self.bu = [b.unsqueeze(1) for b in self.b]
        self.twt = [w.transpose(1, 2) for w in self.tw]
        self.tbu = [b.unsqueeze(1) for b in self.tb]

    @staticmethod
    def _views(flat: Tensor, layers: list) -> tuple[list[Tensor], list[Tensor]]:
        ws, bs, offset = [], [], 0
        for linears, _ in layers:
            n, (out, inp) = len(linears), linears[0].weight.shape
            ws.append(flat[offset : offset + n * out * inp].view(n, out, inp))
            offset += n * out * inp
            bs.append(flat[offset : offset + n * out].view(n, out))
            offset += n * out
        return ws, bs

    def _bind(self, layers: list) -> tuple[Tensor, list[Tensor], list[Tensor]]:
        ref = layers[0][0][0].weight
        size = sum(len(lins) * (lins[0].weight.numel() + lins[0].bias.numel()) for lins, _ in layers)
        flat = th.empty(size, dtype=ref.dtype, device=ref.device)
        ws, bs = self._views(flat, layers)
        with th.no_grad():
            for (linears, _), w, b in zip(layers, ws, bs, strict=True):
                for k, lin in enumerate(linears):
                    w[k].copy_(lin.weight)
                    b[k].copy_(lin.bias)
                    lin.weight.data = w[k]
                    lin.bias.data = b[k]
        return flat, ws, bs

    def _bind_grads(self, layers: list) -> None:
        self._first_grad = self.gw[0][0]
        for (linears, _), gw, gb in zip(layers, self.gw, self.gb, strict=True):
            for k, lin in enumerate(linears):
                lin.weight.grad = self._first_grad if lin.weight is self.params[0] else gw[k]
                lin.bias.grad = gb[k]

    def bound(self, layers: list) -> bool:
        """Still the same modules on the same storage (a device move or reload would break this)."""
        return layers is self._layers and self.params[0].data_ptr() == self.flat.data_ptr()

    def target_q(self, x: Tensor) -> Tensor:
        """``(n, batch, 1)`` Q values of the target critics (no gradient)."""
        h = x.unsqueeze(0).expand(len(self.w[0]), -1, -1)
        for wt, bu, relu in zip(self.twt, self.tbu, self.relu, strict=True):
            h = th.baddbmm(bu, h, wt)
            if relu:
                h = h.relu_()
        return h

    def loss_and_grads(self, x: Tensor, target: Tensor) -> Tensor:
        """Sum over the critics of ``mse(Q_k(x), target)``; its gradient is written into the critics'
        ``.grad`` (overwritten, so no zeroing is needed)."""
        if self.params[0].grad is not self._first_grad:  # someone reset the grads: bind them again
            self._bind_grads(self._layers)
        inputs = [x.unsqueeze(0).expand(len(self.w[0]), -1, -1)]
        h = inputs[0]
        for wt, bu, relu in zip(self.wt, self.bu, self.relu, strict=True):
            h = th.baddbmm(bu, h, wt)
            if relu:
                h = h.relu_()
            inputs.append(h)
        diff = h - target
        batch = x.shape[0]
        loss = diff.square().sum() / batch
        g = diff.mul_(2.0 / batch)
        for layer in range(len(self.w) - 1, -1, -1):
            inp = inputs[layer]
            th.bmm(g.transpose(1, 2), inp, out=self.gw[layer])
            th.sum(g, 1, out=self.gb[layer])
            if layer:
                g = _relu_backward(th.bmm(g, self.w[layer]), inp)
        return loss

    def q1_and_input_grad(self, x: Tensor, scale: float, columns: slice) -> tuple[Tensor, Tensor]:
        """``Q_1(x)`` and the gradient of ``scale * sum(Q_1(x))`` with respect to ``x[:, columns]``
        (no weight gradients: this is what the actor's loss needs from the critic)."""
        if self._q1 is None or self._q1[0] != columns:
            w1 = [w[0] for w in self.w]
            w1[0] = w1[0][:, columns]
            self._q1 = (columns, [w[0].T for w in self.w], [b[0] for b in self.b], w1)
        _, wt, b, w_back = self._q1
        inputs, h = [], x
        for layer_wt, layer_b, relu in zip(wt, b, self.relu, strict=True):
            inputs.append(h)
            h = th.addmm(layer_b, h, layer_wt)
            if relu:
                h = h.relu_()
        last = len(self.w) - 1
        g = (w_back[last] * scale).expand(x.shape[0], -1)  # d(scale q)/d(input of the last layer)
        for layer in range(last, 0, -1):
            g = _relu_backward(g, inputs[layer]) if self.relu[layer - 1] else g
            g = g @ w_back[layer - 1]
        return h, g

    def polyak(self, tau: float) -> None:
        """``target <- (1 - tau) target + tau critic`` for every weight at once."""
        self.target_flat.lerp_(self.flat, tau)


class _LinearStep:
    """One affine layer of an actor: a software ``nn.Linear`` (trainable) or a frozen static chip layer."""

    def __init__(self, module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            self.weight, self.bias, self.trainable = module.weight, module.bias, True
        else:
            assert isinstance(module, StaticMZILayer)
            self.weight, self.bias, self.trainable = module.equivalent, module.bias, False
        self._arrays: tuple | None = None

    def forward(self, x: Tensor, alpha: float = 1.0) -> Tensor:
        return th.addmm(self.bias, x, self.weight.T, alpha=alpha)

    def forward_numpy(self, x: np.ndarray, alpha: float = 1.0) -> np.ndarray:
        """The same layer on arrays that share the parameters' memory (one env's action per step)."""
        arrays = self._arrays
        if arrays is None or arrays[0] != self.weight.data_ptr() or arrays[1] != self.bias.data_ptr():
            # views of the parameters' memory: they follow every in-place update, until the storage moves
            w, b = self.weight.detach().numpy(), self.bias.detach().numpy()
            arrays = self._arrays = (self.weight.data_ptr(), self.bias.data_ptr(), w.T, b)
        y = x @ arrays[2]
        if alpha != 1.0:
            y *= alpha
        y += arrays[3]
        return y

    def backward(self, g: Tensor, x: Tensor, need_input_grad: bool, alpha: float = 1.0) -> Tensor | None:
        """Write the parameter gradients for output gradient ``g`` at input ``x`` (the layer computes
        ``b + alpha x W^T``); return ``dL/dx / alpha``, so that a caller can fold ``alpha`` in later."""
        if self.trainable:
            w_grad = th.mm(g.T, x, out=_grad_buffer(self.weight))
            if alpha != 1.0:
                w_grad.mul_(alpha)
            th.sum(g, 0, out=_grad_buffer(self.bias))
        return g @ self.weight if need_input_grad else None


def _as_input(obs: np.ndarray, first: _LinearStep) -> np.ndarray:
    """Observations as a float array of the parameters' dtype, one row per env."""
    obs = np.asarray(obs)
    return obs.reshape(len(obs), -1).astype(first.weight.detach().numpy().dtype, copy=False)


def _written(steps: list[_LinearStep]) -> list[nn.Parameter]:
    return [p for step in steps if step.trainable for p in (step.weight, step.bias)]


def _supported_linear(module: nn.Module) -> bool:
    if isinstance(module, StaticMZILayer):
        return True
    return (
        isinstance(module, nn.Linear)
        and module.bias is not None
        and module.weight.requires_grad
        and module.bias.requires_grad
    )


class MlpActor:
    """SB3's ANN actor ``Linear/ReLU ... Linear/Tanh`` on flat observations."""

    def __init__(self, actor: Actor) -> None:
        mods = list(actor.mu)
        self._container, self._modules = actor.mu._modules, mods
        self.steps = [_LinearStep(m) for m in mods[0:-1:2]]

    @staticmethod
    def supports(actor: nn.Module) -> bool:
        if type(actor) is not Actor or not isinstance(actor.features_extractor, FlattenExtractor):
            return False
        mods = list(actor.mu)
        if len(mods) < 2 or len(mods) % 2 or not isinstance(mods[-1], nn.Tanh):
            return False
        linears, acts = mods[0:-1:2], mods[1:-1:2]
        return all(isinstance(m, nn.Linear) and _supported_linear(m) for m in linears) and all(
            isinstance(m, nn.ReLU) for m in acts
        )

    def valid(self) -> bool:
        """Still the modules it was built from (the MZI slot may have been swapped since)."""
        return list(self._container.values()) == self._modules

    def parameters_written(self) -> list[nn.Parameter]:
        return _written(self.steps)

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
        h = _as_input(obs, self.steps[0])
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
                g = _relu_backward(g, keep[i])


def _lif_backward(grad_spikes: Tensor, unrolled: tuple, config: LIFConfig, scale: float = 1.0) -> Tensor:
    """``dL/dI_t`` from ``scale * dL/ds_t``: the surrogate at each step plus the membrane carried to the
    next through the detached reset (soft: passed on; hard: blocked where the neuron fired).

    On arrays, like the forward kernel (:func:`sb3_photonic_snn.snn.lif_unroll`): these are a dozen
    small elementwise ops, where numpy's per-call cost is a fraction of torch's."""
    _, membranes, gates = unrolled
    g = surrogate_derivative(membranes.cpu().numpy() - config.v_threshold, config, scale)
    g *= grad_spikes.cpu().numpy()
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

    def __init__(self, actor: SpikingActor) -> None:
        self.actor = actor
        self._container, self._modules = actor.linears._modules, list(actor.linears)
        self.steps = [_LinearStep(m) for m in actor.linears]
        self.head = _LinearStep(actor.head)
        self.configs = [n.config for n in actor.neurons]
        self.encoder = None if isinstance(actor.encoder, nn.Identity) else actor.encoder

    @staticmethod
    def supports(actor: nn.Module) -> bool:
        if type(actor) is not SpikingActor or not isinstance(actor.features_extractor, FlattenExtractor):
            return False
        if not isinstance(actor.encoder, nn.Identity | PopulationEncoder):
            return False
        if not all(type(n) is LIF for n in actor.neurons):
            return False
        return all(_supported_linear(m) for m in actor.linears) and _supported_linear(actor.head)

    def valid(self) -> bool:
        """Still the modules it was built from (the MZI slot may have been swapped since)."""
        return list(self._container.values()) == self._modules

    def parameters_written(self) -> list[nn.Parameter]:
        return _written([*self.steps, self.head])

    def forward(self, obs: Tensor, keep: list | None = None) -> Tensor:
        x = obs.flatten(1) if self.encoder is None else self.encoder(obs.flatten(1))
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
        return self.head.forward(count, alpha=1 / T).tanh_()

    def forward_numpy(self, obs: np.ndarray) -> np.ndarray:
        """The forward on arrays, for the rollout's one observation per step: at batch 1 every op is
        overhead, and numpy's is a fraction of torch's.  Direct encoding only (else the torch pass runs)."""
        x = _as_input(obs, self.steps[0] if self.steps else self.head)
        if not self.steps:
            return np.tanh(self.head.forward_numpy(x))
        T, batch = self.actor.time_steps, x.shape[0]
        spikes = unroll_values(self.steps[0].forward_numpy(x), T, False, self.configs[0])[0]
        for step, config in zip(self.steps[1:], self.configs[1:], strict=True):
            current = step.forward_numpy(spikes.reshape(T * batch, -1)).reshape(T, batch, -1)
            spikes = unroll_values(current, T, True, config)[0]
        z = self.head.forward_numpy(spikes.sum(0), alpha=1 / T)
        return np.tanh(z, out=z)

    def backward(self, keep: list, action: Tensor, grad_action: Tensor) -> None:
        g = grad_action * (1 - action * action)
        x = keep[0]
        if not self.steps:
            self.head.backward(g, x, need_input_grad=False)
            return
        recorded, count = keep[1:-1], keep[-1]
        T, batch = self.actor.time_steps, x.shape[0]
        g = self.head.backward(g, count, need_input_grad=True, alpha=1 / T)
        grad_spikes = g.unsqueeze(0).expand(T, -1, -1)
        scale = 1 / T  # d count/T / d s_t, folded into the surrogate
        for i in range(len(self.steps) - 1, 0, -1):
            g_current = _lif_backward(grad_spikes, recorded[i], self.configs[i], scale).reshape(T * batch, -1)
            below = recorded[i - 1][0].reshape(T * batch, -1)
            grad_spikes = self.steps[i].backward(g_current, below, need_input_grad=True).reshape(T, batch, -1)
            scale = 1.0
        g_current = _lif_backward(grad_spikes, recorded[0], self.configs[0], scale).sum(0)
        self.steps[0].backward(g_current, x, need_input_grad=False)


def actor_pass(actor: nn.Module) -> MlpActor | SpikingActorPass | None:
    """The hand-written pass for ``actor``, or None when autograd has to do it."""
    if MlpActor.supports(actor):
        return MlpActor(actor)  # type: ignore[arg-type]
    if SpikingActorPass.supports(actor):
        return SpikingActorPass(actor)  # type: ignore[arg-type]
    return None
