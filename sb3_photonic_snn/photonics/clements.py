"""Exact programming of a real orthogonal matrix onto a rectangular mesh: the real Clements
decomposition.  No RL imports."""

from __future__ import annotations

import math

import numpy as np

from sb3_photonic_snn.photonics.mesh import MeshLayout


def _givens(theta: float) -> np.ndarray:
    c, s = math.cos(theta / 2), math.sin(theta / 2)
    return np.array([[c, -s], [s, c]])


def clements_decompose(orth: np.ndarray, signs_at: str = "output") -> tuple[np.ndarray, np.ndarray]:
    """Mesh phases and signs with ``orth == diag(signs) @ mesh(phases)`` (or ``mesh(phases) @ diag(signs)``
    with ``signs_at="input"``), the mesh being :meth:`MeshLayout.rectangular` and phases in [0, 4 pi).

    Real version of Clements et al. (2016): null the lower triangle by alternating column and row
    rotations.  What is left is a +-1 diagonal ``D``; it passes through a rotation at the cost of negating
    that rotation's angle where the two signs differ, so it can be moved to either end of the mesh, where
    the chip's signed attenuators absorb it.

    :param orth: a real orthogonal N x N matrix.
    :param signs_at: where the +-1 diagonal ends up: ``"output"`` or ``"input"``.
    :return: the mesh phases (one per MZI) and the signs.
    """
    if signs_at not in ("output", "input"):
        raise ValueError(f"signs_at must be 'output' or 'input', got {signs_at!r}")
    u = np.array(orth, dtype=np.float64)
    n = u.shape[0]
    if u.ndim != 2 or u.shape != (n, n) or not np.allclose(u @ u.T, np.eye(n), atol=1e-8):
        raise ValueError("clements_decompose needs a real orthogonal square matrix")
    right: list[tuple[int, float]] = []  # u <- u @ G^T on columns (k, k+1)
    left: list[tuple[int, float]] = []  # u <- G @ u on rows (k, k+1)
    for i in range(n - 1):
        for j in range(i + 1):
            if i % 2 == 0:
                r, k = n - 1 - j, i - j
                theta = 2 * math.atan2(u[r, k], u[r, k + 1])
                u[:, k : k + 2] = u[:, k : k + 2] @ _givens(theta).T
                right.append((k, theta))
            else:
                r, col = n - 1 - i + j, j
                theta = 2 * math.atan2(-u[r, col], u[r - 1, col])
                u[r - 1 : r + 1, :] = _givens(theta) @ u[r - 1 : r + 1, :]
                left.append((r - 1, theta))
    signs = np.where(np.diag(u) < 0, -1.0, 1.0)
    # orth = H_1^T..H_p^T D G_m..G_1: light meets G_1 first and H_1^T (= R(-theta)) last.
    flip_out = signs_at == "output"
    sequence = [(k, t if flip_out else t * signs[k] * signs[k + 1]) for k, t in right]
    sequence += [(k, -t * signs[k] * signs[k + 1] if flip_out else -t) for k, t in reversed(left)]
    return _place(MeshLayout.rectangular(n), sequence), signs


def _place(layout: MeshLayout, sequence: list[tuple[int, float]]) -> np.ndarray:
    """Put a propagation-ordered list of (top mode, phase) into layout slots by earliest free column."""
    slot = {}
    for col, (start, stop) in enumerate(layout.column_slices):
        for idx in range(start, stop):
            slot[(col, int(layout.top[idx]))] = idx
    free = [0] * layout.modes
    phases = np.zeros(layout.n_mzis)
    for k, theta in sequence:
        col = max(free[k], free[k + 1])
        if (col, k) not in slot:  # keep the rectangular parity: wait one column
            col += 1
        phases[slot[(col, k)]] = theta
        free[k] = free[k + 1] = col + 1
    return np.mod(phases, 4 * math.pi)
