"""The chips of the hybrid pipeline: a lab's driver or chip server named by ``hardware.backend``, or
simulated chips (one of the MZI layer's size, or tiles of 16x16 ones) for the MZI layer and for every
other layer ``hardware.layers`` puts on chips."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sb3_photonic_snn.photonics import PhotonicBackend, SimulatedChip, TiledChip
from sb3_photonic_snn.pipeline.hardware_config import ConfigError, HardwareConfig

if TYPE_CHECKING:  # the chip factory itself loads no RL library: calibrate and the chip server use it
    from sb3_photonic_snn.td3 import PhotonicSNNTD3

CA_ENV = "SB3_PHOTONIC_CHIP_CA"


def chip_from_flag(spec: str | None, **remote: Any) -> Any:
    """The backend named by a ``--backend`` flag or a yaml ``backend:`` key (``module:factory`` or
    ``grpc[s]://host:port``), or None; ``remote``: :class:`~sb3_photonic_snn.remote.RemoteChip`'s
    ``timeout_s``, ``retries``, ``lease_wait_s`` for a chip server."""
    if spec is None:
        return None
    if spec.startswith(("grpc://", "grpcs://")):
        return _remote(spec, **remote)
    from sb3_photonic_snn.photonics.backend import load_backend

    return load_backend(spec)


def _remote(spec: str, **remote: Any) -> Any:
    from sb3_photonic_snn.remote import RemoteChip

    scheme, address = spec.split("://", 1)
    ca = None
    if scheme == "grpcs":
        path = os.environ.get(CA_ENV)
        if not path or not Path(path).is_file():
            raise ConfigError(f"{spec}: TLS needs the server's CA certificate, a PEM file named by {CA_ENV}")
        ca = Path(path).read_bytes()
    return RemoteChip(address, root_certificates=ca, **remote)


def make_chip(model: PhotonicSNNTD3, hw: HardwareConfig, **remote: Any) -> PhotonicBackend:
    """The chip of the hybrid pipeline: the lab's driver named by ``hw.backend`` (``module:factory``, or a
    chip server ``grpc://``, called with ``remote``: :class:`~sb3_photonic_snn.remote.RemoteChip`'s
    ``timeout_s``, ``retries``, ``lease_wait_s``), else a simulated chip of
    ``topology``/``preset``/``chip_seed``.  Hardware-aware training, if asked, starts here, in the
    topology of that chip (a driver needs a ``topology`` for it)."""
    if not getattr(model.policy, "has_mzi_layer", False):
        raise ConfigError("--pipeline hybrid needs a spiking actor with a hidden-to-hidden layer to map")
    backend = chip_from_flag(hw.backend, **remote)
    topology = hw.topology if backend is None else getattr(backend, "topology", None)
    if hw.hardware_aware and model.hardware_mode is None:
        if topology is None:
            raise ConfigError(
                f"hardware.backend {hw.backend!r} has no topology, which hardware-aware training needs: "
                "set hardware.hardware_aware: false (and a calibration it supports, e.g. mapping: paper)"
            )
        model.enable_hardware_aware(topology, tile_size=hw.tile_size)
    out_dim, in_dim = model.policy.actor.mzi_shape
    if backend is None and hw.tile_size:
        return simulated_tiles(hw, (out_dim, in_dim))
    if backend is None:
        return SimulatedChip(topology, out_dim, hw.preset, seed=hw.chip_seed)
    if (backend.n_outputs, backend.n_inputs) != (out_dim, in_dim):
        raise ConfigError(
            f"hardware.backend {hw.backend!r} is {backend.n_outputs}x{backend.n_inputs} (out x in), "
            f"but the actor's MZI layer is {out_dim}x{in_dim}"
        )
    return backend


LAYER_SEED_STEP = 1000  # layer i other than the MZI layer: chip seeds from chip_seed + 1000 (i + 1)


def make_layer_chip(model: PhotonicSNNTD3, hw: HardwareConfig, layer: int) -> TiledChip:
    """Simulated chips for layer ``layer`` (not the MZI layer): tiles of ``tile_size``, or one chip as
    large as the layer's larger side (a 1 x 1 grid, zero-padded), seeds from
    ``chip_seed + LAYER_SEED_STEP * (layer + 1)``, of ``layers_topology`` (default: ``topology``)."""
    shape = model.spiking_policy.actor.layer_shape(layer)
    seed = hw.chip_seed + LAYER_SEED_STEP * (layer + 1)
    topology, size = layer_tiles(model, hw, layer)
    return simulated_tiles(dataclasses.replace(hw, tile_size=size, chip_seed=seed, topology=topology), shape)


def layer_tiles(model: PhotonicSNNTD3, hw: HardwareConfig, layer: int) -> tuple[str, int]:
    """The topology and tile size of layer ``layer``'s chips (not the MZI layer's): ``layers_topology``
    (default: ``topology``) and ``tile_size`` (default: one chip of the layer's larger side)."""
    shape = model.spiking_policy.actor.layer_shape(layer)
    return hw.layers_topology or hw.topology, hw.tile_size or max(shape)


def simulated_tiles(hw: HardwareConfig, shape: tuple[int, int]) -> TiledChip:
    """A layer on tiles of ``tile_size`` simulated chips: one chip per tile (seeds ``chip_seed + k``), or
    one chip reprogrammed per tile (``reprogram: true``, ``reprogram_s`` per tile)."""
    n, seed, topology, preset = hw.tile_size, hw.chip_seed, hw.topology, hw.preset
    if n is None:
        raise ValueError("simulated_tiles needs a hardware config with a tile_size")
    if hw.reprogram:
        chip = SimulatedChip(topology, n, preset, seed=seed)
        return TiledChip.reprogrammed(chip, shape, hw.reprogram_s)
    return TiledChip.of_chips(shape, lambda k: SimulatedChip(topology, n, preset, seed=seed + k), n)
