"""The fits of the offset characterization: a mesh's angles peeled column by column from its quarter turns.

Turning MZI k multiplies the mesh by ``Q^T B_k Q`` on its input side, Q being the columns before k
(``B_k``: the quarter turn on its two modes), and by ``P B_k P^T`` on its output side, P the columns
after k.  The angles are peeled column by column, each column fitted to the turns of the next one given
the columns already found.  A turn's term ties two neighbouring angles of the column, so each column's
loss is a chain, minimized exactly over a grid by dynamic programming and refined by L-BFGS from there
(``chain_fit.py``); random restarts of a joint fit, used before, miss at N = 32.  Where a whole column was
turned in one setting, each term is seen against the sum of the column's changes, and the angles are then
refined on that setting's exact loss (:meth:`Peeling._joint_column`).

* ``svd`` (U mesh, attenuators, V mesh; all N modes seen): ``M_k M1^-1 = P B_k P^T`` for U,
  ``M1^-1 M_k = Q^T B_k Q`` for V, each mesh peeled from its outer end; the two columns next to the
  attenuators and the attenuators come from a last fit to ``M1`` and to a second base with every other
  attenuator at half transmission (with equal ones, odd N shows only the sum of those columns' angles).
* ``paper`` (one (N+1)-mode mesh, N modes seen): the unseen mode is recovered from orthogonality.
  ``M1 / g`` is the top-left block of the mesh matrix O, with g the chip's gain (N - 1 of its singular
  values equal g); the block's missing column c follows from ``c c^T = I - M1 M1^T / g^2``.  The seen
  part of a turn is then ``M_k / g = [M1 / g, c] Q^T B_k Q [:, :N]``: the columns are peeled from the
  input side, the attenuators' unknown signs cancel, and the last column and the attenuators come from
  a last fit to ``M1``.  The sign of c: for even N either fits (a symmetry of what is seen); for odd N
  only one does, so the first two columns are peeled with both and the better is kept.

A half turn would be blind to an angle's sign.  The table is right up to the mesh's symmetries (e.g. a
whole column shifted by 2 pi), which change no matrix.  The attempts shift the fits' grids by a third of
a step.  No RL imports.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import torch as th

from sb3_photonic_snn.calibration.chain_fit import (
    GRID,
    Term,
    angle_grid,
    chain_minimum,
    chain_refine,
    chain_value,
)
from sb3_photonic_snn.calibration.offset_readings import SWEEP
from sb3_photonic_snn.photonics.mesh import Topology, rotation_blocks

RESTARTS = 12
ATTENUATOR_STEP = 2 * math.pi / 3  # drive phase of the svd's second base: transmission 1 -> 1/2
ATTEMPTS = 3  # peelings of the same measurements, each on grids shifted by a third of a step


def split_shift(n: int) -> np.ndarray:
    """The attenuators' drive shift of the svd's second base: every other one by ``ATTENUATOR_STEP``."""
    shift = np.zeros(n)
    shift[1::2] = ATTENUATOR_STEP
    return shift


class Peeling:
    """The fits of :func:`~sb3_photonic_snn.calibration.characterize_offsets`, on one topology's layout."""

    def __init__(
        self,
        topology: Topology,
        rng: np.random.Generator,
        turn_probe: np.ndarray | None = None,
        groups: list[list[int]] | None = None,
    ) -> None:
        self.topo, self.rng = topology, rng
        self.groups = groups or []  # the MZIs (local indices) turned together, per setting
        self.turn_probe = turn_probe  # (k, N): the turns were read as M_k X^T
        self.layout = topology.meshes[0]  # the svd topology's two meshes share one layout
        self.n, self.nm, self.modes = topology.n, self.layout.n_mzis, self.layout.modes
        self.cols = self.layout.column_slices
        self.att0 = topology.n_mesh_controls
        self.quarter = rotation_blocks(th.tensor([SWEEP], dtype=th.float64))[0]
        self.attempt = 0  # shifts the grids of the column fits, so that attempts differ

    def _column(self, c: int, angles: th.Tensor) -> th.Tensor:
        """Column ``c``'s matrix at ``angles`` (differentiable): its rotation blocks on the identity."""
        a, b = self.cols[c]
        top = th.as_tensor(self.layout.top[a:b], dtype=th.long)
        blocks = rotation_blocks(angles)
        kept = th.ones(self.modes, dtype=th.float64).index_fill(0, th.cat([top, top + 1]), 0.0)
        rows = th.cat([top, top, top + 1, top + 1])
        cols = th.cat([top, top + 1, top, top + 1])
        values = th.cat([blocks[:, 0, 0], blocks[:, 0, 1], blocks[:, 1, 0], blocks[:, 1, 1]])
        return th.diag(kept).index_put((rows, cols), values, accumulate=True)

    def _joint_column(
        self, c: int, angles: np.ndarray, rows: th.Tensor, before: th.Tensor, turned: dict
    ) -> np.ndarray:
        """Column ``c``'s angles refined on the exact loss of the next column's turns read together
        (``turns='column'``): each setting's reading is ``rows @ (Q^T (G - I) Q)[:, :N]``, G the turned
        MZIs' quarter blocks, so the terms' small cross products (the unseen mode) are kept."""
        n, (a, b) = self.n, self.cols[c + 1]
        settings = [ks for ks in self.groups if a <= ks[0] < b]
        if all(len(ks) == 1 for ks in settings):
            return angles  # single turns: the chain's terms are the loss already
        unturned, d = rows[:, :n], self.quarter - th.eye(2, dtype=th.float64)
        changes = []
        for ks in settings:  # per setting: G - I (the quarter blocks' change) and what it measured
            top = th.as_tensor(self.layout.top[ks], dtype=th.long)
            change = th.zeros(self.modes, self.modes, dtype=th.float64)
            for i, j in itertools.product(range(2), range(2)):
                change[top + i, top + j] = d[i, j]
            changes.append((change, turned[ks[0]] - unturned))

        def loss(y: th.Tensor) -> th.Tensor:
            q = self._column(c, y) @ before
            return sum(((rows @ q.T @ g @ q[:, :n] - m) ** 2).sum() for g, m in changes)

        return self._fit([len(angles)], loss, 1, [angles], max_iter=100)[0].numpy()

    def _fit(
        self,
        sizes: list[int],
        loss_fn: Callable[..., th.Tensor],
        restarts: int,
        start: list | None = None,
        max_iter: int = 150,
    ) -> list[th.Tensor]:
        """A local L-BFGS fit from ``start`` (given), or the best of ``restarts`` random starts, each of
        at most ``max_iter`` iterations."""
        if start is not None:
            starts = [start]
        else:
            starts = [[self.rng.uniform(0, 4 * math.pi, size) for size in sizes] for _ in range(restarts)]
        best: tuple[float, list[th.Tensor]] | None = None
        for point in starts:
            ys = [th.tensor(np.asarray(y, dtype=np.float64), requires_grad=True) for y in point]
            opt = th.optim.LBFGS(ys, max_iter=max_iter, line_search_fn="strong_wolfe")

            def closure(ys: list[th.Tensor] = ys, opt: th.optim.LBFGS = opt) -> th.Tensor:
                opt.zero_grad()
                loss = loss_fn(*ys)
                loss.backward()
                return loss

            opt.step(closure)
            value = float(closure().detach())
            if best is None or value < best[0]:
                best = (value, [y.detach().clone() for y in ys])
        assert best is not None
        return best[1]

    def _covering(self, c: int) -> dict[int, tuple[int, int]]:
        """For each mode that an MZI of column ``c`` crosses: that MZI (local index) and which of its two
        modes it is (0 upper, 1 lower)."""
        a, b = self.cols[c]
        return {int(self.layout.top[k]) + i: (k - a, i) for k in range(a, b) for i in (0, 1)}

    def _mode_rows(
        self, c: int, before: np.ndarray, transposed: bool = False
    ) -> dict[int, tuple[int | None, np.ndarray]]:
        """Row r of ``column(c, y) @ before`` is ``P_r (cos y/2, sin y/2)`` for the angle y of the MZI
        crossing mode r: per mode, that MZI and ``P_r`` (modes, 2).  ``transposed``: the same for the
        rows of ``(after @ column(c, y)).T``, given ``before = after.T``."""
        cover, out = self._covering(c), {}
        for r in range(self.modes):
            if r not in cover:
                out[r] = (None, np.stack([before[r], np.zeros(self.modes)], 1))
                continue
            j, lower = cover[r]
            t = r - lower
            sign = -1.0 if transposed else 1.0
            pair = (before[t + 1], sign * before[t]) if lower else (before[t], -sign * before[t + 1])
            out[r] = (j, np.stack(pair, 1))
        return out

    def _term(
        self, modes: dict, top: int, rows: np.ndarray | None, measured: np.ndarray, through: np.ndarray | None
    ) -> Term:
        """The chain term of the sweep of the MZI on modes ``(top, top + 1)``: seen through ``rows`` on
        the left and the first N modes on the right (inputs side), or through the modes themselves on
        both sides (``rows`` None: the svd U mesh, peeled from its outputs); ``through`` (k, N), when
        the turn was read through a subset of the inputs: what the right side is seen through."""
        (j0, p0), (j1, p1) = modes[top], modes[top + 1]
        left = (p0, p1) if rows is None else (rows @ p0, rows @ p1)
        right = (p0, p1) if rows is None else (p0[: self.n], p1[: self.n])
        if through is not None:
            right = (through @ right[0], through @ right[1])
        return Term((j0, j1), left, right, self.quarter.numpy() - np.eye(2), measured)

    def _grid(self) -> np.ndarray:
        """One angle's grid, shifted by a fraction of a step per attempt so that attempts differ."""
        return angle_grid() + self.attempt * (4 * math.pi / GRID) / ATTEMPTS

    def _chain_fit(self, terms: list[Term], c: int) -> np.ndarray:
        """Column ``c``'s angles: the chain's exact grid minimum, refined."""
        return chain_refine(terms, chain_minimum(terms, self.cols[c][1] - self.cols[c][0], self._grid()))

    def peel_svd(
        self, sweeps_u: dict, sweeps_v: dict, base: np.ndarray, gain: float, split: np.ndarray | None = None
    ) -> np.ndarray:
        cols, nm, n_cols = self.cols, self.nm, len(self.cols)
        size = [b - a for a, b in cols]
        phases = np.zeros(self.topo.n_controls)
        after = th.eye(self.n, dtype=th.float64)  # U columns found so far, from the output side
        x = self.turn_probe  # read through X: M_k X^T = (P B_k P^T) M1 X^T, so the change is seen via M1 X^T
        through = None if x is None else x @ base.T
        unturned = np.eye(self.n) if x is None else base @ x.T
        for c in range(n_cols - 1, 0, -1):
            modes = self._mode_rows(c, after.numpy().T, transposed=True)
            terms = [
                self._term(modes, int(self.layout.top[k]), None, sweeps_u[k].numpy() - unturned, through)
                for k in range(*cols[c - 1])
            ]
            y = th.as_tensor(self._chain_fit(terms, c))
            phases[nm + cols[c][0] : nm + cols[c][1]] = y.numpy()
            after = after @ self._column(c, y)
        eye = th.eye(self.n, dtype=th.float64)  # V is seen whole: its "seen rows" are all of them
        before, found = self._peel_inputs(eye, sweeps_v, range(n_cols - 1), eye, [])[1:]
        for c, y in enumerate(found):
            phases[cols[c][0] : cols[c][1]] = y.numpy()
        middle = th.as_tensor(after.T.numpy() @ base @ before.T.numpy() / gain)
        shift = th.as_tensor(split_shift(self.n))
        bases = [(middle, th.zeros_like(shift))]
        if split is not None:
            bases.append((th.as_tensor(after.T.numpy() @ split @ before.T.numpy() / gain), shift))

        def loss_mid(yu: th.Tensor, yv: th.Tensor, att: th.Tensor) -> th.Tensor:
            u, v = self._column(0, yu), self._column(n_cols - 1, yv)
            return sum(((u @ th.diag(th.cos((att + d) / 2)) @ v - m) ** 2).sum() for m, d in bases)

        yu, yv, att = self._fit([size[0], size[-1], self.n], loss_mid, 2 * RESTARTS)
        phases[nm + cols[0][0] : nm + cols[0][1]] = yu.numpy()
        phases[cols[-1][0] : cols[-1][1]] = yv.numpy()
        phases[self.att0 :] = att.numpy()
        return phases

    def peel_paper(self, sweeps: dict, base: np.ndarray) -> np.ndarray:
        """Phases of a paper chip from its base matrix and sweeps: the unseen mode from orthogonality,
        then the columns from the input side (see the module docstring)."""
        n, cols = self.n, self.cols
        gain = float(np.median(np.linalg.svd(base, compute_uv=False)[:-1]))
        seen = base / gain  # the top-left N x N block of the mesh matrix (rows signed by the attenuators)
        w, v = np.linalg.eigh(np.eye(n) - seen @ seen.T)
        unseen = v[:, -1] * math.sqrt(max(float(w[-1]), 0.0))  # its missing column, up to sign
        turned = {k: m / gain for k, m in sweeps.items()}
        eye = th.eye(self.modes, dtype=th.float64)
        # The sign of the unseen column is a symmetry for even N, not for odd N; the first column fits
        # either way, the second tells them apart.  Peel two columns with each, go on with the better.
        first = min(2, len(cols) - 1)
        tries = []
        for sign in (1.0, -1.0):
            rows = th.as_tensor(np.concatenate([seen, sign * unseen[:, None]], 1))  # the N seen rows
            tries.append((*self._peel_inputs(rows, turned, range(first), eye, []), rows))
        _, before, found, rows = min(tries, key=lambda t: t[0])
        before, found = self._peel_inputs(rows, turned, range(first, len(cols) - 1), before, found)[1:]
        phases = np.zeros(self.topo.n_controls)
        for c, y in enumerate(found):
            phases[cols[c][0] : cols[c][1]] = y.numpy()
        last = len(cols) - 1
        target = th.as_tensor(seen)

        def loss_last(y: th.Tensor, att: th.Tensor) -> th.Tensor:
            m = th.cos(att / 2)[:, None] * (self._column(last, y) @ before)[:n, :n]
            return ((m - target) ** 2).sum()

        start = self._last_start(last, before.numpy(), seen)
        y, att = self._fit([cols[last][1] - cols[last][0], n], loss_last, 1, start)
        phases[cols[last][0] : cols[last][1]] = y.numpy()
        phases[self.att0 :] = att.numpy()
        return phases

    def _last_start(self, c: int, before: np.ndarray, seen: np.ndarray) -> list[np.ndarray]:
        """Angles of the last column and the attenuators that fit ``seen`` best over the grid: row r of
        the chip is ``cos(att_r / 2) P_r e`` (the last column's MZI crossing r), so the fit separates by
        MZI, with each attenuator's transmission in closed form (least squares clipped to [-1, 1])."""
        grid = self._grid()
        factors = np.stack([np.cos(grid / 2), np.sin(grid / 2)], 1)
        angles, scales = np.zeros(self.cols[c][1] - self.cols[c][0]), np.ones(self.n)
        error = {}  # per MZI: summed squared error of its seen rows over the grid, and their scales
        for r, (j, p) in self._mode_rows(c, before).items():
            if r >= self.n:
                continue  # the unseen mode
            x = (factors if j is not None else factors[:1]) @ p[: self.n].T  # (grid, N) row candidates
            s = np.clip(x @ seen[r] / np.maximum(np.sum(x * x, 1), 1e-300), -1.0, 1.0)
            err = np.sum((s[:, None] * x - seen[r]) ** 2, 1)
            if j is None:
                scales[r] = s[0]
                continue
            total, rows = error.get(j, (0.0, []))
            error[j] = (total + err, [*rows, (r, s)])
        for j, (err, rows) in error.items():
            g = int(np.argmin(err))
            angles[j] = grid[g]
            for r, s in rows:
                scales[r] = s[g]
        return [angles, 2 * np.arccos(scales)]

    def _peel_inputs(
        self, rows: th.Tensor, turned: dict, stages: range, before: th.Tensor, found: list[th.Tensor]
    ) -> tuple[float, th.Tensor, list[th.Tensor]]:
        """Fit columns ``stages`` in turn to the next column's sweeps (``rows @ (Q^T B_k Q)[:, :N]``, Q the
        columns up to this one, ``rows`` the mesh rows the chip reads), given the columns ``before``;
        returns the summed loss, the updated product and the list of fitted columns."""
        n, cols, total, found = self.n, self.cols, 0.0, list(found)
        for c in stages:
            modes = self._mode_rows(c, before.numpy())
            seen = rows.numpy()
            x = self.turn_probe
            unturned = seen[:, :n] if x is None else seen[:, :n] @ x.T
            terms = [
                self._term(modes, int(self.layout.top[k]), seen, turned[k].numpy() - unturned, x)
                for k in range(*cols[c + 1])
            ]
            angles = self._joint_column(c, self._chain_fit(terms, c), rows, before, turned)
            total += chain_value(terms, angles)
            y = th.as_tensor(angles)
            found.append(y)
            before = self._column(c, y) @ before
        return total, before, found
