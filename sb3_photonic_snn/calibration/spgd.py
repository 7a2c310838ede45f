"""In-situ mapping of a weight matrix onto a chip: SPGD over the shifter settings, with optional
coordinate sweeps, a model-based start and model-based Gauss-Newton steps.

Everything here talks to the chip only through :class:`~sb3_photonic_snn.photonics.PhotonicBackend`
(``set_voltages``, ``measure``, bounds).  Two optional extras are used when the backend offers them or
the caller passes them: ``phase_law`` (the datasheet V-to-phase law, so the search runs in phase units)
and ``topology`` (the mesh design, for ``init='model'``).  Cost is counted in measurements: one input
vector sent through the chip and read out.  A run goes through its phases in order (start, sweeps,
Newton, SPGD, a final fresh reading), each a function over one :class:`_Run`.

No RL imports here.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from sb3_photonic_snn.calibration.characterization import Characterization, characterize_offsets
from sb3_photonic_snn.calibration.meter import (
    PERIOD,
    Coordinates,
    Meter,
    equivalent_inputs,
    probe_set,
    read_snr,
)
from sb3_photonic_snn.calibration.result import CalibrationResult
from sb3_photonic_snn.calibration.settings import CalibrationSettings, check_inputs, check_offsets, plateaued
from sb3_photonic_snn.photonics.backend import PhotonicBackend, describe_backend
from sb3_photonic_snn.photonics.backend_checker import check_backend
from sb3_photonic_snn.photonics.chip import PhaseLaw
from sb3_photonic_snn.photonics.heater_power import cheapest_phases
from sb3_photonic_snn.photonics.jacobian import ideal_jacobian
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.photonics.programming import cosine_similarity, fit_gain, program

ProgressFn = Callable[[int, float, int], Any]
# a flagged result whose one reading has a signal-to-noise ratio under this says so: measured on svd
# chips, N = 32 at 0.4 dB per MZI, one reading's ratio 1.6 / 2.9 / 5.2 / 10.6 (read noise 0.004 / 0.002
# / 0.001 / 0.0005 of full scale) reach 0.40 / 0.85 / 0.93 / 0.99 of the ceiling
NOISY_READS = 10.0


def spgd_calibrate(
    backend: PhotonicBackend,
    target: np.ndarray,
    iterations: int = 1000,
    delta: float | None = None,
    gain: float | None = None,
    probe: str = "auto",
    probe_inputs: np.ndarray | None = None,
    init: str | np.ndarray = "random",
    objective: str = "cosine",
    sweeps: int | None = None,
    sweep_points: int = 5,
    optimizer: str = "adam",
    tol: float | None = None,
    seed: int = 0,
    progress: ProgressFn | None = None,
    phase_law: PhaseLaw | None = None,
    topology: Topology | None = None,
    offsets: np.ndarray | str | Characterization | None = None,
    newton: int | None = None,
    reads: int = 16,
    plateau: int | None = None,
    plateau_tol: float = 1e-4,
    flag_below: float = 0.9,
    newton_reads: int | None = None,
    turn_inputs: int | None = None,
    characterize_reads: int = 1,
    equivalent_probe: str = "hadamard",
) -> CalibrationResult:
    """Map ``target`` (n_outputs x n_inputs) onto ``backend``; the phases are in ``docs/calibration.md``.

    * Start: ``init='random'`` (the paper's procedure, with ``sweeps=0``), ``'model'`` (the ideal-model
      solution for the backend's ``topology``, programmed with an offset table: an array, a measured
      :class:`Characterization`, or ``offsets='characterize'`` to measure one first; its measurements
      count), or explicit voltages.
    * ``sweeps``: coordinate-wise exact minimization, ``sweep_points`` probes per control (default 2
      sweeps for a model start without a table, else 0).
    * ``newton``: model-based Gauss-Newton steps after a start programmed with an offset table (a model
      start, or explicit voltages with a :class:`Characterization`; default 8 then, else 0).
    * ``iterations`` of SPGD: two-sided perturbation of every control by +-``delta``, steps of ``gain``
      through ``optimizer`` ('adam' or 'decay'); both in radians of drive phase when a ``phase_law`` is
      known, else in units of each control's voltage range scaled to 4 pi (the same defaults then fit
      any backend).  Defaults: :meth:`CalibrationSettings.resolve`.
    * ``reads``: readings of the final setting averaged into the equivalent matrix (the software twin's
      weights), read with Hadamard inputs (``equivalent_probe``) whatever the search's probe;
      ``newton_reads``:
      into each Newton step's reading (default ``(N / 16)^2`` with unit inputs, ``N / 16`` with Hadamard
      ones, N the target's inputs).
    * ``probe='basis'`` measures the N unit inputs; ``'data'`` sends ``probe_inputs`` (the layer's real
      input spikes).  ``objective``: 'cosine' or 'nmse'; stops early below ``tol``, or on a plateau:
      when the mean cosine of the last ``plateau`` iterations is not above that of the ``plateau``
      before by ``plateau_tol`` (default 20 iterations after a start programmed with a table, else off).
      ``result.stop`` says which ended the run.
    * A result under ``flag_below`` of its reference (the topology's ceiling for this target when the
      topology is known, else the start's cosine) gets ``result.warning`` and a ``UserWarning``.

    ``progress(step, cosine, measurements)`` is called after each sweep, Newton step and iteration.  If
    the backend raises, the best result measured so far is returned with the error recorded; on a
    KeyboardInterrupt (Ctrl-C) it is attached to the interrupt as ``calibration``, which is raised on.

    :param backend: the chip.
    :param target: the matrix to realize, ``(n_outputs, n_inputs)``.
    :param iterations: SPGD iterations at most.
    :param delta: the perturbation (default by start).
    :param gain: the step size (default by start).
    :param probe: ``"auto"``, ``"basis"`` (the unit inputs), ``"hadamard"`` or ``"data"`` (``probe_inputs``).
    :param probe_inputs: the layer's real inputs, for ``probe="data"``.
    :param init: ``"random"``, ``"model"`` or explicit voltages.
    :param objective: ``"cosine"`` or ``"nmse"``.
    :param sweeps: coordinate sweeps before SPGD (default by start).
    :param sweep_points: settings per control in a sweep.
    :param optimizer: ``"adam"`` or ``"decay"``.
    :param tol: stop when the loss falls below it.
    :param seed: the calibration's seed.
    :param progress: ``progress(step, cosine, measurements)``.
    :param phase_law: the datasheet law (default: ``backend.phase_law``).
    :param topology: the mesh design (default: ``backend.topology``).
    :param offsets: an offset table, a :class:`Characterization`, or ``"characterize"``.
    :param newton: model Gauss-Newton steps (default by start).
    :param reads: readings averaged into the equivalent matrix.
    :param plateau: the plateau stop's window (default by start; None: off).
    :param plateau_tol: the smallest window gain that is not a plateau.
    :param flag_below: the fraction of the ceiling (or the start) under which the result is flagged.
    :param newton_reads: readings averaged into each Newton step's reading (default by size and probe).
    :param turn_inputs: with ``offsets='characterize'``: the inputs that read each MZI's quarter turn
        (:func:`~sb3_photonic_snn.calibration.characterize_offsets`; default by topology and probe).
    :param characterize_reads: with ``offsets='characterize'``: readouts averaged into each of its
        readings.  Where one reading's signal-to-noise ratio (``result.read_snr``) is low, raise it
        together with ``newton_reads``.
    :param equivalent_probe: ``"hadamard"``: the equivalent matrix is read with Hadamard inputs (N
        times less noise variance than unit inputs at the same count; the chip must take signed
        inputs); ``"probe"``: with the search's own probe.
    """
    t_start = time.perf_counter()
    if isinstance(init, str) and init == "identify":
        raise ValueError(
            "init='identify' identifies a model first: use sb3_photonic_snn.calibration.calibrate"
        )
    target = np.asarray(target, dtype=np.float64)
    explicit = not isinstance(init, str)
    settings = CalibrationSettings(
        iterations, delta, gain, probe, "explicit" if explicit else init, objective,
        sweeps, sweep_points, newton, optimizer, tol, seed, reads, plateau, plateau_tol, flag_below,
        newton_reads, turn_inputs, characterize_reads, equivalent_probe,
    ).resolve(has_table=offsets is not None, size=np.shape(target)[-1] if np.ndim(target) else 1)  # fmt: skip
    check_backend(backend, measure=False)  # the protocol, bounds and voltage refusal: no measurement
    check_offsets(offsets, settings.init)
    settings.check()
    check_inputs(backend, target, probe_inputs if settings.probe == "data" else None, settings, init)
    phase_law = phase_law if phase_law is not None else getattr(backend, "phase_law", None)
    topology = topology if topology is not None else getattr(backend, "topology", None)
    if settings.newton and not isinstance(topology, Topology):
        raise ValueError("newton steps need the chip's topology (pass topology=, or a backend that has one)")
    found = offsets if isinstance(offsets, Characterization) else None
    if isinstance(offsets, str):
        found = characterize_offsets(
            backend,
            topology,
            phase_law,
            seed=seed,
            probe=settings.probe,
            turn_inputs=settings.turn_inputs,
            reads=settings.characterize_reads,
        )
    coords = Coordinates(backend, phase_law, settings.delta)
    inputs = probe_set(settings.probe, backend.n_inputs, probe_inputs)
    meter = Meter(backend, target, inputs)
    rng = np.random.default_rng(seed)
    ideal = program(target, topology) if settings.init == "model" and isinstance(topology, Topology) else None
    if found is not None:  # every measurement of the characterization counts
        meter.count = found.n_measurements
        if not explicit:  # explicit voltages were programmed with the table by the caller: only counted
            offsets = _pick_table(
                found.candidates, backend, meter, coords, rng, target, topology, settings, ideal
            )
    start = _initial(init, backend, target, coords, rng, topology, offsets, ideal)
    u = coords.keep_inside(start, settings.delta, exact=True)
    run = _Run(meter, coords, settings, rng, target, u, progress)
    run.described = describe_backend(backend)  # kept in case the backend is gone at the end
    error, spread, interrupt = None, None, None
    try:
        _start(run)
        _sweeps(run)
        if settings.newton:
            _newton(run, topology, _newton_table(offsets, u))
        _spgd(run)
        final_u = run.best_u
        # a fresh look at the chosen setting, averaged over `reads` readings: the equivalent matrix (the
        # software twin's weights) then carries 1/sqrt(reads) of one reading's noise
        final_inputs = equivalent_inputs(settings.equivalent_probe, meter)
        y_final, spread = meter.repeated(coords.voltages(final_u), settings.reads, final_inputs)
    except (Exception, KeyboardInterrupt) as err:  # a lab driver can fail mid-run: keep what was measured
        interrupt = err if isinstance(err, KeyboardInterrupt) else None
        error = "interrupted (KeyboardInterrupt)" if interrupt else f"{type(err).__name__}: {err}"
        final_u, y_final, final_inputs = run.best_u, run.best_y, None
        run.stop = "interrupted" if interrupt else "error"
    record = settings.record(coords.units, 0 if found is None else found.n_measurements)
    wall = time.perf_counter() - t_start
    result = _result(run, final_u, y_final, final_inputs, spread, record, error, wall)
    result.ceiling = _ceiling(topology, ideal, target)
    if interrupt is not None:  # Ctrl-C: the caller decides what to keep; the best setting rides along
        interrupt.calibration = result
        raise interrupt
    result.warning = far_below(result, flag_below)
    if result.warning is not None:
        warnings.warn(result.warning, UserWarning, stacklevel=2)
    return result


def _ceiling(topology: Topology | None, ideal: Any, target: np.ndarray) -> float | None:
    """The best cosine the topology allows this target: 1 for svd, the ideal fit's for paper (the model
    start's own, computed anyway), None when neither is known."""
    if not isinstance(topology, Topology) or target.shape[0] != target.shape[1]:
        return None
    if topology.name == "svd":
        return 1.0
    return None if ideal is None else float(ideal.cosine)


def _snr_note(snr: float | None) -> str:
    if snr is None or snr >= NOISY_READS:
        return ""
    return (
        f"; one reading's signal-to-noise ratio is {snr:.1f}: average more readings "
        "(characterize_reads=, newton_reads=)"
    )


def far_below(result: CalibrationResult, fraction: float) -> str | None:
    """Why ``result`` looks failed: its cosine under ``fraction`` of its ceiling (when known), else of
    its start (the first recorded cosine, when that is positive); None when neither holds."""
    cos = result.cosine
    if not np.isfinite(cos):
        return None  # a failed reading: result.error says so
    if result.ceiling is not None and result.ceiling > 0:
        if cos < fraction * result.ceiling:
            return (
                f"the calibration reached cosine {cos:.4f}, {cos / result.ceiling:.2f} of the "
                f"topology's ceiling {result.ceiling:.4f} for this target (flagged below {fraction}): "
                f"it did not converge{_snr_note(result.read_snr)}"
            )
        return None
    start = result.cosine_history[0] if result.cosine_history else None
    if start is not None and start > 0 and cos < fraction * start:
        return (
            f"the calibration ended at cosine {cos:.4f}, {cos / start:.2f} of its start {start:.4f}"
            f"{_snr_note(result.read_snr)}"
        )
    return None


class _Run:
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


def _start(run: _Run) -> None:
    run.cos_now, run.y_now = run.look(run.u)
    run.record(run.cos_now, report=False)


def _sweeps(run: _Run) -> None:
    """Coordinate-wise exact minimization, every control once per sweep in random order."""
    s = run.settings
    for _ in range(s.sweeps):
        for k in run.rng.permutation(len(run.u)):
            run.u, seen = _sweep_control(run.meter, run.coords, run.u, int(k), s.sweep_points)
            for cos, point, y in seen:
                run.note(cos, point, y)
        run.u = run.coords.keep_inside(run.u, s.delta)
        run.cos_now, run.y_now = run.look(run.u)
        run.record(run.cos_now)


def _newton(run: _Run, topology: Topology, table: np.ndarray) -> None:
    """Model-based Gauss-Newton steps, each tried at full and half length; the better is kept when it
    improves on the present reading, and the steps end at the first that does not (the next would be
    the same step, from the same reading).  Each reading averages ``newton_reads`` readings: a single
    one's noise grows with N (about 5 % of the cosine at N = 64 with the unit inputs), which a step
    would copy into every phase."""
    delta, reads = run.settings.delta, run.settings.newton_reads
    if reads > 1:
        run.cos_now, run.y_now = run.look(run.u, reads)
    for _ in range(run.settings.newton):
        measured = run.meter.as_matrix(run.y_now)
        step = _newton_step(topology, run.u + table, measured, run.target, damping=1e-3)
        tried = []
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


def _spgd(run: _Run) -> None:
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


def _result(
    run: _Run,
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
        backend=_description(meter.backend, run.described),
        settings=settings,
        error=error,
        read_noise_std=None if spread is None else (abs(g) * spread).tolist(),
        read_snr=read_snr(y_final, spread),
        stop=run.stop,
    )


def _description(backend: PhotonicBackend, at_start: dict[str, Any]) -> dict[str, Any]:
    """The backend's description after the run (a simulated chip's drifted state), or the one taken at
    the start when the backend cannot answer any more (a chip server that died mid-run)."""
    try:
        return describe_backend(backend)
    except Exception:  # whatever the lab's driver raises: the result must still be returned
        return at_start


def _harmonics(x: np.ndarray, order: int) -> np.ndarray:
    """Columns 1, cos kx, sin kx for k = 1..order: the basis of a sinusoid up to that harmonic."""
    cols = [np.ones_like(x)]
    for k in range(1, order + 1):
        cols += [np.cos(k * x), np.sin(k * x)]
    return np.stack(cols, 1)


def _sweep_control(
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
    c_ip = np.linalg.lstsq(_harmonics(xs, 1), np.array(ip), rcond=None)[0]
    c_sq = np.linalg.lstsq(_harmonics(xs, 2), np.array(sq), rcond=None)[0]
    grid = base / 2 + np.linspace(0, math.pi * 2, 720, endpoint=False)
    score = (_harmonics(grid, 1) @ c_ip) / np.sqrt(np.maximum(_harmonics(grid, 2) @ c_sq, 1e-300))
    new = u.copy()
    new[k] = 2 * grid[int(np.argmax(score))]
    return coords.keep_inside(new, 0.0), seen


def _newton_table(offsets: Any, u: np.ndarray) -> np.ndarray:
    """The offset table the Newton steps' model uses: the chosen one, a characterization's best (with
    explicit voltages derived from it), or zeros."""
    if isinstance(offsets, Characterization):
        return np.asarray(offsets.offsets, dtype=np.float64)
    if offsets is None:
        return np.zeros_like(u)
    return np.asarray(offsets, dtype=np.float64)


def _pick_table(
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
        start = _initial("model", backend, target, coords, rng, topology, table, ideal)
        scores.append(meter.cosine(coords.voltages(coords.keep_inside(start, settings.delta, exact=True)))[0])
    return tables[int(np.argmax(scores))]


def _newton_step(
    topology: Topology, phases: np.ndarray, measured: np.ndarray, target: np.ndarray, damping: float
) -> np.ndarray:
    """One damped Gauss-Newton step on ``|g M - W|^2``: the residual is measured, the Jacobian is the
    ideal model's at the estimated phases (free: no measurements).  Near the answer the model's Jacobian
    is close to the chip's (split errors, crosstalk and loss perturb it by a few percent), so each step
    removes most of the remaining error for one matrix measurement."""
    ideal, jac = ideal_jacobian(topology, phases)
    jac = jac * fit_gain(ideal, target)
    residual = (fit_gain(measured, target) * measured - target).ravel()
    normal = jac.T @ jac
    normal[np.diag_indices_from(normal)] += damping * np.trace(normal) / len(phases)
    return -np.linalg.solve(normal, jac.T @ residual)


def _initial(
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
