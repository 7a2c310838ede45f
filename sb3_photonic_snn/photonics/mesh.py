"""MZI transfer matrices, mesh layouts and the ideal (differentiable) models of the two topologies.

Conventions (see ``docs/design.md``):

* An MZI is coupler - push-pull phase ``theta`` - coupler, followed by a fixed output crossing and a fixed
  ``-i`` phase, chosen so that the ideal device is exactly the real rotation ``R(theta/2)`` on its two
  waveguides.  Its bar transmission ``cos(theta/2)`` lies in [-1, 1]; an attenuator is one such MZI with one
  output dropped, so attenuators are signed.
* ``paper``: an (N+1)-mode rectangular mesh of N(N+1)/2 MZIs; inputs enter modes 0..N-1, outputs 0..N-1
  are read through N attenuators: ``W ~ g * D * O[:N, :N]``.  152 controls at N=16.
* ``svd``: ``W = g * M_u * D * M_v`` with two N-mode rectangular meshes and N signed attenuators between
  them.  The signs of the attenuators absorb the det = -1 cases, so no extra sign flip is needed.
  N(N-1) + N controls (256 at N=16); exact for any real W.

Controls are ordered: first mesh(es) in light-propagation order, then the attenuators.  Nothing here knows
about RL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import torch as th

TOPOLOGIES = ("paper", "svd")


@dataclass(frozen=True)
class MeshLayout:
    """A rectangular mesh on ``modes`` waveguides: MZI ``k`` acts on modes ``(top[k], top[k] + 1)``.

    MZIs are listed column by column; ``columns[c]`` is the slice of MZIs in column ``c``.

    :param modes: waveguides.
    :param top: for each MZI, the upper of its two modes.
    :param column_slices: for each column, the (start, stop) range of its MZIs.
    """

    modes: int
    top: np.ndarray
    column_slices: tuple[tuple[int, int], ...]

    @property
    def n_mzis(self) -> int:
        return len(self.top)

    @cached_property
    def column_of(self) -> np.ndarray:
        """The column of each MZI."""
        return np.concatenate([np.full(b - a, c) for c, (a, b) in enumerate(self.column_slices)])

    @cached_property
    def scatter_index(self) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """(column, row, col) indices that place every MZI's 4 entries into per-column matrices."""
        cols = self.column_of
        r = np.stack([self.top, self.top, self.top + 1, self.top + 1], 1)
        k = np.stack([self.top, self.top + 1, self.top, self.top + 1], 1)
        return th.as_tensor(np.repeat(cols, 4)), th.as_tensor(r.ravel()), th.as_tensor(k.ravel())

    @staticmethod
    def rectangular(modes: int) -> MeshLayout:
        tops, slices, start = [], [], 0
        for col in range(modes):
            col_tops = list(range(col % 2, modes - 1, 2))
            tops.extend(col_tops)
            slices.append((start, start + len(col_tops)))
            start += len(col_tops)
        return MeshLayout(modes, np.asarray(tops, dtype=np.int64), tuple(s for s in slices if s[1] > s[0]))


def rotation_blocks(theta: th.Tensor) -> th.Tensor:
    """Ideal MZI blocks ``R(theta/2)`` as ``(..., 2, 2)`` real tensors."""
    c, s = th.cos(theta / 2), th.sin(theta / 2)
    return th.stack([th.stack([c, -s], -1), th.stack([s, c], -1)], -2)


def couplers(eps: th.Tensor) -> th.Tensor:
    """Directional couplers ``[[cos, i sin], [i sin, cos]](pi/4 + eps)`` as ``(..., 2, 2)`` complex."""
    c = th.cos(math.pi / 4 + eps.to(th.float64)).to(th.complex128)
    s = 1j * th.sin(math.pi / 4 + eps.to(th.float64)).to(th.complex128)
    return th.stack([th.stack([c, s], -1), th.stack([s, c], -1)], -2)


CROSSING = th.tensor([[0, -1j], [-1j, 0]], dtype=th.complex128)  # -i times the output swap


