"""The paper topology's ideal model ``W = g * diag(cos(a / 2)) * O(theta)[:N, :N]`` and its reverse pass,
written out on arrays for hardware-aware training.

Autograd through ``Topology.ideal_matrix`` costs a graph of ~50 small matrix products per build; here
the mesh is applied column by column to the N input columns (each column of MZIs rotates pairs of
rows) and the reverse pass walks the columns back, so one build and one gradient cost a few hundred
array ops.  ``tests/test_manual.py`` checks both against autograd on the torch model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_photonic_snn.photonics.mesh import Topology


@dataclass
class Built:
    """A forward pass: the weight and what the reverse pass needs."""

    weight: np.ndarray  # (N, N)
    before: np.ndarray  # (n_mzis, 2, N): the two rows entering each MZI
    blocks: np.ndarray  # (n_mzis, 2, 2) rotations R(theta / 2)
    mesh: np.ndarray  # O(theta)[:N, :N]
    atten: np.ndarray  # cos(a / 2)
    gain: float


class PaperMeshModel:
    """Forward and reverse pass of one paper-topology layout.  The MZIs of a column sit on contiguous
    mode pairs, so a column acts on a (pairs, 2, N) view of rows ``first .. first + 2 pairs``."""

    def __init__(self, topology: Topology) -> None:
        if topology.name != "paper":
            raise ValueError("the array model is written for the paper topology")
        self.n, self.layout = topology.n, topology.meshes[0]
        self.columns = [
            (start, stop, int(self.layout.top[start]), int(self.layout.top[start]) + 2 * (stop - start))
            for start, stop in self.layout.column_slices
        ]

    def forward(self, phases: np.ndarray, log_gain: float) -> Built:
        n, n_mzi = self.n, self.layout.n_mzis
        half = phases[:n_mzi] / 2
        cos, sin = np.cos(half), np.sin(half)
        blocks = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)  # R(theta / 2)
        field = np.eye(self.layout.modes, n)
        before = np.empty((n_mzi, 2, n))  # each MZI's two input rows, for the reverse pass
        for start, stop, first, last in self.columns:
            pairs = field[first:last].reshape(-1, 2, n)
            before[start:stop] = pairs
            field[first:last] = np.matmul(blocks[start:stop], pairs).reshape(-1, n)
        mesh = field[:n]
        atten = np.cos(phases[n_mzi:] / 2)
        gain = float(np.exp(log_gain))
        return Built(gain * atten[:, None] * mesh, before, blocks, mesh, atten, gain)

    def backward(self, built: Built, grad_weight: np.ndarray, phases: np.ndarray) -> tuple[np.ndarray, float]:
        """dL/dphases and dL/dlog_gain for ``grad_weight`` = dL/dW."""
        n, n_mzi = self.n, self.layout.n_mzis
        grad = np.empty(len(phases))
        grad_log_gain = float(np.sum(grad_weight * built.weight))
        g_x = built.gain * grad_weight
        grad[n_mzi:] = np.sum(g_x * built.mesh, 1) * (-0.5 * np.sin(phases[n_mzi:] / 2))
        g_field = np.zeros((self.layout.modes, n))
        g_field[:n] = g_x * built.atten[:, None]
        blocks_t = built.blocks.transpose(0, 2, 1)
        g_out = np.empty((n_mzi, 2, n))  # dL/d each MZI's two output rows
        for start, stop, first, last in reversed(self.columns):
            g_pairs = g_field[first:last].reshape(-1, 2, n)
            g_out[start:stop] = g_pairs
            g_field[first:last] = np.matmul(blocks_t[start:stop], g_pairs).reshape(-1, n)
        # dL/dR per block = G_out @ E_in^T, with R = [[c, -s], [s, c]] of theta / 2
        d_block = np.matmul(g_out, built.before.transpose(0, 2, 1))
        d_cos = d_block[:, 0, 0] + d_block[:, 1, 1]
        d_sin = d_block[:, 1, 0] - d_block[:, 0, 1]
        grad[:n_mzi] = 0.5 * (built.blocks[:, 0, 0] * d_sin - built.blocks[:, 1, 0] * d_cos)
        return grad, grad_log_gain
