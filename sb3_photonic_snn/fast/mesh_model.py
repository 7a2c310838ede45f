"""The paper topology's ideal model ``W = g * diag(cos(a / 2)) * O(theta)[:N, :N]`` and its reverse pass,
written out on arrays for hardware-aware training.

Autograd through ``Topology.ideal_matrix`` costs a graph of ~50 small matrix products per build.  Here
every column of MZIs becomes one ``modes x modes`` matrix (the identity with each MZI's rotation block on
its two modes, all columns filled by four scatters), the forward is the chain of column products on the N
input columns, and the reverse pass walks the chain back and reads each block's gradient out of one
batched product: about 2 x 17 matrix products at N=16 instead of a loop of per-column array ops.
``tests/test_manual.py`` checks both against autograd on the torch model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_photonic_snn.photonics.mesh import Topology


@dataclass
class Built:
    """A forward pass: the weight and what the reverse pass needs (``...``: the batch of layers, e.g. the
    tiles of a tiled layer; nothing for one layer)."""

    weight: np.ndarray  # (..., N, N)
    fields: np.ndarray  # (columns + 1, ..., modes, N): the field entering each column, then the output
    columns: np.ndarray  # (columns, ..., modes, modes): each column's matrix
    cos: np.ndarray  # (..., n_mzis) cos(theta / 2); an MZI's block R(theta / 2) = [[c, -s], [s, c]]
    sin: np.ndarray  # (..., n_mzis)
    mesh: np.ndarray  # (..., N, N) O(theta)[:N, :N]
    atten: np.ndarray  # (..., N) cos(a / 2)
    gain: np.ndarray  # (...)


class PaperMeshModel:
    """Forward and reverse pass of one paper-topology layout, for one layer (phases ``(controls,)``) or a
    batch of them (phases ``(..., controls)``, one gain each: the tiles of a tiled layer)."""

    def __init__(self, topology: Topology) -> None:
        if topology.name != "paper":
            raise ValueError("the array model is written for the paper topology")
        layout = topology.meshes[0]
        self.n, self.n_mzi, modes = topology.n, layout.n_mzis, layout.modes
        self.blocks = (layout.column_of, layout.top, layout.top + 1)  # each MZI's column, top and bottom mode
        self.identity = np.eye(modes)
        self.n_columns = len(layout.column_slices)
        self.input = np.eye(modes, self.n)

    def forward(self, phases: np.ndarray, log_gain: float | np.ndarray) -> Built:
        n, batch = self.n, phases.shape[:-1]
        half = phases[..., : self.n_mzi] / 2
        cos, sin = np.cos(half), np.sin(half)
        columns = np.broadcast_to(self.identity, (self.n_columns, *batch, *self.identity.shape)).copy()
        (k, top, bottom), first = self.blocks, (lambda a: np.moveaxis(a, -1, 0))
        columns[k, ..., top, top], columns[k, ..., top, bottom] = first(cos), first(-sin)
        columns[k, ..., bottom, top], columns[k, ..., bottom, bottom] = first(sin), first(cos)
        fields = np.empty((self.n_columns + 1, *batch, *self.input.shape))
        fields[0] = self.input
        for c, matrix in enumerate(columns):
            np.matmul(matrix, fields[c], out=fields[c + 1])
        mesh = fields[-1, ..., :n, :]
        atten = np.cos(phases[..., self.n_mzi :] / 2)
        gain = np.exp(np.asarray(log_gain, dtype=np.float64))
        weight = gain[..., None, None] * atten[..., :, None] * mesh
        return Built(weight, fields, columns, cos, sin, mesh, atten, gain)

    def backward(
        self, built: Built, grad_weight: np.ndarray, phases: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """dL/dphases and dL/dlog_gain (one per layer of the batch) for ``grad_weight`` = dL/dW."""
        n, n_mzi = self.n, self.n_mzi
        grad = np.empty(phases.shape)
        grad_log_gain = np.sum(grad_weight * built.weight, axis=(-2, -1))
        g_x = built.gain[..., None, None] * grad_weight
        grad[..., n_mzi:] = np.sum(g_x * built.mesh, -1) * (-0.5 * np.sin(phases[..., n_mzi:] / 2))
        g_fields = np.zeros_like(built.fields)  # dL/d the field entering each column (then the output)
        g_fields[-1, ..., :n, :] = g_x * built.atten[..., :, None]
        for c in range(len(built.columns) - 1, 0, -1):
            np.matmul(np.swapaxes(built.columns[c], -1, -2), g_fields[c + 1], out=g_fields[c])
        # dL/d each column's matrix = (dL/d its output) (its input)^T; an MZI's entries sit in its block
        d_columns = np.matmul(g_fields[1:], np.swapaxes(built.fields[:-1], -1, -2))
        k, top, bottom = self.blocks
        d_cos = np.moveaxis(d_columns[k, ..., top, top] + d_columns[k, ..., bottom, bottom], 0, -1)
        d_sin = np.moveaxis(d_columns[k, ..., bottom, top] - d_columns[k, ..., top, bottom], 0, -1)
        grad[..., :n_mzi] = 0.5 * (built.cos * d_sin - built.sin * d_cos)
        return grad, grad_log_gain
