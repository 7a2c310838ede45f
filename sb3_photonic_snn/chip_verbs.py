"""The chip verbs of :class:`~sb3_photonic_snn.td3.PhotonicSNNTD3`: the names users, callbacks, saved
scripts and the docs call (``model.map_to_chip(...)``, ``model.install_hardware(...)`` ...), each a thin
delegate to a slot of ``model.hardware`` (:mod:`sb3_photonic_snn.chip_slots`), which holds the logic.

A mixin, so the algorithm class stays SB3's TD3 plus its training and saving hooks.
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np
from torch import nn

from sb3_photonic_snn.calibration import CalibrationResult
from sb3_photonic_snn.chip_slots import ChipSlots
from sb3_photonic_snn.mzi_layers import PhaseMZILayer, TiledPhaseLayer
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.policies import SpikingTD3Policy, uncompiled


class ChipVerbs:
    """The chip verbs of a model with ``hardware`` (:class:`ChipSlots`) and an SB3 ``policy``."""

    hardware: ChipSlots
    policy: Any

    @property
    def spiking_policy(self) -> SpikingTD3Policy:
        """The spiking policy (uncompiled); a ValueError for any other policy."""
        policy = uncompiled(self.policy)
        if not isinstance(policy, SpikingTD3Policy):
            raise ValueError("hardware features need the spiking policy ('SpikingMlpPolicy')")
        return policy

    def map_to_chip(
        self,
        backend: PhotonicBackend,
        install: str | None = None,
        probe_states: int = 256,
        min_cosine: float | None = None,
        layer: int | None = None,
        **settings: Any,
    ) -> CalibrationResult:
        """Calibrate ``backend`` to a layer of the actor and keep the result and the backend on its
        slot (:meth:`ChipSlot.map <sb3_photonic_snn.chip_slots.ChipSlot.map>`); a failed calibration
        raises :class:`~sb3_photonic_snn.calibration.CalibrationFailed` and changes nothing.

        :param backend: the chip: any ``PhotonicBackend``, a ``TiledChip`` or a ``RemoteChip``.
        :param install: ``'static'`` or ``'live'`` puts the chip in the slot after mapping; None: not.
        :param probe_states: replay-buffer states whose layer inputs ``probe='data'`` sends.
        :param min_cosine: refuse a result whose cosine is not above this (None: no floor).
        :param layer: None (the MZI layer, L2 by default), or 0 (L1) up to the output layer (-1).
        :param settings: :func:`~sb3_photonic_snn.calibration.calibrate`'s settings.
        :return: the calibration result (for the MZI layer also kept as ``model.calibration``).
        """
        if layer is None and not self.spiking_policy.has_mzi_layer:
            raise ValueError("the actor has no hidden-to-hidden layer: there is nothing to map")
        slot = self.hardware.slot(layer)
        return slot.map(backend, install, probe_states, min_cosine, **settings)

    def mzi_layer_inputs(self, observations: np.ndarray) -> np.ndarray:
        """The spike vectors the MZI layer receives for these observations (all T steps stacked).

        :param observations: a batch of observations, shape (batch, obs_dim).
        """
        return self.hardware.mzi.inputs(observations)

    def install_hardware(self, module: nn.Module, layer: int | None = None) -> None:
        """A hardware module (static, live or phase) in a layer's slot.

        :param module: the module, e.g. from :meth:`hardware_layer`.
        :param layer: None (the MZI layer) or a layer index (-1: the output layer).
        """
        self.hardware.slot(layer).install(module)

    def remove_hardware(self, layer: int | None = None) -> None:
        """Back to the software layer (the calibration and backend are kept).

        :param layer: None (the MZI layer) or a layer index (-1: the output layer).
        """
        self.hardware.slot(layer).remove()

    def software_path(self, keep_phase_layer: bool = True) -> contextlib.AbstractContextManager[None]:
        """Every layer in software within the block (:meth:`ChipSlots.software_path`).

        :param keep_phase_layer: leave a phase layer in place (it is the trained layer, not a chip).
        """
        return self.hardware.software_path(keep_phase_layer)

    def hardware_layer(self, mode: str, layer: int | None = None) -> nn.Module:
        """A static or live module from a slot's calibration.

        :param mode: ``'static'`` (the hardware-equivalent matrix) or ``'live'`` (every forward on the chip).
        :param layer: None (the MZI layer) or a layer index (-1: the output layer).
        """
        return self.hardware.slot(layer).build(mode)

    def enable_hardware_aware(
        self, topology: Topology | str, layer: int | None = None, tile_size: int | None = None
    ) -> PhaseMZILayer | TiledPhaseLayer:
        """Train a layer in the topology's phase parametrization from now on (beyond the paper): its
        weight is then always one the chip (or each tile) can realize, so mapping it loses only what the
        real chip adds.

        :param topology: ``'paper'`` or ``'svd'`` (or a :class:`Topology`: one chip, or one tile).
        :param layer: None (the MZI layer) or a layer index (-1: the output layer).
        :param tile_size: train the layer as tiles of this N x N size (a layer of any shape); None: one
            chip of the layer's size (a square layer).
        """
        return self.hardware.slot(layer).enable_phases(topology, tile_size)

    def mzi_target_weight(self) -> np.ndarray:
        """The matrix the MZI layer's chip should realize (:meth:`ChipSlot.target_weight`)."""
        return self.hardware.mzi.target_weight()

    def mzi_target_bias(self) -> np.ndarray:
        """The bias that goes with :meth:`mzi_target_weight`."""
        return self.hardware.mzi.target_bias()
