"""The phases of one calibration run, each a function over one :class:`Run`: the start
(:func:`start_phase`), coordinate sweeps, model Gauss-Newton steps, SPGD, and the result read from the
chosen setting; :func:`~sb3_photonic_snn.calibration.spgd_calibrate` runs them in order.

Everything here talks to the chip only through :class:`~sb3_photonic_snn.photonics.PhotonicBackend`.
No RL imports here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy import linalg

from sb3_photonic_snn.calibration.characterization import Characterization
from sb3_photonic_snn.calibration.meter import (
    PERIOD,
    Coordinates,
    Meter,
    read_snr,
)
from sb3_photonic_snn.calibration.result import CalibrationResult
from sb3_photonic_snn.calibration.settings import CalibrationSettings, plateaued
from sb3_photonic_snn.photonics.backend import PhotonicBackend, describe_backend
from sb3_photonic_snn.photonics.heater_power import cheapest_phases
from sb3_photonic_snn.photonics.jacobian import ideal_jacobian
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.photonics.programming import cosine_similarity, fit_gain, program

ProgressFn = Callable[[int, float, int], Any]


class Run:
    """One calibration in progress: where the search is (``u``, in :class:`Coordinates`), the best
    reading seen so far, and the histories (one entry per sweep, Newton step or SPGD iteration)."""

    def __init__(
        self,
        meter: Meter,
        coords: Coordinates,
        settings: CalibrationSettings,
        rng: np.random.Generator,
        target: np.ndarray,
        u: np.ndarray,
        progress: ProgressFn | None,
    ) -> None:
        self.meter, self.coords, self.settings, self.rng = meter, coords, settings, rng
        self.target, self.u, self.progress = target, u, progress
        self.best_cos, self.best_u, self.best_y = -2.0, u.copy(), None
        self.cos_now, self.y_now = -2.0, None
        self.stop = "iterations"
        self.error: str | None = None  # what the backend raised, if it ended the run
        self.interrupt: KeyboardInterrupt | None = None  # a Ctrl-C that ended it, raised on after the result
        self.described: dict[str, Any] = {}
        self.cos_hist: list[float] = []
        self.nmse_hist: list[float] = []
        self.meas_hist: list[int] = []

    def look(self, point: np.ndarray, reads: int = 1) -> tuple[float, np.ndarray]:
        """Measure the chip at ``point`` (the mean of ``reads`` readings) and remember it if it is the
        best so far."""
        y = self.meter.repeated(self.coords.voltages(point), reads)[0]
        cos = cosine_similarity(y, self.meter.reference)
        self.note(cos, point, y)
        return cos, y

    def note(self, cos: float, point: np.ndarray, y: np.ndarray) -> None:
        if cos > self.best_cos:
            self.best_cos, self.best_u, self.best_y = cos, point.copy(), y

    def record(self, cos: float, report: bool = True) -> None:
        self.cos_hist.append(cos)
        self.nmse_hist.append(1.0 - cos * cos)
        self.meas_hist.append(self.meter.count)
        if report and self.progress is not None:
            self.progress(len(self.cos_hist) - 1, cos, self.meter.count)


def start_phase(run: Run) -> None:
    run.cos_now, run.y_now = run.look(run.u)
    run.record(run.cos_now, report=False)


def sweeps_phase(run: Run) -> None:
    """Coordinate-wise exact minimization, every control once per sweep in random order."""
    s = run.settings
    for _ in range(s.sweeps):
        for k in run.rng.permutation(len(run.u)):
            run.u, seen = sweep_control(run.meter, run.coords, run.u, int(k), s.sweep_points)
            for cos, point, y in seen:
                run.note(cos, point, y)
        run.u = run.coords.keep_inside(run.u, s.delta)
        run.cos_now, run.y_now = run.look(run.u)
        run.record(run.cos_now)


CHORD_ABOVE = 4096  # controls past which the Newton steps reuse their first Jacobian (N = 128 paper: 8,384)
# the Newton steps' dampings, relative to the mean of J^T J's diagonal: the model's Jacobian is a few
# percent off the chip's, and how far its step can be trusted differs by chip and step (N = 128 paper,
# target 8: 1e-2 best at the first step, 1e-1 at the second; 1e-3 alone stopped at 0.970 of the ceiling)
DAMPINGS = (1e-3, 1e-2, 1e-1)


def newton_phase(run: Run, topology: Topology, table: np.ndarray) -> None:
    """Model-based Gauss-Newton steps, each tried at every damping of ``DAMPINGS`` and at full and half
    length (a Levenberg-Marquardt choice made by measurement); the best is kept when it improves on the
    present reading, and the steps end at the first that does not (the next would be the same step,
    from the same reading).  Each reading averages ``newton_reads`` readings: a single one's noise grows
    with N (about 5 % of the cosine at N = 64 with the unit inputs), which a step would copy into every
    phase."""
    delta, reads = run.settings.delta, run.settings.newton_reads
    if reads > 1:
        run.cos_now, run.y_now = run.look(run.u, reads)
    model, chord = None, len(run.u) > CHORD_ABOVE
    for _ in range(run.settings.newton):
        if model is None or not chord:
            model = GaussNewton(topology, run.u + table, run.target, DAMPINGS)
        tried = []
        for step in model.steps(run.meter.as_matrix(run.y_now)):
            for scale in (1.0, 0.5):
                point = run.coords.keep_inside(run.u + scale * step, delta)
                cos_try, y_try = run.look(point, reads)
                tried.append((cos_try, point, y_try))
        cos_try, point, y_try = max(tried, key=lambda t: t[0])
        improved = cos_try > run.cos_now
        if improved:
            run.u, run.cos_now, run.y_now = point, cos_try, y_try
        run.record(run.cos_now)
        if not improved:
            break
    run.u = run.best_u.copy()


def spgd_phase(run: Run) -> None:
    """Two-sided simultaneous perturbation: every control moves by +-delta at once, the step goes
    against ``(J+ - J-) du`` through Adam moments with a step that anneals linearly to 10 %
    (``optimizer='adam'``), or with a 1/sqrt(t) decaying gain (``'decay'``)."""
    s, coords = run.settings, run.coords
    m = np.zeros_like(run.u)
    v2 = np.zeros_like(run.u)
    for it in range(1, s.iterations + 1):
        sign = run.rng.choice((-1.0, 1.0), size=run.u.shape)
        cos_p, _ = run.look(coords.keep_inside(run.u + s.delta * sign, 0.0))
        cos_m, _ = run.look(coords.keep_inside(run.u - s.delta * sign, 0.0))
        grad = (s.loss(cos_p) - s.loss(cos_m)) / (2 * s.delta) * sign
        if s.optimizer == "adam":
            m = 0.9 * m + 0.1 * grad
            v2 = 0.999 * v2 + 0.001 * grad * grad
            # the step anneals linearly to 10 % so the end settles instead of jittering
            lr = s.gain * (1.0 - 0.9 * (it - 1) / max(s.iterations - 1, 1))
            step = lr * (m / (1 - 0.9**it)) / (np.sqrt(v2 / (1 - 0.999**it)) + 1e-8)
        else:
            step = s.gain / math.sqrt(it) * grad
        run.u = coords.keep_inside(run.u - step, s.delta)
        run.record(0.5 * (cos_p + cos_m))
        if s.tol is not None and s.loss(run.best_cos) < s.tol:
            run.stop = "tol"
            break
        if plateaued(run.cos_hist[-it:], s.plateau, s.plateau_tol):
            run.stop = f"plateau at iteration {it}"
            break


def result_of(
    run: Run,
    final_u: np.ndarray,
    y_final: np.ndarray | None,
    final_inputs: np.ndarray | None,
    spread: np.ndarray | None,
    settings: dict[str, Any],
    error: str | None,
    wall_time_s: float,
) -> CalibrationResult:
    """The result from the final readings ``y_final`` (of ``final_inputs``; None: the meter's probe)."""
    meter, target = run.meter, run.target
    measured = meter.as_matrix(y_final, final_inputs) if y_final is not None else np.zeros_like(target)
    g = fit_gain(measured, target)
    return CalibrationResult(
        voltages=run.coords.voltages(final_u),
        equivalent=g * measured,
        gain=g,
        cosine=float(cosine_similarity(measured, target)) if y_final is not None else float("nan"),
        cosine_history=run.cos_hist,
        nmse_history=run.nmse_hist,
        measurements_history=run.meas_hist,
        n_measurements=meter.count,
        wall_time_s=wall_time_s,
        seed=run.settings.seed,
        backend=description(meter.backend, run.described),
        settings=settings,
        error=error,
        read_noise_std=None if spread is None else (abs(g) * spread).tolist(),
        read_snr=read_snr(y_final, spread),
        stop=run.stop,
    )


def description(backend: PhotonicBackend, at_start: dict[str, Any]) -> dict[str, Any]:
    """The backend's description after the run (a simulated chip's drifted state), or the one taken at
    the start when the backend cannot answer any more (a chip server that died mid-run)."""
    try:
        return describe_backend(backend)
    except Exception:  # whatever the lab's driver raises: the result must still be returned
        return at_start


def harmonics(x: np.ndarray, order: int) -> np.ndarray:
    """Columns 1, cos kx, sin kx for k = 1..order: the basis of a sinusoid up to that harmonic."""
    cols = [np.ones_like(x)]
    for k in range(1, order + 1):
        cols += [np.cos(k * x), np.sin(k * x)]
    return np.stack(cols, 1)


def sweep_control(
    probe: Meter, coords: Coordinates, u: np.ndarray, k: int, points: int
) -> tuple[np.ndarray, list]:
    """Exact best setting of control k with all others held.

    The readout is affine in (cos x, sin x) of one MZI's half-phase x, so <Y, R> is a first-harmonic
    sinusoid in x and |Y|^2 a second-harmonic one; ``points`` >= 5 settings one period apart pin both.
    """
    base = u[k]
    steps = base + PERIOD * np.arange(points) / points
    xs = steps / 2
    ip, sq, seen = [], [], []
    for value in steps:
        trial = u.copy()
        trial[k] = value
        trial = coords.keep_inside(trial, 0.0)
        cos, y = probe.cosine(coords.voltages(trial))
        ip.append(float(np.sum(y * probe.reference)))
        sq.append(float(np.sum(y * y)))
        seen.append((cos, trial, y))
    c_ip = np.linalg.lstsq(harmonics(xs, 1), np.array(ip), rcond=None)[0]
    c_sq = np.linalg.lstsq(harmonics(xs, 2), np.array(sq), rcond=None)[0]
    grid = base / 2 + np.linspace(0, math.pi * 2, 720, endpoint=False)
    score = (harmonics(grid, 1) @ c_ip) / np.sqrt(np.maximum(harmonics(grid, 2) @ c_sq, 1e-300))
    new = u.copy()
    new[k] = 2 * grid[int(np.argmax(score))]
    return coords.keep_inside(new, 0.0), seen


def newton_table(offsets: Any, u: np.ndarray) -> np.ndarray:
    """The offset table the Newton steps' model uses: the chosen one, a characterization's best (with
    explicit voltages derived from it), or zeros."""
    if isinstance(offsets, Characterization):
        return np.asarray(offsets.offsets, dtype=np.float64)
    if offsets is None:
        return np.zeros_like(u)
    return np.asarray(offsets, dtype=np.float64)


def pick_table(
    tables: list[np.ndarray],
    backend: PhotonicBackend,
    meter: Meter,
    coords: Coordinates,
    rng: np.random.Generator,
    target: np.ndarray,
    topology: Topology | None,
    settings: CalibrationSettings,
    ideal: Any,
) -> np.ndarray:
    """The offset table whose model start measures best on this target (one probe set per table)."""
    if len(tables) == 1:
        return tables[0]
    scores = []
    for table in tables:
        start = initial("model", backend, target, coords, rng, topology, table, ideal)
        scores.append(meter.cosine(coords.voltages(coords.keep_inside(start, settings.delta, exact=True)))[0])
    return tables[int(np.argmax(scores))]


class GaussNewton:
    """Damped Gauss-Newton steps on ``|g M - W|^2``: the residual is measured, the Jacobian is the ideal
    model's (free: no measurements).  Near the answer the model's Jacobian is close to the chip's (split
    errors, crosstalk and loss perturb it by a few percent), so each step removes most of the remaining
    error for one matrix measurement.  Past ``CHORD_ABOVE`` controls the Jacobian and the Cholesky
    factors of ``J^T J + damping`` are built once, at the first step's phases, and reused by the later
    steps (a chord method: forming ``J^T J`` is the cost, 30 s of one core at N = 128 for 16,384 x
    8,384; a fresh one at each step gave the same result there); below, each step builds its own (on a
    lossy 32-mode svd chip, read noise 0.0005, the reused Jacobian ended at 0.962 of the ceiling where
    fresh ones reach 0.983: benchmarks/read_noise.py).

    :param topology: the chip's design.
    :param phases: the estimated phases of the first step.
    :param target: the matrix the steps move towards.
    :param dampings: each added to the normal matrix's diagonal, relative to its mean: one step each.
    """

    def __init__(
        self, topology: Topology, phases: np.ndarray, target: np.ndarray, dampings: tuple[float, ...]
    ) -> None:
        ideal, jac = ideal_jacobian(topology, phases)
        self.jac, self.target = jac * fit_gain(ideal, target), target
        normal = self.jac.T @ self.jac
        diagonal, mean = np.diag_indices_from(normal), np.trace(normal) / len(phases)
        self.factors = []
        for k, damping in enumerate(dampings):
            damped = normal if k == len(dampings) - 1 else normal.copy()  # the last one may overwrite it
            damped[diagonal] += damping * mean
            self.factors.append(linalg.cho_factor(damped, lower=True, overwrite_a=True))

    def steps(self, measured: np.ndarray) -> list[np.ndarray]:
        """The phase step of each damping from the matrix ``measured`` at the present setting."""
        residual = (fit_gain(measured, self.target) * measured - self.target).ravel()
        gradient = self.jac.T @ residual
        return [-linalg.cho_solve(factor, gradient) for factor in self.factors]


def initial(
    init: str | np.ndarray,
    backend: PhotonicBackend,
    target: np.ndarray,
    coords: Coordinates,
    rng: np.random.Generator,
    topology: Topology | None,
    offsets: np.ndarray | None,
    ideal: Any = None,
) -> np.ndarray:
    if not isinstance(init, str):
        return coords.from_voltages(np.asarray(init, dtype=np.float64))
    if init == "random":
        if coords.periodic:
            return coords.lo + rng.uniform(0, PERIOD, backend.n_controls)
        return rng.uniform(coords.lo, coords.hi)
    topology = topology if topology is not None else getattr(backend, "topology", None)
    if not isinstance(topology, Topology) or coords.law is None:
        raise ValueError(
            "init='model' needs the chip's topology and phase law (pass topology= and phase_law=)"
        )
    if topology.n_controls != backend.n_controls:
        raise ValueError(f"topology has {topology.n_controls} controls, backend has {backend.n_controls}")
    phases = (ideal if ideal is not None else program(target, topology)).phases
    table = np.zeros_like(phases) if offsets is None else np.asarray(offsets, dtype=np.float64)
    if table.shape != phases.shape or not np.all(np.isfinite(table)):
        raise ValueError(f"offsets must be a finite array of {phases.size} phases (rad)")
    phases = cheapest_phases(topology, phases, table, coords.law) - table  # the least heater power
    return np.mod(phases - coords.lo, PERIOD) + coords.lo
