"""The readings of the offset characterization: attenuator steps and quarter turns of the mesh MZIs.

``characterization.py`` measures the phase offsets and ``peeling.py`` fits them; this module decides what
is set and read to feed the fits.
Two ways of turning the mesh:

* ``"each"``: one setting per mesh MZI (its quarter turn alone), optionally read through a subset of the
  Hadamard inputs (``turn_inputs``).  The paper-era scheme: ``N (N + 1) / 2`` settings at N = 128.
* ``"column"``: every MZI of a column turned in one setting.  The MZIs of a column act on disjoint mode
  pairs, so ``(B_1 - I)(B_2 - I) = 0`` and the turned column is ``I + sum_k (B_k - I)``: the reading is
  exactly the sum of the single turns' changes.  The fits see each turn's term against that sum; the
  other terms of the column are orthogonal to it (distinct rows of an orthogonal matrix), up to the
  paper mesh's unseen mode, a correction of order 1/N.  One setting per column, read with every input,
  gives each term four times the readings of a 32-input subset at a 64th of the settings.  Heaters that
  are layout neighbours (thermal crosstalk) are never turned together: a column's MZIs are split into
  groups with no two neighbours (none on today's layouts).

The paper topology's attenuators each scale one output row, so they are stepped in groups too (no two
neighbours at once: each stepped attenuator's phase is then its own drive alone); the svd's attenuators
sit between its meshes and are stepped one at a time.  No RL imports.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch as th

from sb3_photonic_snn.photonics.mesh import Topology

SWEEP = math.pi / 2  # drive phase of each MZI sweep
TURNS = ("auto", "each", "column")
MIN_READ_SNR = 4.0  # the refusal's threshold (measured: docs/benchmarks/calibration_scale.md#read-noise)
STEPS = np.array([0.0, 4 * math.pi / 3, 8 * math.pi / 3])  # the attenuators' three drive steps


def resolve_turns(turns: str, turn_inputs: int | None = None, topology: str | None = None) -> str:
    """The scheme ``turns`` names, checked: ``"auto"`` is ``"each"`` where ``turn_inputs`` is given (it
    reads single turns) or on ``svd`` (its earlier default, kept: on a lossy svd chip column turns
    measured better with read noise and worse without, docs/benchmarks/calibration_scale.md#read-noise),
    else ``"column"``."""
    if turns not in TURNS:
        raise ValueError(f"turns must be one of {TURNS}, got {turns!r}")
    if turns == "column" and turn_inputs is not None:
        raise ValueError("turn_inputs reads single turns: it needs turns='each'")
    if turns == "auto":
        return "each" if turn_inputs is not None or topology == "svd" else "column"
    return turns


class NoisyChipError(ValueError):
    """The chip's readings are too noisy for the characterization to reach 0.95 of the ceiling."""


def check_read_snr(snr: float | None, reads: int, minimum: float) -> None:
    """Refuse (:class:`NoisyChipError`) where one reading's signal-to-noise ratio ``snr``, averaged over
    ``reads`` readouts, is under ``minimum``: the message names the ratio and what would raise it."""
    if snr is None or minimum <= 0 or snr * math.sqrt(reads) >= minimum:
        return
    need = math.ceil((minimum / snr) ** 2)
    raise NoisyChipError(
        f"one reading's signal-to-noise ratio on this chip is {snr:.2f} ({reads} readout(s) averaged: "
        f"{snr * math.sqrt(reads):.2f}); the characterization needs {minimum:g} or more (below it the "
        "fits land under 0.95 of the ceiling: docs/benchmarks/calibration_scale.md#read-noise). Average "
        f"more readouts (characterize_reads={need} and newton_reads={need}: {need} times the "
        "measurements), or put more light on the detectors (more optical power into the mesh, less loss "
        "per MZI, or the layer on tiles of 16x16 chips); min_read_snr=0 runs anyway"
    )


def neighbour_groups(controls: Sequence[int], neighbours: np.ndarray) -> list[list[int]]:
    """``controls`` split greedily into groups in which no two are ``neighbours`` (0/1 matrix over all
    controls), in their order: the heaters that may be stepped at once without crosstalk between them."""
    groups: list[list[int]] = []
    for k in controls:
        for group in groups:
            if not neighbours[k, group].any():
                group.append(k)
                break
        else:
            groups.append([k])
    return groups


def turn_groups(topology: Topology, turns: str) -> list[list[list[int]]]:
    """Per mesh: the groups of its MZIs (local indices) that one setting turns."""
    nm = topology.meshes[0].n_mzis
    if turns == "each":
        return [[[k] for k in range(nm)] for _ in topology.meshes]
    neighbours = topology.neighbour_matrix()
    out = []
    for mesh in range(len(topology.meshes)):
        local = neighbours[mesh * nm : (mesh + 1) * nm, mesh * nm : (mesh + 1) * nm]
        cols = topology.meshes[mesh].column_slices
        out.append([g for a, b in cols for g in neighbour_groups(range(a, b), local)])
    return out


def attenuator_gains(
    read: Callable[[np.ndarray], np.ndarray], topo: Topology, drive: np.ndarray
) -> list[float]:
    """Offsets of the attenuators (set into ``drive`` at full transmission) and the gain of each: three
    drive steps each, one attenuator at a time (svd) or in groups of non-neighbours, each fitted to its
    own output row (paper)."""
    att = [topo.n_mesh_controls + j for j in range(topo.n)]
    if topo.name == "paper":
        groups = neighbour_groups(att, topo.neighbour_matrix())
    else:
        groups = [[k] for k in att]
    gains = [0.0] * topo.n
    for group in groups:
        readings = []
        for d in STEPS:
            trial = drive.copy()
            trial[group] += d
            readings.append(read(trial))
        readings = np.stack(readings)  # (3, outputs, inputs)
        for k in group:
            j = k - topo.n_mesh_controls
            seen = readings[:, j : j + 1] if topo.name == "paper" else readings
            gains[j], offset = _step_fit(seen, drive[k])
            drive[k] = np.mod(-offset - drive[k], 4 * math.pi) + drive[k]  # drive + offset = 0 (mod 4 pi)
    return gains


def _step_fit(readings: np.ndarray, drive: float) -> tuple[float, float]:
    """Gain and offset of one attenuator from its three steps' readings ``(3, rows, cols)``: the response
    is rank one, ``A + cos((drive + offset) / 2) g u v^T`` (its sign is a symmetry of what is seen)."""
    x = (drive + STEPS) / 2
    basis = np.stack([np.ones(3), np.cos(x), np.sin(x)], 1)
    coef = np.linalg.solve(basis, readings.reshape(3, -1)).reshape(readings.shape)
    b_mat, c_mat = coef[1], coef[2]
    u, _, vt = np.linalg.svd(b_mat if np.linalg.norm(b_mat) > np.linalg.norm(c_mat) else c_mat)
    rank1 = np.outer(u[:, 0], vt[0])
    b, c = float((b_mat * rank1).sum()), float((c_mat * rank1).sum())
    return math.hypot(b, c), 2 * math.atan2(-c, b)  # transmission cos((drive + offset) / 2) * (+-1)


def quarter_turns(
    read: Callable[[np.ndarray], np.ndarray],
    topo: Topology,
    drive: np.ndarray,
    base: np.ndarray,
    groups: list[list[list[int]]],
    whole: bool = True,
) -> list[dict]:
    """Per mesh, each MZI's quarter-turn response as ``read`` gives it (``M_k`` when ``whole``, else
    ``M_k X^T`` read through a subset X of the inputs): paper ``[M_k]``; svd ``[M_k M1^-1 (U), M1^-1 M_k
    (V)]``, or with a subset ``[M_k X^T (U), M1^-1 M_k X^T (V)]`` (the U mesh's change is then seen
    through ``M1 X^T``).  Every MZI of a group is turned in one setting and gets that setting's reading."""
    base_inv = np.linalg.pinv(base) if topo.name == "svd" else None
    order = (1, 0) if topo.name == "svd" else (0,)
    nm = topo.meshes[0].n_mzis
    out: list[dict] = []
    for mesh in order:
        found = {}
        for group in groups[mesh]:
            trial = drive.copy()
            trial[[mesh * nm + k for k in group]] += SWEEP
            m = read(trial)
            if base_inv is not None and mesh == 0:
                m = base_inv @ m
            elif base_inv is not None and whole:  # P B_k P^T
                m = m @ base_inv
            reading = th.as_tensor(m)
            found.update((k, reading) for k in group)
        out.append(found)
    return out
