"""The affine layers of an actor as the hand-written passes use them: a software ``nn.Linear``, a
frozen static chip layer, or a phase-parametrized chip layer (hardware-aware training)."""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_photonic_snn.fast.mesh_model import PaperMeshModel
from sb3_photonic_snn.mzi_layers import PHASE_LAYERS, PhaseMZILayer, StaticMZILayer, TiledPhaseLayer

Tensor = th.Tensor


_threshold_backward = th.ops.aten.threshold_backward.default


def relu_backward(grad: Tensor, output: Tensor) -> Tensor:
    """``grad`` where the ReLU output is positive, else 0 (autograd's own kernel; a bool mask is slower)."""
    return _threshold_backward(grad, output, 0)


def grad_buffer(p: nn.Parameter) -> Tensor:
    """``p.grad``, allocated once and then overwritten in place by the backward passes."""
    if p.grad is None:
        p.grad = th.empty_like(p)
    return p.grad


class LinearStep:
    """One affine layer of an actor: a software ``nn.Linear`` (trainable), or a static chip layer (its
    matrix frozen; with a digital side, its per-output gain and bias trained)."""

    def __init__(self, module: nn.Module, read_noise: bool = False) -> None:
        self.noise: Tensor | None = None
        self.gain: nn.Parameter | None = None
        if isinstance(module, nn.Linear):
            self.weight, self.bias, self.trainable = module.weight, module.bias, True
        else:
            assert isinstance(module, StaticMZILayer)
            self.weight, self.bias, self.trainable = module.equivalent, module.bias, False
            self.gain = module.output_gain
            self.noise = module.read_noise if read_noise else None
        self._arrays: tuple | None = None
        self._reading: Tensor | None = None  # the chip's reading at the last forward (with a gain)

    def forward(self, x: Tensor, alpha: float = 1.0) -> Tensor:
        """The layer on a training batch; a static chip layer with read noise adds it to the reading (see
        :class:`StaticMZILayer`; the rollout's :meth:`forward_numpy` never does)."""
        if self.gain is not None:
            reading = th.mm(x, self.weight.T)
            if self.noise is not None:
                reading.addcmul_(th.randn_like(reading), self.noise)
            self._reading = reading
            return th.addcmul(self.bias, reading, self.gain)
        y = th.addmm(self.bias, x, self.weight.T, alpha=alpha)
        if self.noise is not None:
            y.addcmul_(th.randn_like(y), self.noise)
        return y

    def forward_numpy(self, x: np.ndarray, alpha: float = 1.0) -> np.ndarray:
        """The same layer on arrays that share the parameters' memory (one env's action per step)."""
        arrays = self._arrays
        if arrays is None or arrays[0] != self.weight.data_ptr() or arrays[1] != self.bias.data_ptr():
            # views of the parameters' memory: they follow every in-place update, until the storage moves
            w, b = self.weight.detach().numpy(), self.bias.detach().numpy()
            g = None if self.gain is None else self.gain.detach().numpy()
            arrays = self._arrays = (self.weight.data_ptr(), self.bias.data_ptr(), w.T, b, g)
        y = x @ arrays[2]
        if alpha != 1.0:
            y *= alpha
        if arrays[4] is not None:
            y *= arrays[4]
        y += arrays[3]
        return y

    def written(self) -> list[nn.Parameter]:
        """The parameters whose gradients this step writes."""
        if self.trainable:
            return [self.weight, self.bias]
        return [] if self.gain is None else [self.gain, self.bias]

    def finish(self) -> None:
        """After the backward of the whole network (nothing to do for an affine layer)."""

    def backward(self, g: Tensor, x: Tensor, need_input_grad: bool, alpha: float = 1.0) -> Tensor | None:
        """Write the parameter gradients for output gradient ``g`` at input ``x`` (the layer computes
        ``b + alpha x W^T``); return ``dL/dx / alpha``, so that a caller can fold ``alpha`` in later."""
        if self.gain is not None:  # y = b + gain * reading, reading = x W^T (+ noise)
            assert self._reading is not None, "backward before forward"
            th.sum(g * self._reading, 0, out=grad_buffer(self.gain))
            th.sum(g, 0, out=grad_buffer(self.bias))
            self._reading = None
            return (g * self.gain) @ self.weight if need_input_grad else None
        if self.trainable:
            w_grad = th.mm(g.T, x, out=grad_buffer(self.weight))
            if alpha != 1.0:
                w_grad.mul_(alpha)
            th.sum(g, 0, out=grad_buffer(self.bias))
        return g @ self.weight if need_input_grad else None


