"""Modules that put the MZI layer on the chip: frozen (static), through the chip (live), or
parametrized by the chip's phases (hardware-aware training).

Each maps ``(batch, in) -> (batch, out)`` as the MZI-layer hook requires.  This module bridges torch
and the chip; it imports no SB3.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th
from torch import nn

from sb3_photonic_snn.calibration import characterize_offsets
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.counts import is_count
from sb3_photonic_snn.photonics.heater_power import cheapest_phases
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.photonics.programming import program
from sb3_photonic_snn.photonics.tiles import TileGrid

# the modes a chip module puts the MZI slot in (the modes of the chip itself); a phase layer
# (hardware-aware training) is "phase", and any other module "custom"
HARDWARE_MODES = ("static", "live")


class StaticMZILayer(nn.Module):
    """The hardware-equivalent matrix measured after calibration (the mean of its final readings), frozen,
    plus the software bias.

    With ``read_noise`` (the chip's measured std of one reading, per output), forwards in training mode
    add that noise, so that fine-tuning sees what the live chip does to the layer's output; in eval mode
    (rollouts, evaluation, the software twin) the layer is exact.

    With ``output_gain`` (a :class:`DigitalSide`'s parameters, trained), the layer computes
    ``output_gain * (x W_eq^T) + bias``: the chip's reading, then the electronics' per-output
    multiply-add."""

    mode = "static"

    def __init__(
        self,
        equivalent: np.ndarray | th.Tensor,
        bias: np.ndarray | th.Tensor,
        read_noise: np.ndarray | list[float] | None = None,
        output_gain: nn.Parameter | None = None,
    ) -> None:
        super().__init__()
        self.register_buffer("equivalent", th.as_tensor(np.asarray(equivalent), dtype=th.float32).clone())
        _set_bias_and_gain(self, bias, output_gain)
        noise = None if read_noise is None else th.as_tensor(np.asarray(read_noise), dtype=th.float32)
        self.register_buffer("read_noise", noise if noise is not None and bool((noise > 0).any()) else None)

    def forward(self, x: th.Tensor) -> th.Tensor:
        if self.output_gain is None:
            y = th.addmm(self.bias, x, self.equivalent.T)
            if self.training and self.read_noise is not None:
                y = y + th.randn_like(y) * self.read_noise
            return y
        reading = x @ self.equivalent.T
        if self.training and self.read_noise is not None:
            reading = reading + th.randn_like(reading) * self.read_noise
        return th.addcmul(self.bias, reading, self.output_gain)

    def retarget(self, side: DigitalSide) -> StaticMZILayer:
        """The same chip layer with another digital side (the target actor's)."""
        return StaticMZILayer(self.equivalent, side.bias, self.read_noise, side.gain)


class DigitalSide(nn.Module):
    """The electronics after a chip layer: a per-output gain and bias, ``y = gain * reading + bias``,
    trained while the chip's matrix stays fixed (``model.chip_digital``).  A chip slot keeps one for the
    actor and one for the target actor, so that SB3's Polyak update averages it like any parameter.

    :param gain: the per-output gains (out,), 1 at the start.
    :param bias: the bias (out,), the software layer's at the start.
    """

    def __init__(self, gain: np.ndarray | th.Tensor, bias: np.ndarray | th.Tensor) -> None:
        super().__init__()
        self.gain = nn.Parameter(th.as_tensor(np.asarray(gain), dtype=th.float32).clone())
        self.bias = nn.Parameter(th.as_tensor(np.asarray(bias), dtype=th.float32).clone())

    @staticmethod
    def start(bias: np.ndarray) -> DigitalSide:
        """Gains of 1 and ``bias``: the layer as mapped."""
        return DigitalSide(np.ones(len(bias), dtype=np.float32), bias)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(gain, bias)`` as arrays (for the saved chip state)."""
        return self.gain.detach().cpu().numpy().copy(), self.bias.detach().cpu().numpy().copy()


def _set_bias_and_gain(module: nn.Module, bias: np.ndarray | th.Tensor, gain: nn.Parameter | None) -> None:
    """A chip module's bias: a frozen copy (a buffer), or with ``gain`` the digital side's trained
    parameters themselves (shared, not copied)."""
    if gain is None:
        module.register_buffer("bias", th.as_tensor(np.asarray(bias), dtype=th.float32).clone())
        module.output_gain = None
        return
    if not isinstance(bias, nn.Parameter) or not isinstance(gain, nn.Parameter):
        raise TypeError("a trained digital side takes its gain and bias as parameters (a DigitalSide's)")
    module.bias, module.output_gain = bias, gain


class LiveMZILayer(nn.Module):
    """Every forward goes through ``backend.measure``: read noise, drift and quantization included.

    The chip is not differentiable, so the backward pass uses the static equivalent matrix
    (a straight-through estimate): forward = chip reading, gradient = that of ``x @ W_eq^T``.

    :param backend: the chip, programmed with the calibration's voltages.
    :param gain: the calibration's gain (chip readings to the layer's units).
    :param equivalent: the hardware-equivalent matrix (out, in), for the backward pass.
    :param bias: the software bias, added to the reading (a :class:`DigitalSide`'s, with ``output_gain``).
    :param reads: readouts averaged into each forward's reading: the read noise falls as 1/sqrt(reads),
        and the chip's time and energy per forward grow ``reads`` times.
    :param output_gain: a :class:`DigitalSide`'s per-output gain, applied to the reading (trained), or None.
    """

    mode = "live"

    def __init__(
        self,
        backend: PhotonicBackend,
        gain: float,
        equivalent: np.ndarray,
        bias: np.ndarray,
        reads: int = 1,
        output_gain: nn.Parameter | None = None,
    ) -> None:
        super().__init__()
        if not is_count(reads):
            raise ValueError(f"reads must be an int >= 1, got {reads!r}")
        self.backend = backend
        self.gain = float(gain)
        self.reads = int(reads)
        self.register_buffer("equivalent", th.as_tensor(np.asarray(equivalent), dtype=th.float32).clone())
        _set_bias_and_gain(self, bias, output_gain)
        self.calls = 0

    def forward(self, x: th.Tensor) -> th.Tensor:
        inputs = x.detach().cpu().double().numpy()
        reading = np.mean([self.backend.measure(inputs) for _ in range(self.reads)], axis=0)
        self.calls += 1
        chip = th.as_tensor(np.asarray(reading) * self.gain, dtype=x.dtype, device=x.device)
        linear = x @ self.equivalent.T
        reading = linear + (chip - linear).detach()
        return (
            reading + self.bias
            if self.output_gain is None
            else th.addcmul(self.bias, reading, self.output_gain)
        )

    def retarget(self, side: DigitalSide) -> LiveMZILayer:
        """The same chip layer with another digital side (the target actor's)."""
        return LiveMZILayer(self.backend, self.gain, self.equivalent, side.bias, self.reads, side.gain)


class PhaseMZILayer(nn.Module):
    """Weight = ``g * ideal_matrix(phases)``: training moves the chip's phases, so the layer always
    stays representable on the topology and mapping it loses only what the real chip adds."""

    mode = "phase"

    def __init__(self, topology: Topology, phases: np.ndarray, gain: float, bias: np.ndarray) -> None:
        super().__init__()
        self.topology = topology
        self.phases = nn.Parameter(th.as_tensor(np.asarray(phases), dtype=th.float64).clone())
        self.log_gain = nn.Parameter(th.tensor(math.log(max(float(gain), 1e-12)), dtype=th.float64))
        self.bias = nn.Parameter(th.as_tensor(np.asarray(bias), dtype=th.float32).clone())

    @staticmethod
    def from_weight(topology: Topology, weight: np.ndarray, bias: np.ndarray) -> PhaseMZILayer:
        prog = program(np.asarray(weight, dtype=np.float64), topology)
        return PhaseMZILayer(topology, prog.phases, prog.gain, bias)

    def weight(self) -> th.Tensor:
        return (self.log_gain.exp() * self.topology.ideal_matrix(self.phases)).to(th.float32)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.addmm(self.bias, x, self.weight().T)


class TiledPhaseLayer(nn.Module):
    """Hardware-aware training of a layer of any shape on N x N tiles: tile ``k``'s block is
    ``g_k * ideal_matrix(phases_k)`` (its own gain, as each tile of a
    :class:`~sb3_photonic_snn.photonics.TiledChip` has its digital scale), and the layer's weight is the
    blocks assembled (:class:`~sb3_photonic_snn.photonics.tiles.TileGrid`).  An edge tile's padding is
    cut off, so training leaves it free, as the tiled calibration does.

    :param topology: one tile's topology (N x N).
    :param shape: the layer's ``(out, in)``.
    :param phases: ``(n_tiles, n_controls)``, row-major over the grid.
    :param log_gains: ``(n_tiles,)``, each tile's log gain.
    :param bias: the layer's bias ``(out,)``.
    """

    mode = "phase"

    def __init__(
        self,
        topology: Topology,
        shape: tuple[int, int],
        phases: np.ndarray,
        log_gains: np.ndarray,
        bias: np.ndarray,
    ) -> None:
        super().__init__()
        self.topology, self.layout = topology, TileGrid(shape, topology.n)
        tiles = self.layout.n_tiles
        phases, log_gains = np.asarray(phases, dtype=np.float64), np.asarray(log_gains, dtype=np.float64)
        if phases.shape != (tiles, topology.n_controls) or log_gains.shape != (tiles,):
            raise ValueError(
                f"a {shape[0]}x{shape[1]} layer on {topology.n}x{topology.n} tiles needs phases of shape "
                f"{(tiles, topology.n_controls)} and {tiles} log gains, "
                f"got {phases.shape} and {log_gains.shape}"
            )
        self.phases = nn.Parameter(th.as_tensor(phases).clone())
        self.log_gain = nn.Parameter(th.as_tensor(log_gains).clone())
        self.bias = nn.Parameter(th.as_tensor(np.asarray(bias), dtype=th.float32).clone())

    @staticmethod
    def from_weight(topology: Topology, weight: np.ndarray, bias: np.ndarray) -> TiledPhaseLayer:
        """Each tile's ideal phases and gain for its block of ``weight`` (an edge tile fitted on its used
        part alone; an all-zero block keeps zero phases and a gain near 0)."""
        weight = np.asarray(weight, dtype=np.float64)
        layout = TileGrid(weight.shape, topology.n)
        phases, log_gains = np.zeros((layout.n_tiles, topology.n_controls)), np.full(layout.n_tiles, -30.0)
        for k in range(layout.n_tiles):
            block, used = layout.block(weight, k), layout.used_mask(k)
            if not np.any(block):
                continue
            masked = {"mask": used} if topology.name == "paper" and not used.all() else {}
            fit = program(block, topology, **masked)
            phases[k], log_gains[k] = fit.phases, math.log(max(fit.gain, 1e-12))
        return TiledPhaseLayer(topology, weight.shape, phases, log_gains, bias)

    def blocks(self) -> th.Tensor:
        """Every tile's matrix, ``(n_tiles, N, N)``, float64."""
        ideal = th.stack([self.topology.ideal_matrix(p) for p in self.phases])
        return self.log_gain.exp()[:, None, None] * ideal

    def weight(self) -> th.Tensor:
        return self.layout.assemble(self.blocks()).to(th.float32)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.addmm(self.bias, x, self.weight().T)


# the modules of hardware-aware training: a layer trained in its chip's phases
PHASE_LAYERS = (PhaseMZILayer, TiledPhaseLayer)


def starts_from_phases(layer: nn.Module | None, backend: PhotonicBackend) -> bool:
    """Whether a mapping of ``layer`` onto ``backend`` programs trained phases (see :func:`phase_start`):
    a phase layer, and a backend whose phase law turns phases into voltages."""
    return isinstance(layer, PhaseMZILayer) and getattr(backend, "phase_law", None) is not None


def phase_start(layer: nn.Module | None, backend: PhotonicBackend, settings: dict) -> dict:
    """Calibration settings that start from a phase layer's trained phases: after hardware-aware
    training, mapping is programming those phases (with the chip's offset table, if one is given or
    ``offsets='characterize'`` measures one), then refining in situ.  Other layers, backends without a
    phase law, or settings that name their own ``init`` come back unchanged."""
    if "init" in settings or not starts_from_phases(layer, backend):
        return settings
    law = backend.phase_law
    settings = dict(settings)
    phases = layer.phases.detach().cpu().numpy()
    if isinstance(settings.get("offsets"), str) and settings["offsets"] == "characterize":
        # measured here, counted in the result
        settings["offsets"] = characterize_offsets(backend, seed=int(settings.get("seed", 0)))
    given = settings.get("offsets")  # kept: the calibration's model steps use the same table
    table = 0.0 if given is None else getattr(given, "offsets", given)
    topology = getattr(backend, "topology", None)
    if isinstance(topology, Topology) and topology.n_controls == phases.size:  # the least heater power
        phases = cheapest_phases(topology, phases, table, law)
    settings["init"] = law.voltage_for(phases, table)
    return settings
