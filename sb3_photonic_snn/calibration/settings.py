"""The settings of one calibration and the defaults that depend on how it starts.  No RL imports."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_photonic_snn.calibration.characterization import Characterization
from sb3_photonic_snn.photonics.backend import PhotonicBackend

PROBES = ("basis", "data")
INITS = ("random", "model")
OBJECTIVES = ("cosine", "nmse")
OPTIMIZERS = ("adam", "decay")


@dataclass(frozen=True)
class CalibrationSettings:
    """What :func:`~sb3_photonic_snn.calibration.spgd_calibrate` does; ``None`` means "the default for
    this start" (:meth:`resolve`).  ``init`` is 'random', 'model' or 'explicit' (voltages given)."""

    iterations: int = 1000
    delta: float | None = None
    gain: float | None = None
    probe: str = "basis"
    init: str = "random"
    objective: str = "cosine"
    sweeps: int | None = None
    sweep_points: int = 5
    newton: int | None = None
    optimizer: str = "adam"
    tol: float | None = None
    seed: int = 0

    def resolve(self, has_table: bool) -> CalibrationSettings:
        """Fill in the defaults.  A model start with an offset table is a refinement: small SPGD
        perturbation and step (0.02, 0.005; large moves of all controls at once hide the small gradient
        near the optimum) and 8 Newton steps.  A model start without a table gets 2 coordinate sweeps
        instead; every other start 0.05 and 0.05, no sweeps, no Newton steps."""
        model = self.init == "model"
        refine = model and has_table
        return dataclasses.replace(
            self,
            delta=(0.02 if refine else 0.05) if self.delta is None else self.delta,
            gain=(0.005 if refine else 0.05) if self.gain is None else self.gain,
            sweeps=(2 if model and not has_table else 0) if self.sweeps is None else self.sweeps,
            newton=(8 if refine else 0) if self.newton is None else self.newton,
        )

    def check(self) -> None:
        """ValueError for any setting out of its domain (after :meth:`resolve`)."""
        if not (_is_int(self.iterations) and self.iterations >= 1):
            raise ValueError(f"iterations must be an int >= 1, got {self.iterations!r}")
        if not self.delta > 0 or not self.gain > 0:
            raise ValueError(f"delta and gain must be > 0, got delta={self.delta}, gain={self.gain}")
        if self.probe not in PROBES:
            raise ValueError(f"unknown probe {self.probe!r}; choose one of {PROBES}")
        if self.init not in (*INITS, "explicit"):
            raise ValueError(f"unknown init {self.init!r}; choose one of {INITS} or pass voltages")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {self.objective!r}; choose one of {OBJECTIVES}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"unknown optimizer {self.optimizer!r}; choose 'adam' or 'decay'")
        if not (_is_int(self.newton) and self.newton >= 0):
            raise ValueError(f"newton must be an int >= 0, got {self.newton!r}")
        if self.newton and self.init != "model":
            raise ValueError("newton steps need init='model' (they use the chip's ideal model)")

    def loss(self, cos: float) -> float:
        """The objective SPGD minimizes: 1 - cos, or the gain-fitted NMSE 1 - cos^2 (signed)."""
        return 1.0 - cos if self.objective == "cosine" else 1.0 - cos * abs(cos)

    def record(self, units: str, characterization_measurements: int) -> dict[str, Any]:
        """The JSON-ready record kept in a :class:`CalibrationResult`."""
        record = dataclasses.asdict(self)
        return {**record, "characterization_measurements": characterization_measurements, "units": units}


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def check_offsets(offsets: Any, init: str) -> None:
    if isinstance(offsets, str) and offsets != "characterize":
        raise ValueError(f"offsets must be an array or 'characterize', got {offsets!r}")
    if isinstance(offsets, str) and init != "model":
        raise ValueError("offsets='characterize' needs init='model'")
    if isinstance(offsets, Characterization) and init == "random":
        raise ValueError("a characterization is of no use to init='random'; use init='model'")


def check_inputs(
    backend: PhotonicBackend,
    target: np.ndarray,
    probe_inputs: np.ndarray | None,
    settings: CalibrationSettings,
    init: str | np.ndarray,
) -> None:
    """The arrays against the backend's sizes (the settings' domains: :meth:`CalibrationSettings.check`)."""
    expected = (backend.n_outputs, backend.n_inputs)
    if target.shape != expected:
        raise ValueError(f"target has shape {target.shape}, but the backend computes {expected} (out, in)")
    if not np.all(np.isfinite(target)):
        raise ValueError("target has non-finite entries")
    if not np.any(target):
        raise ValueError("target is all zeros: nothing to map")
    if settings.probe == "data":
        if probe_inputs is None:
            raise ValueError("probe='data' needs probe_inputs, the layer's real inputs (k, n_inputs)")
        x = np.asarray(probe_inputs, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != backend.n_inputs or not np.all(np.isfinite(x)):
            raise ValueError(f"probe_inputs must be a finite (k, {backend.n_inputs}) array, got {x.shape}")
    if not isinstance(init, str) and np.asarray(init).shape != (backend.n_controls,):
        raise ValueError(f"explicit init needs {backend.n_controls} voltages, got {np.asarray(init).shape}")
