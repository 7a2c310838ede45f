"""The hybrid pipeline as a library: its typed hardware configuration (:class:`HardwareConfig`).

The command line (:mod:`sb3_photonic_snn.cli`) parses arguments into these objects and calls the
library; nothing here imports ``cli``.
"""

from sb3_photonic_snn.pipeline.hardware_config import MAPPINGS, ConfigError, HardwareConfig

__all__ = ["MAPPINGS", "ConfigError", "HardwareConfig"]
