"""The global fit of one mesh column's angles to the quarter-turn sweeps of the next column.

Peeling a rectangular mesh column by column (``peeling.py``) fits each column's angles to the
sweeps of the neighbouring column.  The sweep of an MZI on modes ``(s, s + 1)`` changes the mesh only
through those two modes, and in the column being fitted each of them passes one MZI: so each sweep's
term of the loss depends on two neighbouring angles of the column, and the column's loss is a chain
``sum_j pair_j(y_j, y_j+1)`` (plus one-angle terms at the mesh's edges).

A chain is minimized exactly over a grid of each angle by dynamic programming (the Viterbi recursion),
in ``O(MZIs x grid^2)`` small operations.  Random restarts of a joint local fit, which this replaces,
find the basin of all of a column's angles at once with a chance that falls geometrically with the
column's length (16 MZIs at N = 32).  The grid's answer is then refined by a local fit from there.

Each term is ``|sum_ij C_ij (U_i e_i)(V_j e_j)^T - D|^2`` with ``e = (cos y/2, sin y/2)`` of the angle
behind each of the two modes (or ``(1, 0)`` for a mode no MZI of the column crosses), ``C = B - I`` the
quarter turn's change and ``D`` what the sweep measured beyond the base.  Expanding the square leaves
2x2 Gram matrices, so one table of ``grid^2`` values costs no more than a few matrix products.  No RL
imports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

GRID = 64  # settings of each angle over its 4 pi turn


@dataclass(frozen=True)
class Term:
    """One sweep's term of a column loss.

    :param mzis: the column's MZI (local index) behind each of the two modes, or None for a mode no MZI
        of the column crosses.
    :param left: ``U_0, U_1`` (each ``(rows, 2)``): what each mode contributes on the left, per (cos, sin).
    :param right: ``V_0, V_1`` (each ``(cols, 2)``): the same on the right.
    :param change: ``C`` (2x2), the sweep's change of the two modes.
    :param measured: ``D`` (rows x cols), the measured change.
    """

    mzis: tuple[int | None, int | None]
    left: tuple[np.ndarray, np.ndarray]
    right: tuple[np.ndarray, np.ndarray]
    change: np.ndarray
    measured: np.ndarray

    @cached_property
    def forms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The 2x2 Gram forms ``U_i^T U_k``, ``V_j^T V_l`` and ``U_i^T D V_j``, each (2, 2, 2, 2), computed
        once: the grid table, the local fit and the value all read them."""
        u, v, d = self.left, self.right, self.measured
        gram_u = np.array([[u[i].T @ u[k] for k in range(2)] for i in range(2)])
        gram_v = np.array([[v[i].T @ v[k] for k in range(2)] for i in range(2)])
        cross = np.array([[u[i].T @ d @ v[j] for j in range(2)] for i in range(2)])
        return gram_u, gram_v, cross

    @cached_property
    def constant(self) -> float:
        """``|D|^2``, the term's value's constant part."""
        return float(np.sum(self.measured**2))


def angle_grid(points: int = GRID) -> np.ndarray:
    """The grid of one angle: ``points`` settings over a 4 pi turn."""
    return np.arange(points) * (4 * math.pi / points)


def _factors(mzi: int | None, grid: np.ndarray) -> np.ndarray:
    """``(cos y/2, sin y/2)`` over the grid, or the constant ``(1, 0)`` for a mode no MZI crosses."""
    if mzi is None:
        return np.array([[1.0, 0.0]])
    return np.stack([np.cos(grid / 2), np.sin(grid / 2)], 1)


def _value(ee, forms, change, constant, xp=np):
    """The term at the factors ``ee`` (..., mode, 2) of its two modes; ``forms``, ``change`` and
    ``constant`` may carry the same leading axes (terms stacked)."""
    gram_u, gram_v, cross = forms
    s_u = xp.einsum("...ip,...ikpq,...kq->...ik", ee, gram_u, ee)  # (U_i e_i) . (U_k e_k)
    s_v = xp.einsum("...jp,...jlpq,...lq->...jl", ee, gram_v, ee)
    s_d = xp.einsum("...ip,...ijpq,...jq->...ij", ee, cross, ee)
    square = xp.einsum("...ij,...kl,...ik,...jl->...", change, change, s_u, s_v)
    return square - 2 * xp.einsum("...ij,...ij->...", change, s_d) + constant


def term_table(term: Term, grid: np.ndarray) -> np.ndarray:
    """The term's value for every pair of grid settings of its two angles, shape ``(g0, g1)`` (1 along
    the axis of a mode no MZI crosses)."""
    table = term_tables([term], grid)[0]
    a, b = term.mzis
    return table[: 1 if a is None else None, : 1 if b is None else None]