class PhaseWeight:
    """The weight ``g * ideal_matrix(phases)`` of a phase layer (of every tile, assembled, for a tiled
    one), built once per change of its phases (they move once per ``train`` call) and shared by the
    actor's and the target's passes.  The backward pushes dL/dW through the mesh model in one reverse
    pass (all tiles at once): written out on arrays for the paper topology
    (:mod:`~sb3_photonic_snn.fast.mesh_model`), through autograd on the torch model otherwise."""

    def __init__(self, layer: PhaseMZILayer | TiledPhaseLayer) -> None:
        self.layer = layer
        self.model = PaperMeshModel(layer.topology) if layer.topology.name == "paper" else None
        self.layout = getattr(layer, "layout", None)  # a tiled layer's grid
        self.key: tuple | None = None
        self.built: Any = None
        with th.no_grad():
            self.value = layer.weight().detach().clone()  # updated in place: numpy views follow it

    def current(self) -> Tensor:
        layer = self.layer
        key = (layer.phases._version, layer.log_gain._version, layer.phases.data_ptr())
        if key != self.key:
            with th.inference_mode(False), th.no_grad():
                if self.model is not None:
                    phases, log_gain = layer.phases.detach().numpy(), layer.log_gain.detach().numpy()
                    self.built = self.model.forward(phases, log_gain)
                    weight = (
                        self.built.weight if self.layout is None else self.layout.assemble(self.built.weight)
                    )
                    self.value.copy_(th.from_numpy(np.ascontiguousarray(weight)))
                else:
                    with th.enable_grad():
                        self.built = layer.weight()
                    self.value.copy_(self.built)
            self.key = key
        return self.value

    def push(self, grad_weight: Tensor) -> None:
        """Accumulate dL/dphases and dL/dlog_gain for ``grad_weight`` = dL/dW, as autograd would."""
        self.current()
        layer = self.layer
        with th.inference_mode(False):
            if self.model is None:
                with th.enable_grad():
                    self.built.backward(grad_weight, retain_graph=True)
                return
            phases, grad_weight = layer.phases.detach().numpy(), grad_weight.double().numpy()
            if self.layout is not None:
                grad_weight = self.layout.blocks(grad_weight)
            grad, grad_log_gain = self.model.backward(self.built, grad_weight, phases)
            for param, value in (
                (layer.phases, th.from_numpy(grad)),
                (layer.log_gain, th.as_tensor(grad_log_gain)),
            ):
                value = value.to(param.dtype)
                param.grad = value if param.grad is None else param.grad.add_(value)


_PHASE_WEIGHTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class PhaseStep(LinearStep):
    """A phase-parametrized chip layer (hardware-aware training): an affine step on the present weight;
    its weight gradient goes through the mesh model into the phases when the backward finishes."""

    def __init__(self, module: PhaseMZILayer | TiledPhaseLayer) -> None:
        shared = _PHASE_WEIGHTS.get(module)
        if shared is None:
            shared = _PHASE_WEIGHTS[module] = PhaseWeight(module)
        self.shared, self.layer = shared, module
        self.weight, self.bias, self.trainable = shared.value, module.bias, True
        self._arrays, self.noise, self.gain, self._reading = None, None, None, None
        self._grad_weight: Tensor | None = None

    def written(self) -> list[nn.Parameter]:
        return [self.layer.phases, self.layer.log_gain, self.bias]

    def forward(self, x: Tensor, alpha: float = 1.0) -> Tensor:
        self.shared.current()
        return super().forward(x, alpha)

    def forward_numpy(self, x: np.ndarray, alpha: float = 1.0) -> np.ndarray:
        self.shared.current()
        return super().forward_numpy(x, alpha)

    def backward(self, g: Tensor, x: Tensor, need_input_grad: bool, alpha: float = 1.0) -> Tensor | None:
        grad = th.mm(g.T, x)
        self._grad_weight = grad if alpha == 1.0 else grad.mul_(alpha)
        bias_grad = th.sum(g, 0)  # accumulated, as autograd does across the gradient steps of a call
        self.bias.grad = bias_grad if self.bias.grad is None else self.bias.grad.add_(bias_grad)
        return g @ self.weight if need_input_grad else None

    def finish(self) -> None:
        if self._grad_weight is not None:
            self.shared.push(self._grad_weight)
            self._grad_weight = None


def make_step(module: nn.Module, read_noise: bool = False) -> LinearStep:
    """The step of one layer; ``read_noise``: a static chip layer adds its read noise (the actor's
    update pass, as SB3's train does with the actor in training mode and its target in eval mode)."""
    return PhaseStep(module) if isinstance(module, PHASE_LAYERS) else LinearStep(module, read_noise)


def as_input(obs: np.ndarray, first: LinearStep) -> np.ndarray:
    """Observations as a float array of the parameters' dtype, one row per env."""
    obs = np.asarray(obs)
    return obs.reshape(len(obs), -1).astype(first.weight.detach().numpy().dtype, copy=False)


def written(steps: list[LinearStep]) -> list[nn.Parameter]:
    return [p for step in steps for p in step.written()]


def supported_linear(module: nn.Module) -> bool:
    if isinstance(module, (StaticMZILayer, *PHASE_LAYERS)):
        return True
    return (
        isinstance(module, nn.Linear)
        and module.bias is not None
        and module.weight.requires_grad
        and module.bias.requires_grad
    )
