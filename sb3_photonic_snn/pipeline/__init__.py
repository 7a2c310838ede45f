"""The hybrid pipeline as a library: its typed hardware configuration (:class:`HardwareConfig`), the chip
factory (:mod:`~sb3_photonic_snn.pipeline.chips`) and the stages of one run
(:mod:`~sb3_photonic_snn.pipeline.hybrid`: the split, the mapping callback, the record of the stages).

The command line (:mod:`sb3_photonic_snn.cli`) parses arguments into these objects and calls them;
nothing here imports ``cli``.  The names load on first use, so that the chip factory alone (what the
calibrate command and the chip server need) loads no RL library.
"""

from __future__ import annotations

from sb3_photonic_snn._lazy import lazy_names

_PUBLIC = {
    "MAPPINGS": "sb3_photonic_snn.pipeline.hardware_config",
    "ConfigError": "sb3_photonic_snn.pipeline.hardware_config",
    "HardwareConfig": "sb3_photonic_snn.pipeline.hardware_config",
    "chip_from_flag": "sb3_photonic_snn.pipeline.chips",
    "make_chip": "sb3_photonic_snn.pipeline.chips",
    "HybridPipelineCallback": "sb3_photonic_snn.pipeline.hybrid",
    "HybridStages": "sb3_photonic_snn.pipeline.hybrid",
    "probe_states": "sb3_photonic_snn.pipeline.hybrid",
    "split_steps": "sb3_photonic_snn.pipeline.hybrid",
}
__all__ = sorted(_PUBLIC)


__getattr__, __dir__ = lazy_names(__name__, _PUBLIC, globals())
