"""The ideal model's Jacobian in closed form, from the mesh's column structure.

Turning MZI k (column c, modes ``t, t + 1``) changes a mesh ``O = S_c C_c P_c`` only through its 2x2
block: ``dO/dtheta_k = S_c[:, t:t+2] dR_k P_c[t:t+2, :]``, with ``P_c`` the product of the columns before
c and ``S_c`` of those after it.  One pass over the columns in each direction gives every ``P_c`` and
``S_c`` in ``O(columns x modes^2)``, and each MZI's derivative is then a rank-two product: the whole
Jacobian costs ``O(N^4)``, against ``O(N^5)`` for automatic differentiation, which back-propagates once
per matrix entry (two minutes at N = 64, under a second here).  Nothing here knows about RL.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th

from sb3_photonic_snn.photonics.mesh import MeshLayout, Topology, rotation_blocks


def _rotation(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R(theta / 2)`` (:func:`~sb3_photonic_snn.photonics.mesh.rotation_blocks`) and its derivative in
    theta, ``R((theta + pi) / 2) / 2``, each ``(k, 2, 2)``."""
    theta = th.as_tensor(np.asarray(theta, dtype=np.float64))
    return rotation_blocks(theta).numpy(), 0.5 * rotation_blocks(theta + math.pi).numpy()


def _apply_column(layout: MeshLayout, blocks: np.ndarray, c: int, state: np.ndarray) -> np.ndarray:
    """Column ``c`` applied to ``state`` (modes, k) from the left."""
    start, stop = layout.column_slices[c]
    first, m = int(layout.top[start]), stop - start
    out = state.copy()
    pairs = out[first : first + 2 * m].reshape(m, 2, -1)
    out[first : first + 2 * m] = np.einsum("kpq,kqj->kpj", blocks[start:stop], pairs).reshape(2 * m, -1)
    return out


def mesh_product(layout: MeshLayout, theta: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``O @ right`` for the ideal mesh ``O`` at angles ``theta``, column by column."""
    blocks = _rotation(np.asarray(theta, dtype=np.float64))[0]
    for c in range(len(layout.column_slices)):
        right = _apply_column(layout, blocks, c, right)
    return right


def mesh_derivatives(
    layout: MeshLayout, theta: np.ndarray, left: np.ndarray, right: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``left @ O @ right`` and its derivative in each MZI's angle, ``(mzis, rows, cols)``.

    :param layout: the mesh.
    :param theta: its MZIs' angles (rad).
    :param left: ``(rows, modes)``, what the mesh's output passes through.
    :param right: ``(modes, cols)``, what feeds its input.
    """
    blocks, slopes = _rotation(np.asarray(theta, dtype=np.float64))
    n_cols = len(layout.column_slices)
    before = [right]  # before[c] = P_c @ right
    for c in range(n_cols - 1):
        before.append(_apply_column(layout, blocks, c, before[-1]))
    after = [left]  # after[c] = left @ S_c, built from the output side (transposed columns)
    transposed = np.swapaxes(blocks, 1, 2)
    for c in range(n_cols - 1, 0, -1):
        after.append(_apply_column(layout, transposed, c, after[-1].T).T)
    after = after[::-1]
    out = np.empty((layout.n_mzis, left.shape[0], right.shape[1]))
    for c, (start, stop) in enumerate(layout.column_slices):
        tops = layout.top[start:stop]
        rows = np.stack([after[c][:, tops], after[c][:, tops + 1]], 2)  # (rows, m, 2)
        cols = np.stack([before[c][tops], before[c][tops + 1]], 1)  # (m, 2, cols)
        out[start:stop] = np.einsum("rkp,kpq,kqj->krj", rows, slopes[start:stop], cols)
    full = left @ _apply_column(layout, blocks, n_cols - 1, before[-1])
    return full, out


def ideal_jacobian(topology: Topology, phases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ideal model's N x N matrix at ``phases`` and its Jacobian ``(N * N, n_controls)`` (rows of the
    matrix flattened in C order), as ``torch.autograd`` gives it for
    :meth:`~sb3_photonic_snn.photonics.mesh.Topology.ideal_matrix`.

    :param topology: the chip's design.
    :param phases: every control's phase (rad).
    """
    phases = np.asarray(phases, dtype=np.float64)
    n, start, angles = topology.n, 0, []
    for mesh in topology.meshes:
        angles.append(phases[start : start + mesh.n_mzis])
        start += mesh.n_mzis
    trans, trans_slope = np.cos(phases[start:] / 2), -0.5 * np.sin(phases[start:] / 2)
    eye = np.eye(n)
    if topology.name == "paper":  # W = diag(trans) O[:N, :N]
        layout = topology.meshes[0]
        pick = np.eye(layout.modes)[:n]
        full, d_mesh = mesh_derivatives(layout, angles[0], trans[:, None] * pick, pick.T)
        block = mesh_product(layout, angles[0], pick.T)[:n]
        d_att = trans_slope[:, None, None] * eye[:, :, None] * block[None]
        derivatives = [d_mesh, d_att]
    else:  # W = M_u diag(trans) M_v
        v_layout, u_layout = topology.meshes
        m_v, m_u = mesh_product(v_layout, angles[0], eye), mesh_product(u_layout, angles[1], eye)
        full, d_v = mesh_derivatives(v_layout, angles[0], m_u * trans[None, :], eye)
        d_u = mesh_derivatives(u_layout, angles[1], eye, trans[:, None] * m_v)[1]
        derivatives = [d_v, d_u, np.einsum("ij,j,jk->jik", m_u, trans_slope, m_v)]
    return full, np.concatenate(derivatives, 0).reshape(topology.n_controls, n * n).T
