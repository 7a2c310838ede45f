"""The chip slots of a :class:`~sb3_photonic_snn.td3.PhotonicSNNTD3`: which layers of the actor run on
which chip, in which mode, with which calibration.

``model.hardware`` is a :class:`ChipSlots`.  Its :attr:`~ChipSlots.mzi` slot is the paper's: the actor's
MZI layer (L2 by default, ``policy_kwargs['mzi_layer']``); the model shows its state as
``model.calibration``, ``model.backend`` and ``model.hardware_mode`` (the names the callbacks, saved files
and the docs use), properties over the slot: every slot's state lives in its slot alone.  Beyond the
paper, any other affine layer of the actor can go on a chip of its own
(``model.map_to_chip(backend, layer=0)`` for L1, ``layer=-1`` or the last index for the output layer): a
rectangular layer on a :class:`~sb3_photonic_snn.photonics.TiledChip` (tiles of any square chip; one chip
larger than the layer is a 1 x 1 grid).  Every slot runs static or live, and trains hardware-aware (a
phase layer: one chip's phases, or every tile's for a layer on tiles) before its mapping.

Every slot maps through :func:`~sb3_photonic_snn.calibration.calibrate`, so a lab driver fits any of them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_photonic_snn.calibration import CalibrationFailed, CalibrationResult, calibrate
from sb3_photonic_snn.fast import kernels
from sb3_photonic_snn.mzi_layers import (
    HARDWARE_MODES,
    PHASE_LAYERS,
    DigitalSide,
    LiveMZILayer,
    PhaseMZILayer,
    StaticMZILayer,
    TiledPhaseLayer,
    phase_start,
)
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.policies import SpikingTD3Policy, uncompiled


def layer_name(layer: int) -> str:
    """The paper's name of affine layer ``layer``: L1, L2, ... (the output layer too: L3 after two
    hidden layers)."""
    return f"L{layer + 1}"


class ChipSlot:
    """One affine layer of the actor and the chip that computes it.

    :param model: the :class:`~sb3_photonic_snn.td3.PhotonicSNNTD3`.
    :param layer: the layer's index (0 = L1, the last = the output layer), or None for the MZI layer
        (its index is the policy's; the model's ``calibration``, ``backend`` and ``hardware_mode`` are
        this slot's state under the names the paper's pipeline uses).
    """

    def __init__(self, model: Any, layer: int | None) -> None:
        self.model, self._layer = model, layer
        self.backend: PhotonicBackend | None = None  # the chip
        self.calibration: CalibrationResult | None = None  # the last mapping's result
        self.mode: str | None = None  # 'static', 'live', 'phase', 'custom', or None (software)
        self.digital: tuple[DigitalSide, DigitalSide] | None = None  # the actor's and the target's
        self._digital_optimizer: th.optim.Optimizer | None = None
        self.optimizers: list[th.optim.Optimizer] = []  # a phase layer's own Adam, one per dtype

    @property
    def is_mzi(self) -> bool:
        return self._layer is None

    @property
    def actor(self) -> Any:
        return self.model.spiking_policy.actor

    @property
    def index(self) -> int:
        """The layer's index in the actor (0 = L1)."""
        if self._layer is None:
            return self.actor._require_mzi()
        return self._layer

    @property
    def name(self) -> str:
        return layer_name(self.index)

    def module(self) -> nn.Module:
        """What computes the layer now: its software Linear or a chip module."""
        return self.actor.layer(self.index)

    # --- what the chip should compute ---------------------------------------------------------------

    def target_weight(self) -> np.ndarray:
        """The matrix the chip should realize: a phase layer's weight, else the software weight."""
        layer = self.module()
        if isinstance(layer, PHASE_LAYERS):
            return layer.weight().detach().double().cpu().numpy()
        return self.actor.software_layer(self.index).weight.detach().double().cpu().numpy()

    def target_bias(self) -> np.ndarray:
        """The bias that goes with :meth:`target_weight` (a trained phase layer's while installed)."""
        layer = self.module()
        source = layer if isinstance(layer, PHASE_LAYERS) else self.actor.software_layer(self.index)
        return source.bias.detach().cpu().numpy().copy()

    def inputs(self, observations: np.ndarray) -> np.ndarray:
        """The vectors the layer receives for these observations (all T steps stacked where it runs T
        times), captured from the actor's own forward."""
        actor = self.actor
        captured: list[th.Tensor] = []
        hook = self.module().register_forward_pre_hook(lambda _m, args: captured.append(args[0].detach()))
        try:
            with th.no_grad():
                actor(th.as_tensor(observations, dtype=th.float32, device=self.model.device))
        finally:
            hook.remove()
        if not captured:  # a software output layer is folded into the actor's last op: its input is the rate
            captured.append(actor._last_spikes[-1].sum(0) * (1 / actor.time_steps))
        return captured[0].double().cpu().numpy()

    def replay_inputs(self, n: int) -> np.ndarray:
        """:meth:`inputs` for ``n`` replay-buffer states (fixed draw): what ``probe='data'`` sends."""
        buffer = self.model.replay_buffer
        size = buffer.buffer_size if buffer.full else buffer.pos
        if size == 0:
            raise ValueError("probe='data' needs observations: the replay buffer is empty at this step")
        idx = np.random.default_rng(0).integers(0, size, n)
        return self.inputs(buffer.observations[idx, 0])

    # --- mapping and installing ---------------------------------------------------------------------

    def map(
        self,
        backend: PhotonicBackend,
        install: str | None = None,
        probe_states: int = 256,
        min_cosine: float | None = None,
        **settings: Any,
    ) -> CalibrationResult:
        """Calibrate ``backend`` to the layer and keep the result (see ``PhotonicSNNTD3.map_to_chip``)."""
        if settings.get("probe") == "data" and settings.get("probe_inputs") is None:
            settings["probe_inputs"] = self.replay_inputs(probe_states)
        target = self.target_weight()
        settings = phase_start(self.module(), backend, settings)
        result = calibrate(backend, target, **settings)
        problem = result.problem(min_cosine)
        if problem is not None:
            raise CalibrationFailed(f"{problem}; {self.name} stays as it was", result)
        self.calibration, self.backend = result, backend
        self.set_digital(None)  # a new matrix: its digital side starts again from gains of 1
        if getattr(self.model, "_logger", None) is not None:  # a model that never ran learn() has none
            key = "hardware/calibration" if self.is_mzi else f"hardware/{self.name}_calibration"
            self.model.logger.record(f"{key}_cosine", result.cosine)
            self.model.logger.record(f"{key}_measurements", result.n_measurements)
        if install is not None:
            self.install(self.build(install))
        return result

    def build(self, mode: str) -> nn.Module:
        """A static or live module from the slot's calibration (and its backend, for live), with the
        slot's digital side when ``model.chip_digital`` trains one (:meth:`digital_side`)."""
        cal = self.calibration
        if cal is None:
            raise ValueError(f"no calibration of {self.name} yet: map it onto a chip first (map_to_chip)")
        side = self.digital_side()
        bias, gain = (self.target_bias(), None) if side is None else (side.bias, side.gain)
        if mode == "static":
            noise = cal.read_noise_std if self.model.train_with_read_noise else None
            return StaticMZILayer(cal.equivalent, bias, noise, gain)
        if mode == "live":
            if self.backend is None:
                raise ValueError("live mode needs a backend: set model.backend to the chip")
            if getattr(self.backend, "static_only", False):
                raise ValueError(
                    f"{self.backend!r} runs in static mode only (one chip reprogrammed per tile)"
                )
            self.backend.set_voltages(cal.voltages)
            return LiveMZILayer(self.backend, cal.gain, cal.equivalent, bias, self.model.live_reads, gain)
        raise ValueError(f"unknown hardware mode {mode!r}; choose one of {HARDWARE_MODES}")

    # --- the digital side: per-output gain and bias after the chip, trained -------------------------

    def digital_side(self) -> DigitalSide | None:
        """The actor's digital side of the slot: made (gains of 1, the software bias; the target's a
        copy) at the first build after a mapping when ``model.chip_digital`` is set, then kept until the
        next mapping; None without one."""
        if self.digital is None and getattr(self.model, "chip_digital", False):
            bias = self.target_bias()
            device = self.model.device
            self.set_digital((DigitalSide.start(bias).to(device), DigitalSide.start(bias).to(device)))
        return None if self.digital is None else self.digital[0]

    def set_digital(self, sides: tuple[DigitalSide, DigitalSide] | None) -> None:
        """The slot's digital sides (the actor's, the target's), e.g. as a saved model had them."""
        self.digital, self._digital_optimizer = sides, None

    def step_digital(self) -> None:
        """One Adam step of the actor's digital side on the gradients of the actor update just made (at
        the actor's learning rate), then its gradients zeroed; nothing without gradients."""
        if self.digital is None:
            return
        params = list(self.digital[0].parameters())
        if all(p.grad is None for p in params):
            return
        lr = self.model.actor.optimizer.param_groups[0]["lr"]
        if self._digital_optimizer is None:
            self._digital_optimizer = th.optim.Adam(params, lr=lr, fused=bool(self.model.fast))
        for group in self._digital_optimizer.param_groups:
            group["lr"] = lr
        kernels.adam_step(self._digital_optimizer)
        for p in params:
            if p.grad is not None:
                p.grad.zero_()

    def install(self, module: nn.Module) -> None:
        """Put a hardware module in the slot of actor and target actor (or a phase layer, whose trained
        weight goes back to the software layer when it leaves)."""
        policy, index = self.model.spiking_policy, self.index
        current = self.module()
        policy.restore_layer(index)
        if isinstance(current, PHASE_LAYERS) and not isinstance(module, PHASE_LAYERS):
            with th.no_grad():  # the phase layer was the trained network (the target's as well)
                weight = current.weight()
                for actor in (self.actor, policy.actor_target):
                    software = actor.software_layer(index)
                    software.weight.copy_(weight.to(software.weight.dtype))
                    software.bias.copy_(current.bias.to(software.bias.dtype))
        policy.set_layer(index, module.to(self.model.device), which="both")
        digital = self.digital
        if digital is not None and getattr(module, "output_gain", None) is digital[0].gain:
            policy.set_layer(index, module.retarget(digital[1]), which="target")  # Polyak-averaged copy
        self._changed(getattr(module, "mode", "custom"))
        if isinstance(module, PHASE_LAYERS):
            lr = self.model.lr_schedule(self.model._current_progress_remaining)
            by_dtype: dict[th.dtype, list] = {}
            for p in module.parameters():
                by_dtype.setdefault(p.dtype, []).append(p)
            fused = self.model.fast
            self.optimizers = [th.optim.Adam(ps, lr=lr, fused=fused) for ps in by_dtype.values()]

    def enable_phases(
        self, topology: Topology | str, tile_size: int | None = None
    ) -> PhaseMZILayer | TiledPhaseLayer:
        """Hardware-aware training from the software weight: a :class:`PhaseMZILayer` of one N x N chip
        of the topology (a square layer, no ``tile_size``), or a :class:`TiledPhaseLayer` of
        ``tile_size`` tiles (a topology object gives its own size).  Its projection onto the topology
        is what the layer computes from then on."""
        software = self.actor.software_layer(self.index)
        weight = software.weight.detach().double().cpu().numpy()
        bias = software.bias.detach().cpu().numpy()
        out_dim, in_dim = weight.shape
        if isinstance(topology, Topology):
            if tile_size is not None and tile_size != topology.n:
                raise ValueError(f"tile_size {tile_size} differs from the topology's size {topology.n}")
            tile_size = None if topology.n == out_dim == in_dim and tile_size is None else topology.n
        elif tile_size is None and out_dim != in_dim:
            raise ValueError(
                f"{self.name} is {out_dim}x{in_dim}: one N x N chip needs a square layer; give a tile_size"
            )
        size = tile_size or out_dim
        topo = Topology.build(topology, size) if isinstance(topology, str) else topology
        layer: PhaseMZILayer | TiledPhaseLayer = (
            PhaseMZILayer.from_weight(topo, weight, bias)
            if tile_size is None
            else TiledPhaseLayer.from_weight(topo, weight, bias)
        )
        self.install(layer)
        return layer

    def remove(self) -> None:
        """Back to the software layer (the calibration and backend are kept)."""
        self.model.spiking_policy.restore_layer(self.index)
        self._changed(None)

    def _changed(self, mode: str | None) -> None:
        fast = getattr(self.model, "_fast", None)
        if fast is not None:
            fast.parameters_changed()
        self.mode = mode
        self.optimizers = []


