"""Calibration of a device the package has no model of: identify a model from measurements, start
from it, refine in situ.  Through the backend protocol alone; no RL imports.

The model is separable: each control ``k`` moves the matrix along one fixed direction ``A_k`` by an
unknown response ``f_k(v_k)`` of its own voltage,

    W(v) = W0 + sum_k f_k(v_k) A_k,          f_k(mid_k) = 0,

which holds exactly for a weight bank with one control per weight (microrings, phase-change cells) and
for any device whose controls add their effects, and approximately for one with weak interactions
(crosstalk).  Identification sweeps one control at a time over ``levels`` voltages, the others at the
middle of their ranges: the changes of the measured matrix for control ``k`` are rank one, and their SVD
gives ``A_k`` and ``f_k`` at those voltages (a cubic Hermite interpolation between them, kept on a dense
grid).  Then up to ``refine`` more
voltages per control, each at the middle of the segment where the response moves most, until the
response there is what the interpolation predicted (within ``refine_tol`` of its range): a dip, a
resonance or a period shorter than the first grid gets the points it needs, a smooth response none.
Cost: ``1 + controls * (levels - 1 + refined)`` matrices of ``n_inputs`` vectors each.

A response need not be monotone (a ring's dip, a periodic phase): the start maximizes the model's cosine
to the target over each response's range of values, and maps each value back to a voltage that gives it
(the one nearest the middle, where several do).  Then Gauss-Newton steps on the measured residual with
the model's Jacobian, and SPGD with the plateau stop, as after a characterized mesh start.
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th

from sb3_photonic_snn.calibration.meter import Meter
from sb3_photonic_snn.calibration.result import CalibrationResult
from sb3_photonic_snn.calibration.spgd import spgd_calibrate
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.backend_checker import check_backend
from sb3_photonic_snn.photonics.programming import cosine_similarity, fit_gain


@dataclass
class SeparableModel:
    """``W(v) = base + sum_k f_k(v_k) directions[k]``, ``f_k`` piecewise linear through
    ``(levels[k], responses[k])``, identified with ``n_measurements`` vectors.

    :param levels: (controls, P) the voltages per control at which ``f_k`` is kept, increasing.
    :param responses: (controls, P) ``f_k`` there, 0 at the middle.
    :param directions: (controls, out * in) the unit directions ``A_k``.
    :param base: the matrix with every control at its middle.
    :param mid: the middle voltages.
    :param n_measurements: vectors the identification measured.
    """

    levels: np.ndarray  # (controls, P) the voltages at which f_k is kept, increasing
    responses: np.ndarray  # (controls, P) f_k there (0 at the middle)
    directions: np.ndarray  # (controls, out * in) A_k, unit norm
    base: np.ndarray  # (out, in) the matrix with every control at its middle
    mid: np.ndarray  # (controls,) the middle voltages
    n_measurements: int

    def features(self, v: np.ndarray) -> np.ndarray:
        return np.array(
            [np.interp(x, lv, r) for x, lv, r in zip(v, self.levels, self.responses, strict=True)]
        )

    def matrix(self, v: np.ndarray) -> np.ndarray:
        return self.base + (self.features(v) @ self.directions).reshape(self.base.shape)

    def voltages(self, c: np.ndarray) -> np.ndarray:
        """Voltages whose responses are ``c`` (each clipped to its response's range): on a response that
        is not monotone, of the voltages that give the value, the one nearest the middle."""
        return np.array(
            [
                _crossing(value, lv, r, m)
                for value, lv, r, m in zip(c, self.levels, self.responses, self.mid, strict=True)
            ]
        )

    def slopes(self, v: np.ndarray) -> np.ndarray:
        """``f_k'(v_k)``: the slope of each response's segment at ``v_k``."""
        out = []
        for x, lv, r in zip(v, self.levels, self.responses, strict=True):
            i = int(np.clip(np.searchsorted(lv, x) - 1, 0, len(lv) - 2))
            width = lv[i + 1] - lv[i]
            out.append((r[i + 1] - r[i]) / width if width > 0 else 0.0)
        return np.array(out)


def identify_separable(
    backend: PhotonicBackend,
    levels: int = 9,
    meter: Meter | None = None,
    refine: int = 8,
    refine_tol: float = 0.02,
) -> SeparableModel:
    """Sweep every control over ``levels`` voltages (the others at their middles), refine where the
    response moves most, and fit the separable model (module docstring).  ``meter`` counts the
    measurements (a new one by default).

    :param backend: the device.
    :param levels: voltages per control, from the lower to the upper bound (>= 3; the middle included).
    :param meter: the measurement counter to use.
    :param refine: more voltages per control at most, each halving the segment where the response moves
        most (0: the first grid only).
    :param refine_tol: a control's refinement ends once the response at a new voltage is within this
        fraction of its range of what the interpolation predicted.
    """
    if levels < 3:
        raise ValueError(f"levels must be >= 3 (a response needs a shape), got {levels}")
    if not (isinstance(refine, int) and refine >= 0):
        raise ValueError(f"refine must be an int >= 0, got {refine!r}")
    meter = meter if meter is not None else Meter(backend)
    lo, hi = (np.asarray(b, dtype=np.float64) for b in backend.voltage_bounds)
    mid = lo + 0.5 * (hi - lo)
    base = meter.matrix(mid)
    first = np.linspace(0.0, 1.0, levels)
    first[levels // 2] = 0.5
    sweeps = []
    for k in range(len(mid)):
        points = [float(lo[k] + (hi[k] - lo[k]) * t) for t in first]
        changes = [_change(meter, base, mid, k, x) for x in points]
        for _ in range(refine):
            x, predicted, f_range, direction = _next_point(points, changes)
            change = _change(meter, base, mid, k, x)
            at = bisect.bisect(points, x)
            points.insert(at, x)
            changes.insert(at, change)
            if abs(float(change @ direction) - predicted) <= refine_tol * f_range:
                break
        sweeps.append((np.array(points), np.array(changes)))
    directions, responses, grid = [], [], []
    for k, (points, changes) in enumerate(sweeps):
        f, a = _rank_one(changes)
        f = f - np.interp(mid[k], points, f)
        dense = np.linspace(lo[k], hi[k], DENSE)
        directions.append(a)
        grid.append(dense)
        responses.append(hermite(points, f, dense))
    return SeparableModel(np.array(grid), np.array(responses), np.array(directions), base, mid, meter.count)


DENSE = 257  # points per control at which the identified responses are kept (between them: linear)


def hermite(points: np.ndarray, values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The cubic Hermite interpolation of ``values`` at ``points`` (increasing, at least 3), evaluated at
    ``x``: the slope at each point that of the parabola through it and its neighbours (at the ends, through
    the last three), so a parabola comes back exact, and a smooth response (a dip, a period, a
    saturation) with an error falling as the cube of the spacing, where piecewise linear falls as its
    square."""
    points, values = np.asarray(points, dtype=np.float64), np.asarray(values, dtype=np.float64)
    h = np.diff(points)
    d = np.diff(values) / h
    m = np.empty_like(values)
    m[1:-1] = (d[1:] * h[:-1] + d[:-1] * h[1:]) / (h[:-1] + h[1:])
    # the ends: the slope of the parabola through the last three points
    m[0] = ((2 * h[0] + h[1]) * d[0] - h[0] * d[1]) / (h[0] + h[1])
    m[-1] = ((2 * h[-1] + h[-2]) * d[-1] - h[-1] * d[-2]) / (h[-1] + h[-2])
    i = np.clip(np.searchsorted(points, x, side="right") - 1, 0, len(h) - 1)
    t = (np.asarray(x, dtype=np.float64) - points[i]) / h[i]
    t2, t3 = t * t, t * t * t
    return (
        (2 * t3 - 3 * t2 + 1) * values[i]
        + (t3 - 2 * t2 + t) * h[i] * m[i]
        + (-2 * t3 + 3 * t2) * values[i + 1]
        + (t3 - t2) * h[i] * m[i + 1]
    )


def _change(meter: Meter, base: np.ndarray, mid: np.ndarray, k: int, x: float) -> np.ndarray:
    """The measured matrix with control ``k`` at ``x`` (the others at the middle) less the base."""
    if x == mid[k]:
        return np.zeros(base.size)
    v = mid.copy()
    v[k] = x
    return (meter.matrix(v) - base).ravel()


def _rank_one(changes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The response ``f`` (one value per row) and unit direction ``a`` with ``changes ~ f a^T``; the sign
    fixed so that ``f`` ends above where it starts."""
    u, s, vt = np.linalg.svd(changes, full_matrices=False)
    f, a = u[:, 0] * s[0], vt[0]
    if f[-1] < f[0]:
        f, a = -f, -a
    return f, a


def _next_point(points: list[float], changes: list[np.ndarray]) -> tuple[float, float, float, np.ndarray]:
    """Where to measure next on one control: the middle of the segment where the response moves most;
    with the interpolation's prediction there (:func:`hermite`), the response's range, and the direction
    it is read on."""
    f, a = _rank_one(np.array(changes))
    i = int(np.argmax(np.abs(np.diff(f))))
    x = 0.5 * (points[i] + points[i + 1])
    return x, float(hermite(np.array(points), f, np.array([x]))[0]), max(float(np.ptp(f)), 1e-300), a


def _crossing(value: float, levels: np.ndarray, response: np.ndarray, middle: float) -> float:
    """A voltage at which the piecewise-linear ``response`` takes ``value`` (clipped to its range), the one
    nearest ``middle`` where several do."""
    value = float(np.clip(value, response.min(), response.max()))
    found = []
    for i in range(len(levels) - 1):
        a, b = response[i], response[i + 1]
        if min(a, b) <= value <= max(a, b):
            t = 0.0 if a == b else (value - a) / (b - a)
            found.append(levels[i] + t * (levels[i + 1] - levels[i]))
    if not found:  # one point only
        return float(levels[int(np.argmin(np.abs(response - value)))])
    return float(min(found, key=lambda x: abs(x - middle)))


def model_start(model: SeparableModel, target: np.ndarray, restarts: int = 4, seed: int = 0) -> np.ndarray:
    """Voltages whose model matrix is closest in cosine to ``target``, each response within its range
    (L-BFGS on a sigmoid parametrization, from the middle and ``restarts - 1`` random starts)."""
    c_lo, c_hi = model.responses.min(1), model.responses.max(1)
    span = th.as_tensor(np.maximum(c_hi - c_lo, 1e-12))
    low = th.as_tensor(c_lo)
    a = th.as_tensor(model.directions)
    w0, t = th.as_tensor(model.base.ravel()), th.as_tensor(np.asarray(target, dtype=np.float64).ravel())
    rng = np.random.default_rng(seed)
    middle = np.clip((0.0 - c_lo) / np.maximum(c_hi - c_lo, 1e-12), 1e-3, 1 - 1e-3)  # f = 0: the first start
    z0 = np.log(middle / (1 - middle))
    best: tuple[float, np.ndarray] | None = None
    for r in range(restarts):
        z = th.tensor(z0 if r == 0 else rng.normal(0, 1.5, len(c_lo)), dtype=th.float64, requires_grad=True)
        opt = th.optim.LBFGS([z], max_iter=300, line_search_fn="strong_wolfe")

        def closure(z: th.Tensor = z, opt: th.optim.LBFGS = opt) -> th.Tensor:
            opt.zero_grad()
            w = w0 + (low + span * th.sigmoid(z)) @ a
            loss = 1.0 - (w @ t) / (w.norm() * t.norm() + 1e-300)
            loss.backward()
            return loss

        opt.step(closure)
        loss = float(closure().detach())
        if best is None or loss < best[0]:
            best = (loss, (low + span * th.sigmoid(z)).detach().numpy())
    assert best is not None
    return model.voltages(best[1])


def calibrate_identified(
    backend: PhotonicBackend,
    target: np.ndarray,
    levels: int = 9,
    refine: int = 8,
    newton: int = 8,
    iterations: int = 300,
    seed: int = 0,
    budget: int | None = None,
    **settings: Any,
) -> CalibrationResult:
    """Map ``target`` onto a backend with no known model (``init='identify'`` of
    :func:`~sb3_photonic_snn.calibration.calibrate`): identify the separable model (``levels`` voltages
    per control), start from its best setting, take ``newton`` Gauss-Newton steps on the measured
    residual, then SPGD (``iterations``, the refinement's small steps and the plateau stop; ``settings``
    go to :func:`~sb3_photonic_snn.calibration.spgd_calibrate`).  Every measurement counts.

    :param backend: the device.
    :param target: the matrix to realize, ``(n_outputs, n_inputs)``.
    :param levels: voltages per control in the identification's first grid.
    :param refine: more voltages per control at most, where the response moves most
        (:func:`identify_separable`).
    :param newton: Gauss-Newton steps on the measured residual.
    :param iterations: SPGD iterations at most (the plateau stop usually ends it first).
    :param seed: the seed of the start's restarts and of SPGD.
    :param budget: input vectors the whole calibration may send (a lab's instrument time): SPGD gets
        the iterations that fit after the identification and the Newton steps (at least one); None: the
        plateau stop alone ends it.
    :param settings: further ``spgd_calibrate`` settings.
    """
    t0 = time.perf_counter()
    check_backend(backend, measure=False)
    target = np.asarray(target, dtype=np.float64)
    if target.shape != (backend.n_outputs, backend.n_inputs):
        raise ValueError(f"target has shape {target.shape}, but the backend computes "
                         f"{(backend.n_outputs, backend.n_inputs)} (out, in)")  # fmt: skip
    meter = Meter(backend)
    model = identify_separable(backend, levels, meter, refine)
    identified = meter.count
    v = model_start(model, target, seed=seed)
    v, history = _newton(meter, model, target, v, newton, backend.voltage_bounds)
    kwargs = {"delta": 0.02, "gain": 0.005, "plateau": 20, **settings}
    if budget is not None:  # an SPGD iteration reads two matrices; the final reading `reads` more
        n, reads = backend.n_inputs, int(kwargs.get("reads", 16))
        iterations = max(1, min(iterations, (budget - meter.count - reads * n - n) // (2 * n)))
    result = spgd_calibrate(backend, target, iterations=iterations, init=v, seed=seed, **kwargs)
    pre = meter.count
    result.n_measurements += pre
    result.measurements_history = [m for _, m in history] + [pre + m for m in result.measurements_history]
    result.cosine_history = [c for c, _ in history] + result.cosine_history
    result.nmse_history = [1 - c * c for c, _ in history] + result.nmse_history
    result.settings = {
        **result.settings,
        "init": "identify",
        "levels": levels,
        "refine": refine,
        "newton": newton,
        "budget": budget,
        "identification_measurements": identified,
    }
    result.wall_time_s = time.perf_counter() - t0
    return result


def _newton(
    meter: Meter, model: SeparableModel, target: np.ndarray, v: np.ndarray, steps: int, bounds: Any
) -> tuple[np.ndarray, list[tuple[float, int]]]:
    """Damped Gauss-Newton on ``|g M(v) - W|^2`` with ``M`` measured and the model's Jacobian; a step is
    kept only when the measured cosine improves.  Returns the voltages and (cosine, count) per step."""
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    measured = meter.matrix(v)
    cos = cosine_similarity(measured, target)
    history = [(cos, meter.count)]
    for _ in range(steps):
        g = fit_gain(measured, target)
        jac = g * model.directions.T * model.slopes(v)[None, :]  # (out*in, controls), d(g M)/dv
        residual = (g * measured - target).ravel()
        normal = jac.T @ jac
        normal[np.diag_indices_from(normal)] += 1e-3 * max(float(np.trace(normal)), 1e-300) / len(v)
        step = -np.linalg.solve(normal, jac.T @ residual)
        tried = []
        for scale in (1.0, 0.5):
            point = np.clip(v + scale * step, lo, hi)
            m = meter.matrix(point)
            tried.append((cosine_similarity(m, target), point, m))
        best = max(tried, key=lambda t: t[0])
        if best[0] > cos:
            cos, v, measured = best
        history.append((cos, meter.count))
        if math.isclose(cos, 1.0, abs_tol=1e-9):
            break
    return v, history
