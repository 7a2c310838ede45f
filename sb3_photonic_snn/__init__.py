"""Stable-Baselines3 extension for photonic spiking reinforcement learning.

The public names load on first use, so that ``import sb3_photonic_snn.photonics`` or
``sb3_photonic_snn.calibration`` (what a lab driver needs) does not import any RL library.
"""

from __future__ import annotations

from sb3_photonic_snn._lazy import lazy_names

_PUBLIC = {
    "ChipSlot": "sb3_photonic_snn.chip_slots",
    "ChipSlots": "sb3_photonic_snn.chip_slots",
    "LIF": "sb3_photonic_snn.snn",
    "LIFConfig": "sb3_photonic_snn.snn",
    "PhotonicSNNTD3": "sb3_photonic_snn.td3",
    "SpikingActor": "sb3_photonic_snn.policies",
    "SpaceError": "sb3_photonic_snn.policies",
    "SpikingMlpPolicy": "sb3_photonic_snn.policies",
    "SpikingMultiInputPolicy": "sb3_photonic_snn.policies",
    "SpikingSettings": "sb3_photonic_snn.spiking_settings",
    "SpikingTD3Policy": "sb3_photonic_snn.policies",
}
__all__ = sorted(_PUBLIC)
__version__ = "0.1.0"


__getattr__, __dir__ = lazy_names(__name__, _PUBLIC, globals())