def mzi_from_couplers(theta: th.Tensor, c_in: th.Tensor, out_crossed: th.Tensor) -> th.Tensor:
    """MZI blocks from precomputed couplers; ``out_crossed`` is the crossing times the output coupler."""
    ph = th.exp(0.5j * theta.to(th.complex128))
    # (crossing @ c_out) @ diag(ph, conj ph) @ c_in, with the diagonal applied as a column scaling
    scaled = out_crossed * th.stack([ph, ph.conj()], -1)[..., None, :]
    return scaled @ c_in


def mzi_blocks(
    theta: th.Tensor, eps_in: th.Tensor | None = None, eps_out: th.Tensor | None = None
) -> th.Tensor:
    """Physical MZI blocks (complex): coupler, push-pull phase ``theta``, coupler, fixed crossing.

    ``eps`` are coupler angle errors (radians off pi/4).  With ``eps = 0`` this equals
    :func:`rotation_blocks` to round-off.
    """
    theta = theta.to(th.float64)
    eps_in = th.zeros_like(theta) if eps_in is None else eps_in
    eps_out = th.zeros_like(theta) if eps_out is None else eps_out
    return mzi_from_couplers(theta, couplers(eps_in), CROSSING @ couplers(eps_out))


def apply_mesh(layout: MeshLayout, blocks: th.Tensor, state: th.Tensor) -> th.Tensor:
    """Send ``state`` (modes, k) through the mesh column by column; ``blocks`` is (n_mzis, 2, 2).

    The MZIs of one column sit on contiguous mode pairs, so each column is one batched 2x2 product on a
    reshaped slice: no index ops.
    """
    if blocks.dtype != state.dtype:
        state = state.to(blocks.dtype)
    k = state.shape[1]
    if not (blocks.requires_grad or state.requires_grad):  # the simulator: update slices in place
        state = state.clone()
        for start, stop in layout.column_slices:
            first = int(layout.top[start])
            m = stop - start
            pairs = state[first : first + 2 * m].view(m, 2, k)
            pairs.copy_(blocks[start:stop] @ pairs)
        return state
    for start, stop in layout.column_slices:  # differentiable: out of place
        first = int(layout.top[start])
        m = stop - start
        hi = first + 2 * m
        pairs = state[first:hi].reshape(m, 2, k)
        b = blocks[start:stop, :, :, None]
        upper, lower = pairs[:, 0], pairs[:, 1]
        mixed = th.stack(
            [b[:, 0, 0] * upper + b[:, 0, 1] * lower, b[:, 1, 0] * upper + b[:, 1, 1] * lower], 1
        )
        mixed = mixed.reshape(2 * m, k)
        state = th.cat([state[:first], mixed, state[hi:]]) if (first or hi < layout.modes) else mixed
    return state


DENSE_MAX_MODES = 20


def column_matrices(layout: MeshLayout, blocks: th.Tensor) -> list[th.Tensor]:
    """One dense (modes, modes) matrix per column, in light-propagation order."""
    n_cols, modes = len(layout.column_slices), layout.modes
    mats = th.eye(modes, dtype=blocks.dtype, device=blocks.device).repeat(n_cols, 1, 1)
    return list(mats.index_put(layout.scatter_index, blocks.reshape(-1)).unbind(0))


def chain(matrices: list[th.Tensor]) -> th.Tensor:
    """Product of matrices given in propagation order (the last one acts last, i.e. from the left)."""
    return matrices[0] if len(matrices) == 1 else th.linalg.multi_dot(matrices[::-1])


def mesh_matrix(layout: MeshLayout, blocks: th.Tensor) -> th.Tensor:
    """Transfer matrix (modes, modes) of a mesh with the given MZI blocks.

    Small meshes are built as one dense matrix per column and multiplied in one ``multi_dot`` call
    (per-call overhead dominates there); large ones column by column (O(n^3)).
    """
    if layout.modes > DENSE_MAX_MODES:
        eye = th.eye(layout.modes, dtype=blocks.dtype, device=blocks.device)
        return apply_mesh(layout, blocks, eye)
    return chain(column_matrices(layout, blocks))


