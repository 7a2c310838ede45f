"""Heater power: the cheapest of the many phase settings that give one matrix, and what a naive setting
costs.

A thermo-optic shifter's power grows with its drive phase (``P = V^2 / R``; for the power law
``phase = pi (V / V_pi)^2`` that is ``P = P_pi * drive / pi``).  The drive a phase needs is
``(phase - offset) mod 4 pi``, so with fabrication offsets spread over a period a naive setting drives
each heater half a period on average (``2 P_pi`` under the power law).  Three symmetries of the ideal
mesh give cheaper settings of the same matrix (conventions of :mod:`sb3_photonic_snn.photonics.mesh`):

* ``theta -> theta + 2 pi`` turns an MZI block ``R(theta/2)`` into ``-R(theta/2)``: a sign on its two
  output waveguides (exact for a push-pull MZI with imperfect couplers too);
* a block whose two inputs carry opposite signs equals those signs after ``R(-theta/2)``, so signs pass
  through the mesh at the price of mirroring the angle;
* signed attenuators absorb the signs that reach them, and ``cos(a/2)`` is even in ``a``.

:func:`cheapest_phases` walks each mesh once, choosing at every MZI the cheaper of its two equivalent
drives and carrying the signs on, and lets the attenuators absorb what arrives (a greedy choice: each
control ends at the cheaper of two drives half a period apart, so on average about half the naive
power).  The ideal matrix is unchanged to round-off; crosstalk and coupler errors make the real chip
differ slightly, which the in-situ refinement that follows programming measures and removes.
Nothing here knows about RL.
"""

from __future__ import annotations

import math

import numpy as np

from sb3_photonic_snn.photonics.chip import ChipConfig, PhaseLaw
from sb3_photonic_snn.photonics.mesh import MeshLayout, Topology

TURN = 4 * math.pi  # one full turn of an MZI's rotation angle theta / 2
HALF = 2 * math.pi


def drive_power_w(law: PhaseLaw, p_pi_mw: float, drive: np.ndarray) -> np.ndarray:
    """Electrical power of heaters at these drive phases (``R`` from ``P_pi`` at ``V_pi``)."""
    r_ohm = law.v_pi**2 / (p_pi_mw * 1e-3)
    return law.voltage(drive) ** 2 / r_ohm


def naive_heater_power_w(config: ChipConfig, n_controls: int, samples: int = 4096) -> float:
    """Expected power of a setting that ignores the symmetries, with offsets uniform over a period:
    every drive uniform in ``[0, 4 pi)`` (``2 P_pi`` a heater under the power law)."""
    drives = (np.arange(samples) + 0.5) * TURN / samples
    return float(n_controls * drive_power_w(config.law, config.p_pi_mw, drives).mean())


class _Chooser:
    """Per-control cost of a total phase, given the offset table and the drive law."""

    def __init__(self, offsets: np.ndarray, law: PhaseLaw) -> None:
        self.offsets, self.law = offsets, law

    def cost(self, k: int, phase: float) -> float:
        return float(self.law.voltage(np.mod(phase - self.offsets[k], TURN)) ** 2)

    def pick(self, k: int, candidates: tuple[float, float]) -> int:
        """Index of the cheaper of two equivalent phases of control ``k``."""
        return int(self.cost(k, candidates[1]) < self.cost(k, candidates[0]))


def _walk(
    tops: np.ndarray, phases: np.ndarray, controls: np.ndarray, signs: np.ndarray, chooser: _Chooser
) -> tuple[np.ndarray, np.ndarray]:
    """MZIs in the order given (``tops[k]``: upper mode of MZI ``k``, ``controls[k]``: its control
    index), carrying ``signs`` (one per mode) from each to the next.

    Each MZI sees the signs on its two modes: equal ones pass it (``theta`` or ``theta + 2 pi``), opposite
    ones mirror it (``-theta`` or ``-theta + 2 pi``); the ``+ 2 pi`` choice flips both.  The same rule
    holds walking a mesh backwards from its outputs, with the signs pushed towards its inputs."""
    new, signs = phases.copy(), signs.copy()
    for k, (i, control) in enumerate(zip(tops, controls, strict=True)):
        theta = phases[k] if signs[i] == signs[i + 1] else -phases[k]
        flip = chooser.pick(int(control), (theta, theta + HALF))
        new[k] = theta + flip * HALF
        if flip:
            signs[i : i + 2] *= -1
    return new, signs


def _forwards(layout: MeshLayout, phases: np.ndarray, first: int, signs: np.ndarray, chooser: _Chooser):
    return _walk(layout.top, phases, first + np.arange(layout.n_mzis), signs, chooser)


def _backwards(layout: MeshLayout, phases: np.ndarray, first: int, chooser: _Chooser):
    """A mesh walked from its outputs (which keep their signs) to its inputs."""
    order = np.arange(layout.n_mzis)[::-1]
    new, signs = _walk(layout.top[order], phases[order], first + order, np.ones(layout.modes), chooser)
    return new[::-1], signs


def _attenuators(atten: np.ndarray, signs: np.ndarray, first: int, chooser: _Chooser) -> np.ndarray:
    """Attenuators that absorb ``signs``: ``cos(a'/2) = sign * cos(a/2)`` from ``+-a`` (+ 2 pi)."""
    out = atten.copy()
    for j, (a, s) in enumerate(zip(atten, signs, strict=True)):
        shift = 0.0 if s > 0 else HALF
        candidates = (a + shift, -a + shift)
        out[j] = candidates[chooser.pick(first + j, candidates)]
    return out


def cheapest_phases(
    topology: Topology, phases: np.ndarray, offsets: np.ndarray | float = 0.0, law: PhaseLaw | None = None
) -> np.ndarray:
    """Total phases with the same ideal matrix as ``phases`` and (greedily) the least heater power for
    this offset table and drive law; see the module docstring."""
    phases = np.asarray(phases, dtype=np.float64)
    if phases.shape != (topology.n_controls,):
        raise ValueError(f"expected {topology.n_controls} phases, got shape {phases.shape}")
    offsets = np.broadcast_to(np.asarray(offsets, dtype=np.float64), phases.shape)
    chooser = _Chooser(offsets, law if law is not None else PhaseLaw())
    n, n_mesh = topology.n, topology.n_mesh_controls
    if topology.name == "paper":
        return _cheapest_paper(topology, phases, chooser)
    v, u = topology.meshes
    new_v, s_v = _forwards(v, phases[: v.n_mzis], 0, np.ones(n), chooser)
    new_u, t_u = _backwards(u, phases[v.n_mzis : n_mesh], v.n_mzis, chooser)
    new_a = _attenuators(phases[n_mesh:], s_v * t_u, n_mesh, chooser)
    return np.concatenate([new_v, new_u, new_a])


def _cheapest_paper(topology: Topology, phases: np.ndarray, chooser: _Chooser) -> np.ndarray:
    """The paper topology: mode N carries no light in and is not read out, so its sign is free at the
    input (both are tried) and ignored at the output."""
    n, mesh = topology.n, topology.meshes[0]
    best, best_cost = phases, math.inf
    for free in (1.0, -1.0):
        signs = np.ones(n + 1)
        signs[n] = free
        new_mesh, out = _forwards(mesh, phases[: mesh.n_mzis], 0, signs, chooser)
        new = np.concatenate([new_mesh, _attenuators(phases[mesh.n_mzis :], out[:n], mesh.n_mzis, chooser)])
        cost = sum(chooser.cost(k, p) for k, p in enumerate(new))
        if cost < best_cost:
            best, best_cost = new, cost
    return best