def term_tables(terms: list[Term], grid: np.ndarray) -> np.ndarray:
    """Every term's table on the full ``(g, g)`` grid at once, shape ``(terms, g, g)`` (constant along
    the axis of a mode no MZI crosses).  Each 2x2 form ``e_i^T F e_k`` is one angle's (a vector) or a
    product of the two factor tables (a matrix), so the tables are a few batched matrix products."""
    g = len(grid)
    f = [np.stack([np.broadcast_to(_factors(t.mzis[i], grid), (g, 2)) for t in terms]) for i in (0, 1)]
    gram_u, gram_v, cross = (np.stack(forms) for forms in zip(*(t.forms for t in terms), strict=True))

    def form(forms: np.ndarray, i: int, k: int) -> np.ndarray:  # e_i^T F_ik e_k: (terms, g, g) or a line
        if i == k:
            one = np.einsum("tgp,tpq,tgq->tg", f[i], forms[:, i, k], f[i])
            return one[:, :, None] if i == 0 else one[:, None, :]
        middle = forms[:, i, k] if i == 0 else np.swapaxes(forms[:, i, k], 1, 2)
        return f[0] @ middle @ np.swapaxes(f[1], 1, 2)

    pairs = [(0, 0), (0, 1), (1, 0), (1, 1)]
    s_u = {p: form(gram_u, *p) for p in pairs}
    s_v = {p: form(gram_v, *p) for p in pairs}
    c = np.stack([t.change for t in terms])[:, :, :, None, None]  # (terms, 2, 2, 1, 1)
    square = sum(c[:, i, j] * c[:, k, m] * s_u[i, k] * s_v[j, m] for i, j in pairs for k, m in pairs)
    linear = sum(c[:, i, j] * form(cross, i, j) for i, j in pairs)
    constant = np.array([t.constant for t in terms])[:, None, None]
    return np.broadcast_to(square - 2 * linear + constant, (len(terms), g, g))


def chain_value(terms: list[Term], angles: np.ndarray) -> float:
    """The terms' sum at ``angles``."""
    total = 0.0
    for t in terms:
        ee = np.stack([_factors(m, np.asarray(angles)[[m or 0]])[0] for m in t.mzis])
        total += float(_value(ee, t.forms, t.change, t.constant))
    return total


def chain_refine(terms: list[Term], angles: np.ndarray, iterations: int = 100) -> np.ndarray:
    """A local L-BFGS minimization of the terms' sum from ``angles`` (the grid's answer), on the same
    2x2 forms, all terms at once: an evaluation costs a few operations per term, whatever the mesh."""
    import torch as th  # the local fit's autograd; imported here, used only here

    kept = [t for t in terms if t.mzis != (None, None)]
    if not kept:
        return np.asarray(angles, dtype=np.float64)
    forms = [th.as_tensor(np.stack(f)) for f in zip(*(t.forms for t in kept), strict=True)]
    change = th.as_tensor(np.stack([t.change for t in kept]))
    constant = th.as_tensor([t.constant for t in kept])
    index = th.as_tensor([[-1 if m is None else m for m in t.mzis] for t in kept])  # (terms, 2)
    y = th.tensor(np.asarray(angles, dtype=np.float64), requires_grad=True)

    def closure() -> th.Tensor:
        opt.zero_grad()
        table = th.stack([th.cos(y / 2), th.sin(y / 2)], 1)
        table = th.cat([table, th.tensor([[1.0, 0.0]], dtype=th.float64)])  # index -1: no MZI
        loss = _value(table[index], forms, change, constant, th).sum()
        loss.backward()
        return loss

    opt = th.optim.LBFGS([y], max_iter=iterations, line_search_fn="strong_wolfe")
    opt.step(closure)
    return y.detach().numpy()


def chain_minimum(terms: list[Term], n_angles: int, grid: np.ndarray) -> np.ndarray:
    """The grid settings of ``n_angles`` chained angles that minimize the sum of ``terms`` exactly:
    each term ties one angle (an edge) or two neighbouring ones (``j``, ``j + 1``)."""
    g = len(grid)
    unary = np.zeros((n_angles, g))
    pair = np.zeros((max(n_angles - 1, 0), g, g))
    terms = [t for t in terms if t.mzis != (None, None)]  # the others depend on no angle of this column
    for term, table in zip(terms, term_tables(terms, grid) if terms else [], strict=True):
        a, b = term.mzis
        if a is None:
            unary[b] += table[0]
        elif b is None:
            unary[a] += table[:, 0]
        elif b == a + 1:
            pair[a] += table
        elif a == b + 1:
            pair[b] += table.T
        else:
            raise ValueError(f"a term ties angles {a} and {b}, which are not neighbours in the chain")
    cost, back = unary[0].copy(), []
    for j in range(1, n_angles):  # Viterbi: the best cost of angles 0..j with angle j at each setting
        total = cost[:, None] + pair[j - 1]
        back.append(np.argmin(total, 0))
        cost = total[back[-1], np.arange(g)] + unary[j]
    best = [int(np.argmin(cost))]
    for pointers in reversed(back):
        best.append(int(pointers[best[-1]]))
    return grid[np.array(best[::-1])]
