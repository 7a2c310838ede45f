"""How calibration sees a chip: a measurement counter over the backend protocol, and the coordinates
(drive phases or volts) that the searches move in.

One measurement is one input vector sent through the chip and read out; every access to the chip in
calibration and characterization goes through :class:`Meter`, so the count in a result is complete.
No RL imports.
"""

from __future__ import annotations

import math

import numpy as np

from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.chip import PhaseLaw
from sb3_photonic_snn.photonics.programming import cosine_similarity

PERIOD = 4 * math.pi  # one full turn of an MZI's rotation angle theta/2


class ReadingError(ValueError):
    """The chip answered a measurement with readings that cannot be used."""


class Meter:
    """Programs voltages and reads the chip's answer to a fixed set of inputs (the unit vectors by
    default), counting measurements; with a ``target`` it also scores the reading against it.

    :param backend: the chip.
    :param target: the matrix readings are scored against (None: no scoring).
    :param inputs: the probe inputs (k, n_inputs); None: the unit vectors.
    """

    def __init__(
        self, backend: PhotonicBackend, target: np.ndarray | None = None, inputs: np.ndarray | None = None
    ) -> None:
        self.backend = backend
        self.basis = inputs is None
        self.inputs = np.eye(backend.n_inputs) if inputs is None else inputs
        self.reference = None if target is None else self.inputs @ target.T  # outputs, up to the gain
        self.count = 0

    def readout(self, voltages: np.ndarray, inputs: np.ndarray | None = None) -> np.ndarray:
        """The readings ``(k, n_outputs)`` for the probe inputs (or ``inputs``, e.g. a subset of them) at
        these voltages, counted; :class:`ReadingError` when the backend answers with the wrong shape or
        with non-finite values."""
        inputs = self.inputs if inputs is None else inputs
        self.backend.set_voltages(voltages)
        y = np.asarray(self.backend.measure(inputs), dtype=np.float64)
        self.count += inputs.shape[0]
        expected = (inputs.shape[0], self.backend.n_outputs)
        if y.shape != expected:
            raise ReadingError(f"the backend returned readings of shape {y.shape}, expected {expected}")
        if not np.all(np.isfinite(y)):
            bad = int(np.sum(~np.isfinite(y)))
            raise ReadingError(f"the backend returned non-finite readings ({bad} of {y.size} values)")
        return y

    def cosine(self, voltages: np.ndarray) -> tuple[float, np.ndarray]:
        """Cosine similarity of the readout to the target's, and the readout."""
        y = self.readout(voltages)
        return cosine_similarity(y, self.reference), y

    def repeated(
        self, voltages: np.ndarray, reads: int, inputs: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The mean of ``reads`` readouts (of the probe, or of ``inputs``), and the std of one reading of
        each output (pooled over the inputs; None for a single read)."""
        ys = np.stack([self.readout(voltages, inputs) for _ in range(reads)])
        spread = np.sqrt(ys.var(axis=0, ddof=1).mean(axis=0)) if reads > 1 else None
        return ys.mean(axis=0), spread

    def matrix(self, voltages: np.ndarray) -> np.ndarray:
        """The measured matrix (out, in) at these voltages."""
        return self.as_matrix(self.readout(voltages))

    def as_matrix(self, y: np.ndarray, inputs: np.ndarray | None = None) -> np.ndarray:
        """The measured matrix (out, in) from the readings ``y`` of the probe (or of ``inputs``):
        straight from the unit inputs, by least squares from any others."""
        if inputs is None and self.basis:
            return y.T.copy()
        return np.linalg.lstsq(self.inputs if inputs is None else inputs, y, rcond=None)[0].T


def read_snr(y: np.ndarray | None, spread: np.ndarray | None) -> float | None:
    """One reading's signal-to-noise ratio: the rms of the averaged readings over the rms of one
    reading's noise (None without repeated readings).

    :param y: the averaged readings (inputs, outputs).
    :param spread: the std of one reading of each output (:meth:`Meter.repeated`).
    """
    if y is None or spread is None or not np.any(spread > 0):
        return None
    return float(np.sqrt(np.mean(y**2)) / np.sqrt(np.mean(spread**2)))


def hadamard_inputs(n: int) -> np.ndarray:
    """``2^ceil(log2 n)`` input vectors of +-1, the first ``n`` columns of a Sylvester Hadamard matrix.

    Every input carries light at once, so each reading is about sqrt(N) times stronger than a unit
    input's against the same full-scale read noise, and the columns are orthogonal: the matrix comes
    out of the readings exactly, with N times less noise variance than from the unit inputs."""
    size = 1
    rows = np.ones((1, 1))
    while size < n:
        rows = np.block([[rows, rows], [rows, -rows]])
        size *= 2
    return rows[:, :n].copy()


def probe_set(probe: str, n_inputs: int, probe_inputs: np.ndarray | None = None) -> np.ndarray | None:
    """The inputs a probe sends: None for ``"basis"`` (the unit vectors), :func:`hadamard_inputs` for
    ``"hadamard"``, ``probe_inputs`` for ``"data"``."""
    if probe == "basis":
        return None
    if probe == "hadamard":
        return hadamard_inputs(n_inputs)
    return np.asarray(probe_inputs, dtype=np.float64)


def equivalent_inputs(equivalent_probe: str, meter: Meter) -> np.ndarray | None:
    """The inputs the equivalent matrix is read with: :func:`hadamard_inputs` for ``"hadamard"``
    (None when the meter's probe already is that set), None (the meter's own probe) for ``"probe"``.

    :param equivalent_probe: ``"hadamard"`` or ``"probe"``.
    :param meter: the calibration's meter (its chip and probe).
    """
    if equivalent_probe == "probe":
        return None
    inputs = hadamard_inputs(meter.backend.n_inputs)
    same = not meter.basis and np.array_equal(meter.inputs, inputs)
    return None if same else inputs


def auto_probe(probe: str, n_inputs: int) -> str:
    """``probe``, with ``"auto"`` resolved: ``"hadamard"`` past 16 inputs, where a unit input's reading
    sinks towards the read noise, else ``"basis"`` (the paper's 16 x 16 procedure)."""
    if probe != "auto":
        return probe
    return "hadamard" if n_inputs > AUTO_BASIS_MAX else "basis"


AUTO_BASIS_MAX = 16


class Coordinates:
    """Maps the search variables to voltages.  With a phase law they are drive phases (radians); without
    one, each control's voltage range is scaled to one period, ``[0, 4 pi)``, so that the same SPGD
    perturbation and step fit any backend, whether its controls run 0-5 V or 0-50 V.

    :param backend: the chip (its voltage bounds).
    :param law: its phase law, or None.
    :param delta: the SPGD perturbation, which must fit inside every control's range.
    """

    def __init__(self, backend: PhotonicBackend, law: PhaseLaw | None, delta: float) -> None:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in backend.voltage_bounds)
        self.law = law
        self.v_lo, self.v_span = lo, hi - lo
        self.lo, self.hi = (
            (np.zeros_like(lo), np.full_like(lo, PERIOD)) if law is None else (law.phase(lo), law.phase(hi))
        )
        if np.any(self.hi - self.lo <= 2 * delta):
            raise ValueError(f"perturbation delta={delta} does not fit inside the control range")
        self.periodic = law is not None and bool(np.all(self.hi - self.lo >= PERIOD))

    @property
    def units(self) -> str:
        return "rad" if self.law is not None else "fraction of the voltage range x 4 pi"

    def voltages(self, u: np.ndarray) -> np.ndarray:
        if self.law is None:
            return np.clip(self.v_lo + self.v_span * (u / PERIOD), self.v_lo, self.v_lo + self.v_span)
        v = self.law.voltage(np.maximum(u, 0.0))
        lo, hi = self.law.voltage(self.lo), self.law.voltage(self.hi)
        return np.clip(v, lo, hi)  # round-off only: u already lies inside

    def wrapped_voltages(self, drive: np.ndarray) -> np.ndarray:
        """Voltages for any drive phases, each folded into the first period above the lower bound."""
        assert self.law is not None
        return self.law.voltage(np.mod(drive - self.lo, PERIOD) + self.lo)

    def from_voltages(self, v: np.ndarray) -> np.ndarray:
        if self.law is None:
            return PERIOD * (np.asarray(v, dtype=np.float64) - self.v_lo) / self.v_span
        return self.law.phase(v)

    def keep_inside(self, u: np.ndarray, margin: float, exact: bool = False) -> np.ndarray:
        """Fold by the 4 pi period what lies outside the range (where the range allows it), then clip,
        so u +- margin stays in bounds.  A point inside the range but within ``margin`` of an end is
        clipped (moved by at most ``margin``): folding would add a period of heater drive.  ``exact``
        (a programmed start, which must land on its phases) folds those points too."""
        lo, hi = (self.lo + margin, self.hi - margin) if exact else (self.lo, self.hi)
        if self.periodic:
            u = np.where(u < lo, u + PERIOD, u)
            u = np.where(u > hi, u - PERIOD, u)
        return np.clip(u, self.lo + margin, self.hi - margin)
