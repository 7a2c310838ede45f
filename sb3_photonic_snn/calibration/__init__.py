"""In-situ calibration: mapping a weight matrix onto a chip through the backend protocol only.

* :func:`spgd_calibrate` (``spgd.py``): SPGD with optional model start, coordinate sweeps and
  Gauss-Newton steps; returns a :class:`CalibrationResult` (``result.py``).
* :func:`calibrate` and :func:`calibrate_tiles` (``tiled.py``): one entry point for one chip or a
  :class:`~sb3_photonic_snn.photonics.tiles.TiledChip`, each tile mapped to its block in turn.
* :func:`calibrate_identified` (``identify.py``): a device with no known model (``init='identify'``): a
  separable model identified from measurements, its best setting, Newton steps and SPGD.
* :func:`characterize_offsets` (``characterization.py``): the chip's phase-offset table from measurements,
  fed by the attenuator steps and quarter turns of ``offset_readings.py``.
* :class:`CalibrationSettings` (``settings.py``): the settings and the defaults that depend on the start.
* :class:`Meter` and :class:`Coordinates` (``meter.py``): the measurement counter and the search space.

Nothing in this package imports RL code.
"""

from sb3_photonic_snn.calibration.characterization import ATTEMPTS, Characterization, characterize_offsets
from sb3_photonic_snn.calibration.identify import SeparableModel, calibrate_identified, identify_separable
from sb3_photonic_snn.calibration.meter import PERIOD, Coordinates, Meter, ReadingError
from sb3_photonic_snn.calibration.offset_readings import NoisyChipError
from sb3_photonic_snn.calibration.result import CalibrationFailed, CalibrationResult
from sb3_photonic_snn.calibration.settings import (
    INITS,
    OBJECTIVES,
    PROBES,
    CalibrationSettings,
    check_calibration_kwargs,
)
from sb3_photonic_snn.calibration.spgd import spgd_calibrate
from sb3_photonic_snn.calibration.tiled import calibrate, calibrate_tiles, tiled_ceiling

__all__ = [
    "ATTEMPTS",
    "INITS",
    "OBJECTIVES",
    "PERIOD",
    "PROBES",
    "CalibrationFailed",
    "CalibrationResult",
    "CalibrationSettings",
    "Characterization",
    "Coordinates",
    "Meter",
    "NoisyChipError",
    "ReadingError",
    "SeparableModel",
    "calibrate",
    "calibrate_identified",
    "calibrate_tiles",
    "characterize_offsets",
    "check_calibration_kwargs",
    "identify_separable",
    "spgd_calibrate",
    "tiled_ceiling",
]
