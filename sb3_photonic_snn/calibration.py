"""In-situ mapping of a weight matrix onto a chip: SPGD over the shifter settings, with optional
coordinate sweeps and a model-based start.

Everything here talks to the chip only through :class:`~sb3_photonic_snn.photonics.PhotonicBackend`
(``set_voltages``, ``measure``, bounds).  Two optional extras are used when the backend offers them or
the caller passes them: ``phase_law`` (the datasheet V-to-phase law, so the search runs in phase units)
and ``topology`` (the mesh design, for ``init='model'``).  Cost is counted in measurements: one input
vector sent through the chip and read out.

No RL imports here.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_photonic_snn.characterization import Characterization, characterize_offsets
from sb3_photonic_snn.photonics.chip import PhaseLaw, PhotonicBackend
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.photonics.programming import cosine_similarity, fit_gain, program

PROBES = ("basis", "data")
INITS = ("random", "model")
OBJECTIVES = ("cosine", "nmse")
PERIOD = 4 * math.pi  # one full turn of an MZI's rotation angle theta/2

ProgressFn = Callable[[int, float, int], Any]


@dataclass
class CalibrationResult:
    """What a calibration produced; ``save``/``load`` use CSV, JSON and .npy only."""

    voltages: np.ndarray
    equivalent: np.ndarray  # gain * measured matrix, (out, in)
    gain: float
    cosine: float  # of the final, freshly measured matrix
    cosine_history: list[float]
    nmse_history: list[float]
    measurements_history: list[int]
    n_measurements: int
    wall_time_s: float
    seed: int
    backend: dict[str, Any]
    settings: dict[str, Any] = field(default_factory=dict)
    error: str | None = None

    @property
    def nmse(self) -> float:
        return float(1.0 - self.cosine**2)

    def summary(self) -> dict[str, Any]:
        return {
            "cosine": self.cosine,
            "nmse": self.nmse,
            "gain": self.gain,
            "n_measurements": self.n_measurements,
            "iterations": len(self.cosine_history),
            "wall_time_s": self.wall_time_s,
            "error": self.error,
        }

    def to_json(self) -> dict[str, Any]:
        """Everything but the two arrays, JSON-ready."""
        return {
            "format": "sb3_photonic_snn.calibration/1",
            "gain": self.gain,
            "cosine": self.cosine,
            "cosine_history": self.cosine_history,
            "nmse_history": self.nmse_history,
            "measurements_history": self.measurements_history,
            "n_measurements": self.n_measurements,
            "wall_time_s": self.wall_time_s,
            "seed": self.seed,
            "backend": self.backend,
            "settings": self.settings,
            "error": self.error,
        }

    @staticmethod
    def from_json(payload: dict[str, Any], voltages: np.ndarray, equivalent: np.ndarray) -> CalibrationResult:
        """Inverse of :meth:`to_json`; raises ValueError on missing or malformed fields."""
        try:
            return CalibrationResult(
                voltages=np.asarray(voltages, dtype=np.float64),
                equivalent=np.asarray(equivalent, dtype=np.float64),
                gain=float(payload["gain"]),
                cosine=float(payload["cosine"]),
                cosine_history=[float(x) for x in payload["cosine_history"]],
                nmse_history=[float(x) for x in payload["nmse_history"]],
                measurements_history=[int(x) for x in payload["measurements_history"]],
                n_measurements=int(payload["n_measurements"]),
                wall_time_s=float(payload["wall_time_s"]),
                seed=int(payload["seed"]),
                backend=dict(payload["backend"]),
                settings=dict(payload.get("settings", {})),
                error=payload.get("error"),
            )
        except (KeyError, ValueError, TypeError) as err:
            raise ValueError(f"malformed calibration record: {err!r}") from err

    def save(self, directory: str | Path) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        with open(d / "voltages.csv", "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["control", "voltage_v"])
            writer.writerows((i, repr(float(v))) for i, v in enumerate(self.voltages))
        np.save(d / "equivalent.npy", np.asarray(self.equivalent, dtype=np.float64), allow_pickle=False)
        (d / "result.json").write_text(json.dumps(self.to_json(), indent=1))
        return d

    @staticmethod
    def load(directory: str | Path) -> CalibrationResult:
        d = Path(directory)
        for name in ("voltages.csv", "result.json", "equivalent.npy"):
            if not (d / name).is_file():
                raise FileNotFoundError(f"calibration directory {d} has no {name}")
        try:
            payload = json.loads((d / "result.json").read_text())
            with open(d / "voltages.csv", newline="") as f:
                rows = list(csv.reader(f))[1:]
            voltages = np.array([float(r[1]) for r in rows])
            equivalent = np.load(d / "equivalent.npy", allow_pickle=False)
            return CalibrationResult.from_json(payload, voltages, equivalent)
        except (ValueError, IndexError) as err:
            raise ValueError(f"corrupt calibration files in {d}: {err}") from err


class _Probe:
    """Measures the chip against the target with a fixed set of inputs, counting measurements."""

    def __init__(self, backend: PhotonicBackend, target: np.ndarray, inputs: np.ndarray | None) -> None:
        self.backend = backend
        self.basis = inputs is None
        self.inputs = np.eye(backend.n_inputs) if inputs is None else inputs
        self.reference = self.inputs @ target.T  # what the outputs should be, up to the gain
        self.count = 0

    def readout(self, voltages: np.ndarray) -> np.ndarray:
        self.backend.set_voltages(voltages)
        y = np.asarray(self.backend.measure(self.inputs), dtype=np.float64)
        self.count += self.inputs.shape[0]
        return y

    def cosine(self, voltages: np.ndarray) -> tuple[float, np.ndarray]:
        y = self.readout(voltages)
        return cosine_similarity(y, self.reference), y


class _Coordinates:
    """Maps the search variables to voltages: drive phases (radians) when a law is known, else volts."""

    def __init__(self, backend: PhotonicBackend, law: PhaseLaw | None, delta: float) -> None:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in backend.voltage_bounds)
        self.law = law
        self.lo, self.hi = (lo, hi) if law is None else (law.phase(lo), law.phase(hi))
        if np.any(self.hi - self.lo <= 2 * delta):
            raise ValueError(f"perturbation delta={delta} does not fit inside the control range")
        self.periodic = law is not None and bool(np.all(self.hi - self.lo >= PERIOD))

    def voltages(self, u: np.ndarray) -> np.ndarray:
        if self.law is None:
            return u
        v = self.law.voltage(np.maximum(u, 0.0))
        lo, hi = self.law.voltage(self.lo), self.law.voltage(self.hi)
        return np.clip(v, lo, hi)  # round-off only: u already lies inside

    def from_voltages(self, v: np.ndarray) -> np.ndarray:
        return v if self.law is None else self.law.phase(v)

    def keep_inside(self, u: np.ndarray, margin: float) -> np.ndarray:
        """Fold by the 4 pi period where the range allows it, then clip, so u +- margin stays in bounds."""
        lo, hi = self.lo + margin, self.hi - margin
        if self.periodic:
            u = np.where(u < lo, u + PERIOD, u)
            u = np.where(u > hi, u - PERIOD, u)
        return np.clip(u, lo, hi)


def _harmonics(x: np.ndarray, order: int) -> np.ndarray:
    """Columns 1, cos kx, sin kx for k = 1..order: the basis of a sinusoid up to that harmonic."""
    cols = [np.ones_like(x)]
    for k in range(1, order + 1):
        cols += [np.cos(k * x), np.sin(k * x)]
    return np.stack(cols, 1)


def _sweep_control(
    probe: _Probe, coords: _Coordinates, u: np.ndarray, k: int, points: int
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


def _pick_table(
    tables: list[np.ndarray],
    backend: PhotonicBackend,
    meter: _Probe,
    coords: _Coordinates,
    rng: np.random.Generator,
    target: np.ndarray,
    topology: Topology | None,
    delta: float,
) -> np.ndarray:
    """The offset table whose model start measures best on this target (one probe set per table)."""
    if len(tables) == 1:
        return tables[0]
    scores = []
    for table in tables:
        start = _initial("model", backend, target, coords, rng, topology, table)
        scores.append(meter.cosine(coords.voltages(coords.keep_inside(start, delta)))[0])
    return tables[int(np.argmax(scores))]


def _model_jacobian(topology: Topology, phases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ideal model's matrix at ``phases`` and its Jacobian, (out*in, n_controls)."""
    import torch as th  # the differentiable model lives in torch; imported here, used only here

    p = th.as_tensor(phases, dtype=th.float64)
    jac = th.autograd.functional.jacobian(topology.ideal_matrix, p, vectorize=True)
    return topology.ideal_matrix(p).detach().numpy(), jac.reshape(-1, p.numel()).numpy()


