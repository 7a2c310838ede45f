"""The settings of one calibration and the defaults that depend on how it starts.  No RL imports."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_photonic_snn.calibration.characterization import Characterization
from sb3_photonic_snn.calibration.meter import auto_probe
from sb3_photonic_snn.calibration.offset_readings import MIN_READ_SNR, resolve_turns
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.counts import is_count

PROBES = ("auto", "basis", "hadamard", "data")
# the inputs the equivalent matrix is read with: Hadamard ones, or the calibration's own probe
EQUIVALENT_PROBES = ("hadamard", "probe")
INITS = ("random", "model", "identify")  # identify: calibrate()'s, for a device with no known model
OBJECTIVES = ("cosine", "nmse")
OPTIMIZERS = ("adam", "decay")


@dataclass(frozen=True)
class CalibrationSettings:
    """What :func:`~sb3_photonic_snn.calibration.spgd_calibrate` does; ``None`` means "the default for
    this start" (:meth:`resolve`).  ``init`` is 'random', 'model' or 'explicit' (voltages given).
    The meanings are those of :func:`~sb3_photonic_snn.calibration.spgd_calibrate`'s arguments.

    :param iterations: SPGD iterations at most.
    :param delta: the perturbation.
    :param gain: the step size.
    :param probe: ``"auto"``, ``"basis"``, ``"hadamard"`` or ``"data"``.
    :param init: the start.
    :param objective: ``"cosine"`` or ``"nmse"``.
    :param sweeps: coordinate sweeps before SPGD.
    :param sweep_points: settings per control in a sweep (>= 5).
    :param newton: model Gauss-Newton steps.
    :param optimizer: ``"adam"`` or ``"decay"``.
    :param tol: stop when the loss falls below it.
    :param seed: the calibration's seed.
    :param reads: readings averaged into the equivalent matrix.
    :param plateau: the plateau stop's window in iterations (None: off).
    :param plateau_tol: the smallest gain of the window mean that is not a plateau.
    :param flag_below: the fraction of the ceiling (or the start) under which a result is flagged.
    :param newton_reads: readings averaged into each Newton step's reading (default by size).
    :param turn_inputs: inputs that read each MZI's quarter turn in the characterization (default by
        topology and probe: :func:`~sb3_photonic_snn.calibration.characterize_offsets`).
    :param characterize_reads: readouts averaged into each of the characterization's readings.
    :param min_read_snr: the characterization's refusal: one reading's signal-to-noise ratio (times
        ``sqrt(characterize_reads)``) under which it refuses the chip (0: never).
    :param turns: how the characterization turns the mesh: ``"column"``, ``"each"`` or ``"auto"``
        (:func:`~sb3_photonic_snn.calibration.characterize_offsets`).
    :param equivalent_probe: the inputs of the final readings the equivalent matrix comes from:
        ``"hadamard"`` (every input lit: N times less noise variance than the unit inputs; the inputs
        must be signed) or ``"probe"`` (the calibration's own probe).
    """

    iterations: int = 1000
    delta: float | None = None
    gain: float | None = None
    probe: str = "auto"
    init: str = "random"
    objective: str = "cosine"
    sweeps: int | None = None
    sweep_points: int = 5
    newton: int | None = None
    optimizer: str = "adam"
    tol: float | None = None
    seed: int = 0
    reads: int = 16  # readings of the final setting averaged into the equivalent matrix
    # SPGD stops when the mean cosine of its last `plateau` iterations is not above the mean of the
    # `plateau` before by `plateau_tol` (None: run all iterations)
    plateau: int | None = None
    plateau_tol: float = 1e-4
    # a result under this fraction of its reference (the topology's ceiling when known, else the start)
    # is flagged: result.warning, and a UserWarning
    flag_below: float = 0.9
    newton_reads: int | None = None
    turn_inputs: int | None = None
    characterize_reads: int = 1
    turns: str = "auto"
    min_read_snr: float = MIN_READ_SNR
    equivalent_probe: str = "hadamard"

    def resolve(self, has_table: bool, size: int = 16) -> CalibrationSettings:
        """Fill in the defaults.  A start programmed with an offset table (``init='model'``, or explicit
        voltages derived from one, as a phase layer's trained phases) is a refinement: small SPGD
        perturbation and step (0.02, 0.005; large moves of all controls at once hide the small gradient
        near the optimum) and 8 Newton steps.  A model start without a table gets 2 coordinate sweeps
        instead; every other start 0.05 and 0.05, no sweeps, no Newton steps.  A refinement stops SPGD on
        a plateau of 20 iterations (the Newton steps leave it nothing to add at N = 16); other starts run
        all their iterations (the paper's procedure).  ``probe='auto'`` is ``'hadamard'`` past 16
        inputs (``size``, the target's inputs), else ``'basis'``.  A Newton step's readings average
        ``(size / 16)^2`` readings with the unit inputs, ``size / 16`` with Hadamard ones (at least one):
        a reading's noise is a fixed fraction of the full scale, which grows as sqrt(N) while an entry
        shrinks as 1/sqrt(N), so this keeps a step's noise near that of one reading at N = 16 (Hadamard
        inputs read the matrix with N times less noise variance; measured at N = 64, 4 readings reach
        0.997 of the ceiling, as 16 do)."""
        probe = auto_probe(self.probe, size)
        power = 1 if probe == "hadamard" else 2
        reads = max(1, round(size / 16) ** power) if self.newton_reads is None else self.newton_reads
        model = self.init == "model"
        refine = self.init in ("model", "explicit") and has_table  # a start programmed with the table
        return dataclasses.replace(
            self,
            delta=(0.02 if refine else 0.05) if self.delta is None else self.delta,
            gain=(0.005 if refine else 0.05) if self.gain is None else self.gain,
            sweeps=(2 if model and not has_table else 0) if self.sweeps is None else self.sweeps,
            newton=(8 if refine else 0) if self.newton is None else self.newton,
            plateau=(20 if refine else None) if self.plateau is None else self.plateau,
            newton_reads=reads,
            probe=probe,
        )

    def check(self) -> None:
        """ValueError for any setting out of its domain (after :meth:`resolve`)."""
        if not is_count(self.iterations):
            raise ValueError(f"iterations must be an int >= 1, got {self.iterations!r}")
        if not (_positive(self.delta) and _positive(self.gain)):
            raise ValueError(
                f"delta and gain must be finite and > 0, got delta={self.delta}, gain={self.gain}"
            )
        if not (_is_int(self.sweeps) and self.sweeps >= 0):
            raise ValueError(f"sweeps must be an int >= 0, got {self.sweeps!r}")
        if not (_is_int(self.sweep_points) and self.sweep_points >= 5):
            raise ValueError(f"sweep_points must be an int >= 5 (two harmonics), got {self.sweep_points!r}")
        if self.tol is not None and not _positive(self.tol):
            raise ValueError(f"tol must be None or a finite number > 0, got {self.tol!r}")
        if not _is_int(self.seed):
            raise ValueError(f"seed must be an int, got {self.seed!r}")
        if not is_count(self.reads):
            raise ValueError(f"reads must be an int >= 1, got {self.reads!r}")
        if not is_count(self.newton_reads):
            raise ValueError(f"newton_reads must be an int >= 1, got {self.newton_reads!r}")
        if not is_count(self.characterize_reads):
            raise ValueError(f"characterize_reads must be an int >= 1, got {self.characterize_reads!r}")
        if self.turn_inputs is not None and not (_is_int(self.turn_inputs) and self.turn_inputs >= 2):
            raise ValueError(f"turn_inputs must be None or an int >= 2, got {self.turn_inputs!r}")
        resolve_turns(self.turns, self.turn_inputs)
        if not (_is_number(self.min_read_snr) and 0 <= self.min_read_snr < math.inf):
            raise ValueError(f"min_read_snr must be a finite number >= 0, got {self.min_read_snr!r}")
        if self.plateau is not None and not is_count(self.plateau):
            raise ValueError(f"plateau must be None or an int >= 1 (iterations), got {self.plateau!r}")
        if not (_is_number(self.plateau_tol) and 0 <= self.plateau_tol < math.inf):
            raise ValueError(f"plateau_tol must be a finite number >= 0, got {self.plateau_tol!r}")
        if not (_is_number(self.flag_below) and 0 <= self.flag_below <= 1):
            raise ValueError(f"flag_below must be a number in [0, 1], got {self.flag_below!r}")
        if self.probe not in PROBES:
            raise ValueError(f"unknown probe {self.probe!r}; choose one of {PROBES}")
        if self.equivalent_probe not in EQUIVALENT_PROBES:
            raise ValueError(
                f"unknown equivalent_probe {self.equivalent_probe!r}; choose one of {EQUIVALENT_PROBES}"
            )
        if self.init not in (*INITS, "explicit"):
            raise ValueError(f"unknown init {self.init!r}; choose one of {INITS} or pass voltages")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {self.objective!r}; choose one of {OBJECTIVES}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"unknown optimizer {self.optimizer!r}; choose 'adam' or 'decay'")
        if not (_is_int(self.newton) and self.newton >= 0):
            raise ValueError(f"newton must be an int >= 0, got {self.newton!r}")
        if self.newton and self.init not in ("model", "explicit", "identify"):
            raise ValueError("newton steps need a programmed start: init='model' or explicit voltages")

    def loss(self, cos: float) -> float:
        """The objective SPGD minimizes: 1 - cos, or the gain-fitted NMSE 1 - cos^2 (signed)."""
        return 1.0 - cos if self.objective == "cosine" else 1.0 - cos * abs(cos)

    def record(self, units: str, characterization_measurements: int) -> dict[str, Any]:
        """The JSON-ready record kept in a :class:`CalibrationResult`."""
        record = dataclasses.asdict(self)
        return {**record, "characterization_measurements": characterization_measurements, "units": units}


def plateaued(history: list[float], window: int | None, tol: float) -> bool:
    """Whether the mean of the last ``window`` values of ``history`` is not above the mean of the
    ``window`` values before them by more than ``tol`` (False while fewer than ``2 * window``)."""
    if window is None or len(history) < 2 * window:
        return False
    last = float(np.mean(history[-window:]))
    before = float(np.mean(history[-2 * window : -window]))
    return last - before <= tol


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float | np.number) and not isinstance(value, bool)


def _positive(value: Any) -> bool:
    return _is_number(value) and 0 < value < math.inf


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


MAPPING_KEYS = ("min_cosine", "probe_states")  # taken by map_to_chip, not by spgd_calibrate


def check_calibration_kwargs(kwargs: dict[str, Any], phase_start: bool = False) -> None:
    """ValueError for a key that neither ``spgd_calibrate`` nor ``map_to_chip`` takes, or for a value
    out of its domain, before any measurement.  ``phase_start``: the model will start from a phase
    layer's trained phases (so no ``init`` is needed for an offset table).

    :param kwargs: the settings to check.
    :param phase_start: whether the model will start from a phase layer's phases.
    """
    fields = {f.name for f in dataclasses.fields(CalibrationSettings)}
    allowed = (
        fields
        | {"offsets", "probe_inputs", "phase_law", "topology", "levels", "refine", "budget"}
        | set(MAPPING_KEYS)
    )
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ValueError(f"unknown calibration setting(s) {unknown}; known: {sorted(allowed)}")
    given = {k: v for k, v in kwargs.items() if k in fields}
    if not isinstance(given.get("init", "random"), str) or (phase_start and "init" not in given):
        given["init"] = "explicit"
    offsets = kwargs.get("offsets")
    settings = CalibrationSettings(**given).resolve(has_table=offsets is not None)
    if not (phase_start and isinstance(offsets, str) and offsets == "characterize"):
        check_offsets(offsets, settings.init)
    settings.check()
    min_cosine = kwargs.get("min_cosine")
    if min_cosine is not None and not (_is_number(min_cosine) and -1 <= min_cosine < 1):
        raise ValueError(f"min_cosine must be None or a number in [-1, 1), got {min_cosine!r}")
    probe_states = kwargs.get("probe_states", 256)
    if not is_count(probe_states):
        raise ValueError(f"probe_states must be an int >= 1, got {probe_states!r}")