class _Unlisted(nn.Module):
    """Computes with a module it does not register: that module's parameters stay out of
    ``parameters()`` (autograd still reaches them)."""

    def __init__(self, inner: nn.Module) -> None:
        super().__init__()
        self.__dict__["inner"] = inner

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.inner(x)


class ChipSlots:
    """``model.hardware``: the MZI slot and any other layers put on chips.

    :param model: the :class:`~sb3_photonic_snn.td3.PhotonicSNNTD3` it belongs to.
    """

    def __init__(self, model: Any) -> None:
        self.model = model
        self.mzi = ChipSlot(model, None)
        self.others: dict[int, ChipSlot] = {}

    def slot(self, layer: int | None = None) -> ChipSlot:
        """The slot of ``layer`` (None or the MZI index: the MZI slot; -1: the output layer)."""
        if layer is None:
            return self.mzi
        actor = self.model.spiking_policy.actor
        if isinstance(layer, int) and not isinstance(layer, bool) and layer < 0:
            layer += actor.n_layers
        index = actor.layer_index(layer)
        if index == actor.mzi_index:
            return self.mzi
        if index not in self.others:
            self.others[index] = ChipSlot(self.model, index)
        return self.others[index]

    def mapped(self) -> list[ChipSlot]:
        """The slots with a calibration, the MZI slot first, then by layer."""
        found = [self.mzi] if self.mzi.calibration is not None else []
        return found + [self.others[i] for i in sorted(self.others) if self.others[i].calibration is not None]

    def installed(self) -> list[ChipSlot]:
        """The slots whose layer is computed by a chip module now (static, live, phase or custom)."""
        policy = uncompiled(self.model.policy)
        if not isinstance(policy, SpikingTD3Policy):
            return []
        slots = [self.mzi] if policy.has_mzi_layer else []
        slots += [self.others[i] for i in sorted(self.others)]
        return [s for s in slots if not isinstance(s.module(), nn.Linear)]

    def rebuild(self) -> None:
        """Each static or live chip module built again from its slot's calibration (after new weights:
        the new bias)."""
        for slot in self.installed():
            if slot.mode in HARDWARE_MODES:
                slot.install(slot.build(slot.mode))

    def phase_slots(self) -> list[ChipSlot]:
        """The slots that train hardware-aware now (a phase layer installed)."""
        return [s for s in self.installed() if isinstance(s.module(), PHASE_LAYERS)]

    def phase_optimizers(self) -> list[th.optim.Optimizer]:
        """Every phase layer's own optimizers (SB3's actor optimizer does not hold their parameters)."""
        return [o for s in (self.mzi, *self.others.values()) for o in s.optimizers]

    def step_phase_layer(self) -> None:
        """Each phase layer's own Adam step, on the gradients of the actor updates since the last one
        (none without a phase layer, or without gradients)."""
        lr = self.model.actor.optimizer.param_groups[0]["lr"]  # the actor's, as its schedule has it now
        for optimizer in self.phase_optimizers():
            params = optimizer.param_groups[0]["params"]
            if any(p.grad is not None for p in params):
                for group in optimizer.param_groups:
                    group["lr"] = lr
                kernels.adam_step(optimizer)
                for p in params:
                    p.grad = None

    def forget(self) -> None:
        """No chip state on any slot (what a fresh load starts from)."""
        self.others = {}
        self.mzi.set_digital(None)
        self.mzi.optimizers = []

    def step_digital(self) -> None:
        """Every installed slot's digital side, one Adam step (after each actor update)."""
        if self.mzi.digital is None and all(s.digital is None for s in self.others.values()):
            return
        for slot in self.installed():
            slot.step_digital()

    @contextlib.contextmanager
    def digital_steps_after(self, optimizer: th.optim.Optimizer) -> Iterator[None]:
        """Within the block each ``optimizer.step()`` (SB3's actor update) is followed by
        :meth:`step_digital`."""
        handle = optimizer.register_step_post_hook(lambda *_: self.step_digital())
        try:
            yield
        finally:
            handle.remove()

    def chip_fraction(self) -> float:
        """The fraction of the actor's multiply-accumulates per inference done on chips (the layers
        with a chip module installed; :meth:`SpikingActor.layer_macs` counts them)."""
        actor = self.model.spiking_policy.actor
        macs = actor.layer_macs()
        on_chip = {s.index for s in self.installed() if not isinstance(s.module(), PHASE_LAYERS)}
        return float(sum(macs[i] for i in on_chip) / sum(macs))

    @contextlib.contextmanager
    def software_path(self, keep_phase_layer: bool = True) -> Iterator[None]:
        """Within the block every layer is computed in software; the chip modules come back after.

        A phase layer (hardware-aware training) is itself software and stays, unless
        ``keep_phase_layer=False`` (as ``save`` needs, to write the plain network)."""
        policy = self.model.spiking_policy
        kept = (nn.Linear, *PHASE_LAYERS) if keep_phase_layer else (nn.Linear,)
        swapped = {  # the actor's module and the target's (a digital side's target copy is its own)
            i: (m, policy.actor_target.layer(i))
            for i in range(policy.actor.n_layers)
            if not isinstance(m := policy.actor.layer(i), kept)
        }
        for i in swapped:
            policy.restore_layer(i)
        try:
            yield
        finally:
            for i, (module, target) in swapped.items():
                policy.set_layer(i, module, which="actor")
                policy.set_layer(i, target, which="target")

    @contextlib.contextmanager
    def phase_layer_unlisted(self) -> Iterator[None]:
        """Within the block every phase layer (each shared by actor and target) is listed by neither
        network's ``parameters()``: SB3's Polyak update then leaves it alone (on a shared parameter,
        ``t <- (1 - tau) t + tau t`` in two in-place steps shrinks it by ``tau^2``), and its own
        optimizer (:meth:`phase_optimizers`) moves it after."""
        policy = self.model.spiking_policy
        layers = {s.index: s.module() for s in self.phase_slots()}
        for index, layer in layers.items():
            policy.set_layer(index, _Unlisted(layer), which="both")
        try:
            yield
        finally:
            for index, layer in layers.items():
                policy.set_layer(index, layer, which="both")

    @contextlib.contextmanager
    def every_chip(self, mode: str) -> Iterator[None]:
        """Within the block every mapped slot holds its chip in ``mode`` (built from its calibration);
        what each held before (its software layer included) comes back after."""
        before = [(s, s.module(), s.mode) for s in self.mapped()]
        try:
            for s, _, _ in before:
                s.install(s.build(mode))
            yield
        finally:
            for s, module, mode_before in before:
                if mode_before is None:
                    s.remove()
                else:
                    s.install(module)
