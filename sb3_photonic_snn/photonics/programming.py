"""Analytic programming of an ideal chip, and the expressivity ceiling of each topology.

``program(W, topology)`` returns ideal phases ``p`` and a gain ``g`` with ``g * topology.ideal_matrix(p)``
as close to ``W`` as the topology allows: exact for ``svd`` (SVD + Clements), a fit for ``paper``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_photonic_snn.photonics.clements import clements_decompose
from sb3_photonic_snn.photonics.mesh import Topology


def cosine_similarity(a: np.ndarray | th.Tensor, b: np.ndarray | th.Tensor) -> float:
    """``<A, B> / (|A|_F |B|_F)`` over all entries (the paper's fidelity measure).

    :param a: a matrix (or any array).
    :param b: another, of the same size.
    :return: the cosine; 0 when either is all zeros.
    """
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    denom = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / denom) if denom > 0 else 0.0


def fit_gain(measured: np.ndarray, target: np.ndarray) -> float:
    """Least-squares scalar ``g`` minimizing ``|g M - W|_F``.

    :param measured: ``M``.
    :param target: ``W``, of the same shape.
    :return: ``g`` (0 when ``M`` is all zeros).
    """
    m = np.asarray(measured, dtype=np.float64).ravel()
    mm = float(m @ m)
    return float(m @ np.asarray(target, dtype=np.float64).ravel() / mm) if mm > 0 else 0.0


@dataclass
class Programmed:
    """Ideal phases (per control, in [0, 4 pi)) and the gain that realize a target on an ideal chip."""

    phases: np.ndarray
    gain: float
    cosine: float


def _check_target(w: np.ndarray, topo: Topology) -> np.ndarray:
    w = np.asarray(w, dtype=np.float64)
    if w.shape != (topo.n, topo.n):
        raise ValueError(f"target must have shape ({topo.n}, {topo.n}) for this chip, got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("target matrix has non-finite entries")
    if not np.any(w):
        raise ValueError("target matrix is all zeros")
    return w


def _atten_phases(values: np.ndarray) -> np.ndarray:
    return 2 * np.arccos(np.clip(values, -1.0, 1.0))


def program_svd(w: np.ndarray, topo: Topology) -> Programmed:
    u, s, vt = np.linalg.svd(w)
    ph_v, d_v = clements_decompose(vt, signs_at="output")
    ph_u, d_u = clements_decompose(u, signs_at="input")
    gain = float(s[0])
    atten = d_u * (s / gain) * d_v
    phases = np.concatenate([ph_v, ph_u, _atten_phases(atten)])
    return Programmed(phases, gain, cosine_similarity(gain * topo.ideal_matrix(th.as_tensor(phases)), w))


def _best_rows(w: th.Tensor, block: th.Tensor, mask: th.Tensor | None = None) -> th.Tensor:
    """Row scales d minimizing |W - diag(d) B| (then cos(W, diag(d) B) is maximal for that B), over the
    entries of ``mask`` when given (a row with none gets 0)."""
    if mask is not None:
        block = block * mask
    return (w * block).sum(1) / (block * block).sum(1).clamp_min(1e-300)


def _fit_from(
    o0: th.Tensor, wt: th.Tensor, iterations: int, brightness: float, mask: th.Tensor | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One L-BFGS run on O = O0 expm(A - A^T), returning O and the row scales (the fit on the entries
    of ``mask`` when given: the others are free)."""
    n = wt.shape[0]
    wn = wt / wt.norm()
    # the Frobenius norm of n x c columns of an orthogonal matrix is at most sqrt(c)
    full = math.sqrt(n if mask is None else min(int(mask.any(1).sum()), int(mask.any(0).sum())))
    a = th.zeros(n + 1, n + 1, dtype=th.float64, requires_grad=True)
    opt = th.optim.LBFGS(
        [a],
        lr=1.0,
        max_iter=iterations,
        tolerance_grad=1e-12,
        tolerance_change=1e-14,
        history_size=20,
        line_search_fn="strong_wolfe",
    )

    def closure() -> th.Tensor:
        opt.zero_grad()
        block = (o0 @ th.linalg.matrix_exp(a - a.T))[:n, :n]
        d = _best_rows(wt, block, mask)
        approx = d[:, None] * block
        fitted = approx if mask is None else approx * mask
        loss = -(wn * fitted).sum() / fitted.norm()
        # Row scales fix only direction; keep the realized matrix large (attenuators d / max|d| not
        # tiny), or the chip's output drowns in read noise.  Smooth max via an 8-norm.
        # With a mask, the light that counts is what the used inputs bring to the used outputs: a fit
        # that sends it out of the block and pads with a bright rest would leave the layer dark.
        atten = d / d.abs().pow(8).sum().pow(1 / 8)
        lit = atten[:, None] * (block if mask is None else block * mask)
        loss = loss + brightness * (1 - lit.norm() / full)
        loss.backward()
        return loss

    opt.step(closure)
    with th.no_grad():
        o = o0 @ th.linalg.matrix_exp(a - a.T)
        return o.numpy(), _best_rows(wt, o[:n, :n], mask).numpy()


def fit_paper(
    w: np.ndarray,
    n: int,
    restarts: int = 3,
    iterations: int = 300,
    seed: int = 0,
    brightness: float = 0.02,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Best ``O`` in O(n+1) and row scales ``d`` for ``W ~ diag(d) O[:n, :n]``, by L-BFGS on the
    orthogonal group (``O = O0 expm(A - A^T)``), from a polar-decomposition start and random ones.

    ``brightness`` weights a small penalty that keeps the programmed matrix bright (see the loss).
    ``mask`` (booleans of ``w``'s shape): fit those entries only, the others are free (the padding of an
    edge tile); the cosine returned is then over the masked entries."""
    m = None if mask is None else th.as_tensor(np.asarray(mask, dtype=np.float64))
    wt = th.as_tensor(w if mask is None else np.where(mask, w, 0.0), dtype=th.float64)
    gen = np.random.default_rng(seed)
    u, _, vt = np.linalg.svd(wt.numpy())
    starts = [np.eye(n + 1)]
    starts[0][:n, :n] = u @ vt
    for _ in range(restarts - 1):
        q, _ = np.linalg.qr(gen.normal(size=(n + 1, n + 1)))
        starts.append(q)
    best = (-2.0, None, None)
    keep = np.ones(np.shape(w), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    for o0 in starts:
        o, d = _fit_from(th.as_tensor(o0), wt, iterations, brightness, m)
        cos = cosine_similarity((d[:, None] * o[:n, :n])[keep], np.asarray(w)[keep])
        if cos > best[0]:
            best = (cos, o, d)
    cos, o, d = best
    # re-orthogonalize against round-off before the exact decomposition
    uo, _, vo = np.linalg.svd(o)
    return uo @ vo, d, cos


def program_paper(w: np.ndarray, topo: Topology, **fit_kwargs) -> Programmed:
    n = topo.n
    o, d, _ = fit_paper(w, n, **fit_kwargs)
    ph, signs = clements_decompose(o, signs_at="output")
    gain = float(np.abs(d).max())
    atten = signs[:n] * d / gain
    phases = np.concatenate([ph, _atten_phases(atten)])
    return Programmed(phases, gain, cosine_similarity(gain * topo.ideal_matrix(th.as_tensor(phases)), w))


def program(w: np.ndarray, topology: Topology | str, **fit_kwargs) -> Programmed:
    """Ideal phases and gain for target ``w`` on a chip of this topology (see module docstring).

    :param w: the N x N target.
    :param topology: a :class:`Topology` or its name.
    :param fit_kwargs: the paper topology's fit settings (``restarts``, ``iterations``, ``seed``).
    :return: the phases, the gain and the ideal cosine.
    """
    topo = Topology.build(topology, np.asarray(w).shape[0]) if isinstance(topology, str) else topology
    w = _check_target(w, topo)
    return program_svd(w, topo) if topo.name == "svd" else program_paper(w, topo, **fit_kwargs)


def expressivity_ceiling(w: np.ndarray, topology: Topology | str, **fit_kwargs) -> float:
    """Best cosine similarity to ``w`` that any setting of this topology reaches on an ideal chip.

    1 for ``svd``; for ``paper`` the optimum of the fit (a lower bound on the true ceiling, found from
    several starts).

    :param w: the N x N target.
    :param topology: a :class:`Topology` or its name.
    :param fit_kwargs: the paper topology's fit settings.
    """
    topo = Topology.build(topology, np.asarray(w).shape[0]) if isinstance(topology, str) else topology
    w = _check_target(w, topo)
    if topo.name == "svd":
        return 1.0
    return fit_paper(w, topo.n, **{"brightness": 0.0, **fit_kwargs})[2]