def _newton_step(
    topology: Topology, phases: np.ndarray, measured: np.ndarray, target: np.ndarray, damping: float
) -> np.ndarray:
    """One damped Gauss-Newton step on ``|g M - W|^2``: the residual is measured, the Jacobian is the
    ideal model's at the estimated phases (free: no measurements).  Near the answer the model's Jacobian
    is close to the chip's (split errors, crosstalk and loss perturb it by a few percent), so each step
    removes most of the remaining error for one matrix measurement."""
    ideal, jac = _model_jacobian(topology, phases)
    jac = jac * fit_gain(ideal, target)
    residual = (fit_gain(measured, target) * measured - target).ravel()
    normal = jac.T @ jac
    normal[np.diag_indices_from(normal)] += damping * np.trace(normal) / len(phases)
    return -np.linalg.solve(normal, jac.T @ residual)


def spgd_calibrate(
    backend: PhotonicBackend,
    target: np.ndarray,
    iterations: int = 1000,
    delta: float | None = None,
    gain: float | None = None,
    probe: str = "basis",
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
) -> CalibrationResult:
    """Map ``target`` (n_outputs x n_inputs) onto ``backend``.

    Each SPGD iteration perturbs every control at once by a random +-delta, measures the objective at
    ``u + du`` and ``u - du`` and steps ``u`` against ``(J+ - J-) du`` with Adam moments and a step
    that anneals linearly to 10 % (``optimizer='adam'``), or a 1/sqrt(t) decaying gain (``'decay'``).
    ``delta`` and ``gain`` are in radians of drive
    phase when a phase law is known, else in volts; by default 0.05 and 0.05, and 0.02 and 0.005 from a
    model start with an offset table (a refinement: large perturbations of all controls at once hide
    the small gradient near the optimum).

    ``init='model'`` programs the ideal-model solution for the backend's topology, using ``offsets`` (a
    per-control phase-offset table from a characterization, radians; ``'characterize'`` measures one
    first through the protocol, :func:`~sb3_photonic_snn.characterization.characterize_offsets`, either
    topology, its measurements counted in the result; or a :class:`Characterization` already measured on
    this chip, counted the same way, which may also go with explicit ``init`` voltages that the caller
    derived from it) or zero offsets if none, then
    ``sweeps`` passes of coordinate-wise exact minimization correct it in situ
    (default 2 for 'model' without an offset table, else 0; each control costs ``sweep_points`` probes;
    near the optimum read noise makes sweeps lose more than they gain).  ``init='random'``
    with ``sweeps=0`` is the paper's procedure.

    ``newton`` steps of model-based Gauss-Newton follow a model start (default 8 with an offset table,
    else 0): the chip's matrix is measured, the ideal model at the estimated phases (drive + offsets)
    supplies the Jacobian, and a damped step (tried at full and half length: 2 matrix measurements) is
    kept when it improves the similarity.  It needs offsets good to a fraction of a radian; from a wrong
    table the model's Jacobian points nowhere useful, which is why it is off without one.

    ``probe='basis'`` measures the N unit inputs; ``probe='data'`` sends ``probe_inputs`` (the layer's real
    input spikes) and compares outputs.  Stops early when the objective (1 - cos, or the gain-fitted
    NMSE = 1 - cos^2) falls below ``tol``.  If the backend raises, the best result measured so far is
    returned with the error recorded.
    """
    t_start = time.perf_counter()
    target = np.asarray(target, dtype=np.float64)
    from_model = isinstance(init, str) and init == "model"
    characterize = isinstance(offsets, str)
    if characterize and offsets != "characterize":
        raise ValueError(f"offsets must be an array or 'characterize', got {offsets!r}")
    if characterize and not from_model:
        raise ValueError("offsets='characterize' needs init='model'")
    if isinstance(offsets, Characterization) and isinstance(init, str) and init == "random":
        raise ValueError("a characterization is of no use to init='random'; use init='model'")
    # refinement steps only where the start is near the answer: a model start with an offset table
    refine = from_model and offsets is not None
    delta = (0.02 if refine else 0.05) if delta is None else delta
    gain = (0.005 if refine else 0.05) if gain is None else gain
    _validate(backend, target, iterations, delta, gain, probe, probe_inputs, init, objective, optimizer)
    phase_law = phase_law if phase_law is not None else getattr(backend, "phase_law", None)
    topology = topology if topology is not None else getattr(backend, "topology", None)
    found = offsets if isinstance(offsets, Characterization) else None
    if characterize:
        found = characterize_offsets(backend, topology, phase_law, seed=seed)
    coords = _Coordinates(backend, phase_law, delta)
    inputs = None if probe == "basis" else np.asarray(probe_inputs, dtype=np.float64)
    meter = _Probe(backend, target, inputs)
    rng = np.random.default_rng(seed)
    if found is not None:  # every measurement of the characterization counts
        meter.count = found.n_measurements
        if from_model:  # explicit voltages were programmed with the table by the caller: only counted here
            offsets = _pick_table(found.candidates, backend, meter, coords, rng, target, topology, delta)
    if sweeps is None:
        sweeps = 2 if (from_model and offsets is None) else 0
    if newton is None:
        newton = 8 if refine else 0
    if not (isinstance(newton, int | np.integer) and newton >= 0):
        raise ValueError(f"newton must be an int >= 0, got {newton!r}")
    if newton and not from_model:
        raise ValueError("newton steps need init='model' (they use the chip's ideal model)")
    u = coords.keep_inside(_initial(init, backend, target, coords, rng, topology, offsets), delta)

    def loss(cos: float) -> float:
        return 1.0 - cos if objective == "cosine" else 1.0 - cos * abs(cos)

    cos_hist: list[float] = []
    nmse_hist: list[float] = []
    meas_hist: list[int] = []
    best = {"cos": -2.0, "u": u.copy(), "y": None}

    def note(cos: float, point: np.ndarray, y: np.ndarray) -> None:
        if cos > best["cos"]:
            best.update(cos=cos, u=point.copy(), y=y)

    def record(cos: float) -> None:
        cos_hist.append(cos)
        nmse_hist.append(1.0 - cos * cos)
        meas_hist.append(meter.count)

    error = None
    m = np.zeros_like(u)
    v2 = np.zeros_like(u)
    try:
        cos_now, y_now = meter.cosine(coords.voltages(u))
        note(cos_now, u, y_now)
        record(cos_now)
        for _ in range(sweeps):
            for k in rng.permutation(len(u)):
                u, seen = _sweep_control(meter, coords, u, int(k), sweep_points)
                for cos, point, y in seen:
                    note(cos, point, y)
            u = coords.keep_inside(u, delta)
            cos_now, y_now = meter.cosine(coords.voltages(u))
            note(cos_now, u, y_now)
            record(cos_now)
            if progress is not None:
                progress(len(cos_hist) - 1, cos_now, meter.count)
        if newton:
            table = np.zeros_like(u) if offsets is None else np.asarray(offsets, dtype=np.float64)
            for _ in range(newton):  # starts from the last measurement at u (no extra probe)
                step = _newton_step(topology, u + table, _as_matrix(meter, y_now), target, damping=1e-3)
                tried = []
                for scale in (1.0, 0.5):
                    point = coords.keep_inside(u + scale * step, delta)
                    cos_try, y_try = meter.cosine(coords.voltages(point))
                    note(cos_try, point, y_try)
                    tried.append((cos_try, point, y_try))
                cos_try, point, y_try = max(tried, key=lambda t: t[0])
                if cos_try > cos_now:
                    u, cos_now, y_now = point, cos_try, y_try
                record(cos_now)
                if progress is not None:
                    progress(len(cos_hist) - 1, cos_now, meter.count)
            u = best["u"].copy()
        for it in range(1, iterations + 1):
            s = rng.choice((-1.0, 1.0), size=u.shape)
            up, down = coords.keep_inside(u + delta * s, 0.0), coords.keep_inside(u - delta * s, 0.0)
            cos_p, y_p = meter.cosine(coords.voltages(up))
            cos_m, y_m = meter.cosine(coords.voltages(down))
            note(cos_p, up, y_p)
            note(cos_m, down, y_m)
            grad = (loss(cos_p) - loss(cos_m)) / (2 * delta) * s
            if optimizer == "adam":
                m = 0.9 * m + 0.1 * grad
                v2 = 0.999 * v2 + 0.001 * grad * grad
                # Adam moments; the step anneals linearly to 10 % so the end settles instead of jittering
                lr = gain * (1.0 - 0.9 * (it - 1) / max(iterations - 1, 1))
                step = lr * (m / (1 - 0.9**it)) / (np.sqrt(v2 / (1 - 0.999**it)) + 1e-8)
            else:
                step = gain / math.sqrt(it) * grad
            u = coords.keep_inside(u - step, delta)
            record(0.5 * (cos_p + cos_m))
            if progress is not None:
                progress(len(cos_hist) - 1, cos_hist[-1], meter.count)
            if tol is not None and loss(best["cos"]) < tol:
                break
        final_u = best["u"]
        cos_final, y_final = meter.cosine(coords.voltages(final_u))  # a fresh look at the chosen setting
    except Exception as err:  # a lab driver can fail mid-run: keep what was measured
        error = f"{type(err).__name__}: {err}"
        final_u, y_final = best["u"], best["y"]
        cos_final = best["cos"]
    measured = _as_matrix(meter, y_final) if y_final is not None else np.zeros_like(target)
    g = fit_gain(measured, target)
    if y_final is not None and not meter.basis:
        cos_final = cosine_similarity(measured, target)
    return CalibrationResult(
        voltages=coords.voltages(final_u),
        equivalent=g * measured,
        gain=g,
        cosine=float(cos_final) if y_final is not None else float("nan"),
        cosine_history=cos_hist,
        nmse_history=nmse_hist,
        measurements_history=meas_hist,
        n_measurements=meter.count,
        wall_time_s=time.perf_counter() - t_start,
        seed=seed,
        backend=describe_backend(backend),
        settings=dict(
            iterations=iterations,
            delta=delta,
            gain=gain,
            probe=probe,
            init=init if isinstance(init, str) else "explicit",
            objective=objective,
            sweeps=sweeps,
            sweep_points=sweep_points,
            newton=newton,
            characterization_measurements=0 if found is None else found.n_measurements,
            optimizer=optimizer,
            tol=tol,
            units="rad" if phase_law is not None else "V",
        ),
        error=error,
    )


