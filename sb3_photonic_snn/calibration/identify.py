"""Calibration of a device the package has no model of: identify a model from measurements, start
from it, refine in situ.  Through the backend protocol alone; no RL imports.

The model is separable: each control ``k`` moves the matrix along one fixed direction ``A_k`` by an
unknown response ``f_k(v_k)`` of its own voltage,

    W(v) = W0 + sum_k f_k(v_k) A_k,          f_k(mid_k) = 0,

which holds exactly for a weight bank with one control per weight (microrings, phase-change cells) and
for any device whose controls add their effects, and approximately for one with weak interactions
(crosstalk).  Identification sweeps one control at a time over ``levels`` voltages, the others at the
middle of their ranges: the changes of the measured matrix for control ``k`` are rank one, and their SVD
gives ``A_k`` and ``f_k`` at those voltages (made monotone; interpolated between them).  Cost:
``1 + controls * (levels - 1)`` matrices of ``n_inputs`` vectors each.

The start maximizes the model's cosine to the target over the responses' ranges, and maps each response
back to its voltage.  Then Gauss-Newton steps on the measured residual with the model's Jacobian, and
SPGD with the plateau stop, as after a characterized mesh start.
"""

from __future__ import annotations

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
    ``(levels[k], responses[k])`` (monotone), identified with ``n_measurements`` vectors.

    :param levels: (controls, P) the voltages probed per control, increasing.
    :param responses: (controls, P) ``f_k`` there, 0 at the middle, monotone.
    :param directions: (controls, out * in) the unit directions ``A_k``.
    :param base: the matrix with every control at its middle.
    :param mid: the middle voltages.
    :param n_measurements: vectors the identification measured.
    """

    levels: np.ndarray  # (controls, P) the voltages probed per control, increasing
    responses: np.ndarray  # (controls, P) f_k there (0 at the middle), monotone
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
        """The voltages whose responses are ``c`` (clipped to each response's range)."""
        out = []
        for value, lv, r in zip(c, self.levels, self.responses, strict=True):
            order = np.argsort(r, kind="stable")
            out.append(float(np.interp(value, r[order], lv[order])))
        return np.array(out)

    def slopes(self, v: np.ndarray) -> np.ndarray:
        """``f_k'(v_k)``: the slope of each response's segment at ``v_k``."""
        out = []
        for x, lv, r in zip(v, self.levels, self.responses, strict=True):
            i = int(np.clip(np.searchsorted(lv, x) - 1, 0, len(lv) - 2))
            out.append((r[i + 1] - r[i]) / (lv[i + 1] - lv[i]))
        return np.array(out)


def identify_separable(
    backend: PhotonicBackend, levels: int = 9, meter: Meter | None = None
) -> SeparableModel:
    """Sweep every control over ``levels`` voltages (the others at their middles) and fit the separable
    model (module docstring).  ``meter`` counts the measurements (a new one by default).

    :param backend: the device.
    :param levels: voltages per control, from the lower to the upper bound (>= 3; the middle included).
    :param meter: the measurement counter to use.
    """
    if levels < 3:
        raise ValueError(f"levels must be >= 3 (a response needs a shape), got {levels}")
    meter = meter if meter is not None else Meter(backend)
    lo, hi = (np.asarray(b, dtype=np.float64) for b in backend.voltage_bounds)
    mid = lo + 0.5 * (hi - lo)
    base = meter.matrix(mid)
    grid = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, levels)[None, :]
    directions, responses = [], []
    middle = levels // 2
    for k in range(len(mid)):
        grid[k, middle] = mid[k]
        changes = []
        for j in range(levels):
            if j == middle:
                changes.append(np.zeros(base.size))
                continue
            v = mid.copy()
            v[k] = grid[k, j]
            changes.append((meter.matrix(v) - base).ravel())
        u, s, vt = np.linalg.svd(np.array(changes), full_matrices=False)
        f, a = u[:, 0] * s[0], vt[0]
        if f[-1] < f[0]:  # a sign convention: each response rises with its voltage
            f, a = -f, -a
        directions.append(a)
        responses.append(_monotone(f - f[middle]))
    return SeparableModel(grid, np.array(responses), np.array(directions), base, mid, meter.count)


def _monotone(f: np.ndarray) -> np.ndarray:
    """The closest non-decreasing sequence in the simple sense: the running mean of the running max
    from the left and the running min from the right (noise can make a measured response dip)."""
    return 0.5 * (np.maximum.accumulate(f) + np.minimum.accumulate(f[::-1])[::-1])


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
    newton: int = 8,
    iterations: int = 300,
    seed: int = 0,
    **settings: Any,
) -> CalibrationResult:
    """Map ``target`` onto a backend with no known model (``init='identify'`` of
    :func:`~sb3_photonic_snn.calibration.calibrate`): identify the separable model (``levels`` voltages
    per control), start from its best setting, take ``newton`` Gauss-Newton steps on the measured
    residual, then SPGD (``iterations``, the refinement's small steps and the plateau stop; ``settings``
    go to :func:`~sb3_photonic_snn.calibration.spgd_calibrate`).  Every measurement counts.

    :param backend: the device.
    :param target: the matrix to realize, ``(n_outputs, n_inputs)``.
    :param levels: voltages per control in the identification.
    :param newton: Gauss-Newton steps on the measured residual.
    :param iterations: SPGD iterations at most (the plateau stop usually ends it first).
    :param seed: the seed of the start's restarts and of SPGD.
    :param settings: further ``spgd_calibrate`` settings.
    """
    t0 = time.perf_counter()
    check_backend(backend, measure=False)
    target = np.asarray(target, dtype=np.float64)
    if target.shape != (backend.n_outputs, backend.n_inputs):
        raise ValueError(f"target has shape {target.shape}, but the backend computes "
                         f"{(backend.n_outputs, backend.n_inputs)} (out, in)")  # fmt: skip
    meter = Meter(backend)
    model = identify_separable(backend, levels, meter)
    identified = meter.count
    v = model_start(model, target, seed=seed)
    v, history = _newton(meter, model, target, v, newton, backend.voltage_bounds)
    kwargs = {"delta": 0.02, "gain": 0.005, "plateau": 20, **settings}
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
        "newton": newton,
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
