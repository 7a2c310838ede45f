"""The photonic chip: MZI meshes, the backend protocol, a simulated chip and an energy model.

Nothing in this package imports RL code; a lab driver replaces :class:`SimulatedChip` by implementing
:class:`PhotonicBackend`.
"""

from sb3_photonic_snn.photonics.backend import PhotonicBackend, describe_backend
from sb3_photonic_snn.photonics.backend_checker import BackendError, check_backend
from sb3_photonic_snn.photonics.chip import PRESETS, ChipConfig, PhaseLaw, SimulatedChip
from sb3_photonic_snn.photonics.clements import clements_decompose
from sb3_photonic_snn.photonics.energy import EnergySpec, estimate, tiled_estimate
from sb3_photonic_snn.photonics.mesh import TOPOLOGIES, MeshLayout, Topology
from sb3_photonic_snn.photonics.programming import (
    cosine_similarity,
    expressivity_ceiling,
    fit_gain,
    program,
)
from sb3_photonic_snn.photonics.tiles import TiledChip, TileGrid

__all__ = [
    "PRESETS",
    "TOPOLOGIES",
    "BackendError",
    "ChipConfig",
    "EnergySpec",
    "MeshLayout",
    "PhaseLaw",
    "PhotonicBackend",
    "SimulatedChip",
    "TileGrid",
    "TiledChip",
    "Topology",
    "check_backend",
    "clements_decompose",
    "cosine_similarity",
    "describe_backend",
    "estimate",
    "expressivity_ceiling",
    "fit_gain",
    "program",
    "tiled_estimate",
]