def _as_matrix(meter: _Probe, y: np.ndarray) -> np.ndarray:
    """The measured matrix (out, in): straight from a basis probe, by least squares from data."""
    if meter.basis:
        return y.T.copy()
    return np.linalg.lstsq(meter.inputs, y, rcond=None)[0].T


def describe_backend(backend: PhotonicBackend) -> dict[str, Any]:
    """A JSON-ready description: the backend's own ``describe()`` if it has one, else its sizes."""
    describe = getattr(backend, "describe", None)
    if callable(describe):
        return dict(describe())
    return {
        "backend": type(backend).__name__,
        "n_inputs": backend.n_inputs,
        "n_outputs": backend.n_outputs,
        "n_controls": backend.n_controls,
    }


def _initial(
    init: str | np.ndarray,
    backend: PhotonicBackend,
    target: np.ndarray,
    coords: _Coordinates,
    rng: np.random.Generator,
    topology: Topology | None,
    offsets: np.ndarray | None,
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
    phases = program(target, topology).phases
    if offsets is not None:
        offsets = np.asarray(offsets, dtype=np.float64)
        if offsets.shape != phases.shape or not np.all(np.isfinite(offsets)):
            raise ValueError(f"offsets must be a finite array of {phases.size} phases (rad)")
        phases = phases - offsets
    return np.mod(phases - coords.lo, PERIOD) + coords.lo


def _validate(
    backend, target, iterations, delta, gain, probe, probe_inputs, init, objective, optimizer
) -> None:
    expected = (backend.n_outputs, backend.n_inputs)
    if target.shape != expected:
        raise ValueError(f"target has shape {target.shape}, but the backend computes {expected} (out, in)")
    if not np.all(np.isfinite(target)):
        raise ValueError("target has non-finite entries")
    if not np.any(target):
        raise ValueError("target is all zeros: nothing to map")
    if not (isinstance(iterations, int | np.integer) and iterations >= 1):
        raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
    if not delta > 0 or not gain > 0:
        raise ValueError(f"delta and gain must be > 0, got delta={delta}, gain={gain}")
    if probe not in PROBES:
        raise ValueError(f"unknown probe {probe!r}; choose one of {PROBES}")
    if probe == "data":
        if probe_inputs is None:
            raise ValueError("probe='data' needs probe_inputs, the layer's real inputs (k, n_inputs)")
        x = np.asarray(probe_inputs, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != backend.n_inputs or not np.all(np.isfinite(x)):
            raise ValueError(f"probe_inputs must be a finite (k, {backend.n_inputs}) array, got {x.shape}")
    if isinstance(init, str) and init not in INITS:
        raise ValueError(f"unknown init {init!r}; choose one of {INITS} or pass voltages")
    if not isinstance(init, str) and np.asarray(init).shape != (backend.n_controls,):
        raise ValueError(f"explicit init needs {backend.n_controls} voltages, got {np.asarray(init).shape}")
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; choose one of {OBJECTIVES}")
    if optimizer not in ("adam", "decay"):
        raise ValueError(f"unknown optimizer {optimizer!r}; choose 'adam' or 'decay'")