@dataclass(frozen=True)
class Topology:
    """Which MZIs and attenuators a chip of a given topology and size has, and how they combine
    (:meth:`build` makes the two known ones).

    :param name: ``"paper"`` or ``"svd"``: how the meshes and attenuators compose.
    :param n: the matrix size N.
    :param meshes: the mesh layouts, in light-propagation order.
    """

    name: str
    n: int
    meshes: tuple[MeshLayout, ...] = field(repr=False)

    @staticmethod
    def build(name: str, n: int) -> Topology:
        if name not in TOPOLOGIES:
            raise ValueError(f"unknown topology {name!r}; choose one of {TOPOLOGIES}")
        if not isinstance(n, int) or n < 2:
            raise ValueError(f"mesh size n must be an int >= 2, got {n!r}")
        if name == "paper":
            return Topology(name, n, (MeshLayout.rectangular(n + 1),))
        layout = MeshLayout.rectangular(n)
        return Topology(name, n, (layout, layout))

    @cached_property
    def n_mesh_controls(self) -> int:
        return sum(m.n_mzis for m in self.meshes)

    @property
    def n_controls(self) -> int:
        return self.n_mesh_controls + self.n

    def split(self, values: th.Tensor) -> tuple[list[th.Tensor], th.Tensor]:
        """Split a per-control vector into per-mesh parts and the attenuator part."""
        parts, start = [], 0
        for mesh in self.meshes:
            parts.append(values[..., start : start + mesh.n_mzis])
            start += mesh.n_mzis
        return parts, values[..., start:]

    def compose(self, mesh_blocks: list[th.Tensor], atten: th.Tensor) -> th.Tensor:
        """The chip's N x N field transfer from per-mesh MZI blocks and attenuator transmissions."""
        n = self.n
        if self.name == "paper":
            full = mesh_matrix(self.meshes[0], mesh_blocks[0])
            return atten[:, None] * full[:n, :n]
        if n <= DENSE_MAX_MODES:  # one product over both meshes and the attenuators
            cols_v = column_matrices(self.meshes[0], mesh_blocks[0])
            cols_u = column_matrices(self.meshes[1], mesh_blocks[1])
            return chain([*cols_v, th.diag(atten).to(cols_v[0].dtype), *cols_u])
        m_v = mesh_matrix(self.meshes[0], mesh_blocks[0])
        m_u = mesh_matrix(self.meshes[1], mesh_blocks[1])
        return m_u @ (atten[:, None] * m_v)

    def ideal_matrix(self, phases: th.Tensor) -> th.Tensor:
        """Differentiable ideal model: phases (n_controls,) in, real N x N transfer out."""
        if phases.shape != (self.n_controls,):
            raise ValueError(f"expected {self.n_controls} phases for {self}, got shape {tuple(phases.shape)}")
        mesh_phases, atten_phases = self.split(phases)
        blocks = [rotation_blocks(p) for p in mesh_phases]
        return self.compose(blocks, th.cos(atten_phases / 2))

    @cached_property
    def control_positions(self) -> np.ndarray:
        """(x, y) layout position of each heater, used for thermal crosstalk between neighbours."""
        pos, x0 = [], 0
        for mesh in self.meshes:
            for col, (start, stop) in enumerate(mesh.column_slices):
                pos.extend((x0 + col, 2 * int(t) + 1) for t in mesh.top[start:stop])
            x0 += len(mesh.column_slices) + 1
        x_att = x0 if self.name == "paper" else len(self.meshes[0].column_slices)
        pos.extend((x_att + 0.5, 2 * i + 1) for i in range(self.n))
        return np.asarray(pos, dtype=np.float64)

    def neighbour_matrix(self) -> np.ndarray:
        """0/1 matrix marking heaters side by side in the same column (one MZI pitch apart); read-only,
        built once per topology (O(controls^2): 2 s at N = 128)."""
        return self._neighbours

    @cached_property
    def _neighbours(self) -> np.ndarray:
        p = self.control_positions
        same_col = np.isclose(p[:, None, 0], p[None, :, 0])
        adjacent = np.isclose(np.abs(p[:, None, 1] - p[None, :, 1]), 2.0)
        matrix = (same_col & adjacent).astype(np.float64)
        matrix.setflags(write=False)
        return matrix
