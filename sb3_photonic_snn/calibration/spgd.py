"""In-situ mapping of a weight matrix onto a chip: SPGD over the shifter settings, with optional
coordinate sweeps, a model-based start and model-based Gauss-Newton steps.

Everything here talks to the chip only through :class:`~sb3_photonic_snn.photonics.PhotonicBackend`
(``set_voltages``, ``measure``, bounds).  Two optional extras are used when the backend offers them or
the caller passes them: ``phase_law`` (the datasheet V-to-phase law, so the search runs in phase units)
and ``topology`` (the mesh design, for ``init='model'``).  Cost is counted in measurements: one input
vector sent through the chip and read out.  A run goes through its phases in order (start, sweeps,
Newton, SPGD, a final fresh reading), each a function of :mod:`~sb3_photonic_snn.calibration.phases` over one
:class:`~sb3_photonic_snn.calibration.phases.Run`.

What :func:`spgd_calibrate`'s settings choose:

* Start: ``init='random'`` (the paper's procedure, with ``sweeps=0``), ``'model'`` (the ideal-model
  solution for the backend's ``topology``, programmed with an offset table: an array, a measured
  :class:`Characterization`, or ``offsets='characterize'`` to measure one first; its measurements
  count), or explicit voltages.
* ``sweeps``: coordinate-wise exact minimization, ``sweep_points`` probes per control (default 2
  sweeps for a model start without a table, else 0).
* ``offsets='characterize'``: :func:`~sb3_photonic_snn.calibration.characterize_offsets` with
  ``turn_inputs`` (the inputs that read each quarter turn), ``turns`` (``"column"``: a mesh column's
  MZIs turned in one setting, ``"each"``: one setting per MZI, ``"auto"``), ``characterize_reads``
  (readouts averaged into each reading: raise it, with ``newton_reads``, where one reading's
  signal-to-noise ratio, ``result.read_snr``, is low) and ``min_read_snr`` (the chip is refused with
  ``NoisyChipError``, before its turns are measured, where one reading's ratio times
  ``sqrt(characterize_reads)`` is under it; 0: never).
* ``newton``: model-based Gauss-Newton steps after a start programmed with an offset table (a model
  start, or explicit voltages with a :class:`Characterization`; default 8 then, else 0).
* ``iterations`` of SPGD: two-sided perturbation of every control by +-``delta``, steps of ``gain``
  through ``optimizer`` ('adam' or 'decay'); both in radians of drive phase when a ``phase_law`` is
  known, else in units of each control's voltage range scaled to 4 pi (the same defaults then fit
  any backend).  Defaults: :meth:`CalibrationSettings.resolve`.
* ``reads``: readings of the final setting averaged into the equivalent matrix (the software twin's
  weights), read with Hadamard inputs (``equivalent_probe='hadamard'``: N times less noise variance
  than unit inputs at the same count; the chip must take signed inputs) whatever the search's probe;
  ``newton_reads`` into each Newton step's reading (default ``(N / 16)^2`` with unit inputs,
  ``N / 16`` with Hadamard ones, N the target's inputs).
* ``probe='basis'`` measures the N unit inputs; ``'data'`` sends ``probe_inputs`` (the layer's real
  input spikes).  ``objective``: 'cosine' or 'nmse'; stops early below ``tol``, or on a plateau:
  when the mean cosine of the last ``plateau`` iterations is not above that of the ``plateau``
  before by ``plateau_tol`` (default 20 iterations after a start programmed with a table, else off).
  ``result.stop`` says which ended the run.
* A result under ``flag_below`` of its reference (the topology's ceiling for this target when the
  topology is known, else the start's cosine) gets ``result.warning`` and a ``UserWarning``.

No RL imports here.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from sb3_photonic_snn.calibration.characterization import Characterization, characterize_offsets
from sb3_photonic_snn.calibration.meter import (
    Coordinates,
    Meter,
    equivalent_inputs,
    probe_set,
)
from sb3_photonic_snn.calibration.offset_readings import MIN_READ_SNR
from sb3_photonic_snn.calibration.phases import (
    ProgressFn,
    Run,
    initial,
    newton_phase,
    newton_table,
    pick_table,
    result_of,
    spgd_phase,
    start_phase,
    sweeps_phase,
)
from sb3_photonic_snn.calibration.result import CalibrationResult
from sb3_photonic_snn.calibration.settings import CalibrationSettings, check_inputs, check_offsets
from sb3_photonic_snn.photonics.backend import PhotonicBackend, describe_backend
from sb3_photonic_snn.photonics.backend_checker import check_backend
from sb3_photonic_snn.photonics.chip import PhaseLaw
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.photonics.programming import program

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
    turns: str = "auto",
    min_read_snr: float = MIN_READ_SNR,
) -> CalibrationResult:
    """Map ``target`` (n_outputs x n_inputs) onto ``backend`` by the phases of this module's docstring;
    defaults: :meth:`CalibrationSettings.resolve`.  A backend error returns the best result so far with
    the error recorded; a Ctrl-C raises on, with that result attached as the interrupt's ``calibration``.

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
    :param turn_inputs: the characterization's inputs per quarter turn (default by topology and probe).
    :param characterize_reads: readouts averaged into each of the characterization's readings.
    :param turns: the characterization's scheme, ``"column"``, ``"each"`` or ``"auto"``.
    :param min_read_snr: the read signal-to-noise ratio under which the characterization refuses.
    :param equivalent_probe: ``"hadamard"`` or ``"probe"`` (the search's own): the final reading's inputs.
    """
    t_start = time.perf_counter()
    target = np.asarray(target, dtype=np.float64)
    explicit = not isinstance(init, str)
    settings = CalibrationSettings(
        iterations=iterations, delta=delta, gain=gain, probe=probe, init="explicit" if explicit else init,
        objective=objective, sweeps=sweeps, sweep_points=sweep_points, newton=newton, optimizer=optimizer,
        tol=tol, seed=seed, reads=reads, plateau=plateau, plateau_tol=plateau_tol, flag_below=flag_below,
        newton_reads=newton_reads, turn_inputs=turn_inputs, characterize_reads=characterize_reads,
        equivalent_probe=equivalent_probe, turns=turns, min_read_snr=min_read_snr,
    ).resolve(has_table=offsets is not None, size=np.shape(target)[-1] if np.ndim(target) else 1)  # fmt: skip
    phase_law, topology = _checked(
        backend, target, init, offsets, probe_inputs, settings, phase_law, topology
    )
    found = _characterized(backend, topology, phase_law, offsets, settings)
    coords = Coordinates(backend, phase_law, settings.delta)
    meter = Meter(backend, target, probe_set(settings.probe, backend.n_inputs, probe_inputs))
    rng = np.random.default_rng(seed)
    ideal = program(target, topology) if settings.init == "model" and isinstance(topology, Topology) else None
    if found is not None:  # every measurement of the characterization counts
        meter.count = found.n_measurements
        if not explicit:  # explicit voltages were programmed with the table by the caller: only counted
            offsets = pick_table(
                found.candidates, backend, meter, coords, rng, target, topology, settings, ideal
            )
    start = coords.keep_inside(
        initial(init, backend, target, coords, rng, topology, offsets, ideal), settings.delta, exact=True
    )
    run = Run(meter, coords, settings, rng, target, start, progress)
    run.described = describe_backend(backend)  # kept in case the backend is gone at the end
    final = _run_phases(run, topology, offsets)
    snr = {} if found is None or found.read_snr is None else {"characterization_read_snr": found.read_snr}
    record = {**settings.record(coords.units, 0 if found is None else found.n_measurements), **snr}
    result = result_of(run, *final, record, run.error, time.perf_counter() - t_start)
    result.ceiling = _ceiling(topology, ideal, target)
    return _handed_back(result, run, flag_below)


def _handed_back(result: CalibrationResult, run: Run, flag_below: float) -> CalibrationResult:
    """``result``, flagged (``result.warning`` and a ``UserWarning``) when far below its reference; on
    a Ctrl-C the interrupt is raised on with the result attached (the caller decides what to keep)."""
    if run.interrupt is not None:
        run.interrupt.calibration = result
        raise run.interrupt
    result.warning = far_below(result, flag_below)
    if result.warning is not None:
        warnings.warn(result.warning, UserWarning, stacklevel=3)
    return result


def _checked(
    backend: PhotonicBackend,
    target: np.ndarray,
    init: Any,
    offsets: Any,
    probe_inputs: np.ndarray | None,
    settings: CalibrationSettings,
    phase_law: PhaseLaw | None,
    topology: Topology | None,
) -> tuple[PhaseLaw | None, Topology | None]:
    """Every refusal that needs no measurement (the backend's protocol, bounds and voltage refusal; the
    settings; the target and inputs against the chip), then the phase law and topology the run uses:
    those given, else the backend's."""
    if settings.init == "identify":
        raise ValueError(
            "init='identify' identifies a model first: use sb3_photonic_snn.calibration.calibrate"
        )
    check_backend(backend, measure=False)
    check_offsets(offsets, settings.init)
    settings.check()
    check_inputs(backend, target, probe_inputs if settings.probe == "data" else None, settings, init)
    phase_law = phase_law if phase_law is not None else getattr(backend, "phase_law", None)
    topology = topology if topology is not None else getattr(backend, "topology", None)
    if settings.newton and not isinstance(topology, Topology):
        raise ValueError("newton steps need the chip's topology (pass topology=, or a backend that has one)")
    return phase_law, topology


def _characterized(
    backend: PhotonicBackend,
    topology: Topology | None,
    phase_law: PhaseLaw | None,
    offsets: Any,
    settings: CalibrationSettings,
) -> Characterization | None:
    """The characterization the run starts from: the one given, one measured now for
    ``offsets='characterize'`` (with the settings' probe, turns, readouts and refusal threshold), or None
    for a plain table or none."""
    if isinstance(offsets, Characterization):
        return offsets
    if not isinstance(offsets, str):
        return None
    return characterize_offsets(
        backend,
        topology,
        phase_law,
        seed=settings.seed,
        probe=settings.probe,
        turn_inputs=settings.turn_inputs,
        reads=settings.characterize_reads,
        turns=settings.turns,
        min_read_snr=settings.min_read_snr,
    )


def _run_phases(run: Run, topology: Topology | None, offsets: Any) -> tuple:
    """The start, the sweeps, the Newton steps and SPGD in order, then the fresh, averaged reading of the
    chosen setting: ``(voltages in search units, reading, its inputs, its spread)``.  A backend error or
    a Ctrl-C ends the run with the best setting measured so far (``run.error``, ``run.interrupt``)."""
    settings, meter, coords = run.settings, run.meter, run.coords
    try:
        start_phase(run)
        sweeps_phase(run)
        if settings.newton:
            newton_phase(run, topology, newton_table(offsets, run.u))
        spgd_phase(run)
        # a fresh look at the chosen setting, averaged over `reads` readings: the equivalent matrix (the
        # software twin's weights) then carries 1/sqrt(reads) of one reading's noise
        final_inputs = equivalent_inputs(settings.equivalent_probe, meter)
        y_final, spread = meter.repeated(coords.voltages(run.best_u), settings.reads, final_inputs)
        return run.best_u, y_final, final_inputs, spread
    except (Exception, KeyboardInterrupt) as err:  # a lab driver can fail mid-run: keep what was measured
        run.interrupt = err if isinstance(err, KeyboardInterrupt) else None
        run.error = "interrupted (KeyboardInterrupt)" if run.interrupt else f"{type(err).__name__}: {err}"
        run.stop = "interrupted" if run.interrupt else "error"
        return run.best_u, run.best_y, None, None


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
