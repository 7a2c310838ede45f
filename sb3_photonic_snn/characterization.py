"""In-situ characterization of an svd chip's phase offsets, through the backend protocol only.

A model start (``spgd_calibrate(init='model')``) needs each shifter's phase offset: with offsets uniform in
[0, 2 pi) the ideal-model voltages land on a random-looking matrix.  This finds a table of offsets from
measurements alone (``set_voltages`` + ``measure`` of the unit inputs), using the chip's design
(topology) and datasheet phase law.  Steps, for the ``svd`` topology (U mesh, attenuators, V mesh):

1. Attenuators, 3 settings each.  The response to attenuator j is rank one,
   ``A + cos((theta + o_j) / 2) g u_j v_j^T``, which gives its offset and the chip's gain; then every
   attenuator is set to full transmission so that the base matrix ``M1`` is well conditioned.
2. One sweep of every mesh MZI k by a quarter turn (pi/2 of drive phase).  For the U mesh
   ``M_k M1^-1 = P B_k P^T``, P being the U columns after k; for the V mesh ``M1^-1 M_k = Q^T B_k Q``, Q the
   V columns before k.  Peeling: the angles of column c+1 of U (c-1 of V) are fitted to the sweeps of
   column c, given the columns already found; the two columns next to the attenuators and the
   attenuators come from a last fit to ``M1``.  (A half-turn sweep is blind to an angle's sign there.)

The table is right up to the mesh's symmetries (e.g. a whole column shifted by 2 pi), which change no
matrix.  Cost at N=16: 16 x 3 + 1 + 240 settings of 16 inputs = 4,640 measurements.  The fits are
small L-BFGS problems with restarts (about a minute at N=16, three attempts).  No RL imports.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch as th

from sb3_photonic_snn.photonics.chip import PhaseLaw, PhotonicBackend
from sb3_photonic_snn.photonics.mesh import Topology, rotation_blocks

SWEEP = math.pi / 2  # drive phase of each MZI sweep
RESTARTS = 12


@dataclass
class Characterization:
    """A phase-offset table (rad per control, ``phase = drive + offset``) and what it cost."""

    offsets: np.ndarray
    n_measurements: int
    residual: float  # 1 - cos between the model with this table and the chip, at the base setting
    candidates: list[np.ndarray] = field(default_factory=list)  # every attempt's table, best first


class _Chip:
    """The backend seen as drive phases in, measured matrix (out, in) out, counting measurements."""

    def __init__(self, backend: PhotonicBackend, law: PhaseLaw) -> None:
        self.backend, self.law = backend, law
        self.eye = np.eye(backend.n_inputs)
        lo, hi = (np.asarray(b, dtype=np.float64) for b in backend.voltage_bounds)
        self.lo = law.phase(lo)
        if np.any(law.phase(hi) - self.lo < 4 * math.pi):
            raise ValueError("characterization needs every shifter to span 4 pi of phase")
        self.count = 0

    def matrix(self, drive: np.ndarray) -> np.ndarray:
        self.backend.set_voltages(self.law.voltage(np.mod(drive - self.lo, 4 * math.pi) + self.lo))
        self.count += len(self.eye)
        return np.asarray(self.backend.measure(self.eye), dtype=np.float64).T


def characterize_offsets(
    backend: PhotonicBackend,
    topology: Topology | None = None,
    phase_law: PhaseLaw | None = None,
    seed: int = 0,
    progress: Callable[[str, int], object] | None = None,
    attempts: int = 3,
) -> Characterization:
    """Measure a phase-offset table of an ``svd``-topology chip (see the module docstring).

    ``topology`` and ``phase_law`` default to the backend's own attributes; ``progress(stage, n_measured)``
    is called as the stages finish.  The fits run ``attempts`` times on the same measurements (no extra
    cost on the chip) and the table that best reproduces the base matrix is kept.  Raises ValueError for
    other topologies (the paper topology reads only N of its N+1 modes, and these identities do not hold
    there).
    """
    topology = topology if topology is not None else getattr(backend, "topology", None)
    phase_law = phase_law if phase_law is not None else getattr(backend, "phase_law", None)
    if not isinstance(topology, Topology) or phase_law is None:
        raise ValueError("characterization needs the chip's topology and phase law")
    if topology.name != "svd":
        raise ValueError(
            f"in-situ characterization exists for the 'svd' topology only, not {topology.name!r}; "
            "pass an offset table from a lab characterization instead"
        )
    if topology.n_controls != backend.n_controls:
        raise ValueError(f"topology has {topology.n_controls} controls, backend has {backend.n_controls}")
    chip = _Chip(backend, phase_law)
    rng = np.random.default_rng(seed)
    drive = rng.uniform(0, 4 * math.pi, topology.n_controls) + chip.lo
    fitter = _Peeling(topology, rng)
    gains = fitter.attenuators(chip, drive)
    if progress is not None:
        progress("attenuators", chip.count)
    base = chip.matrix(drive)
    base_inv = np.linalg.pinv(base)
    sweeps_u, sweeps_v = fitter.sweeps(chip, drive, base_inv)
    if progress is not None:
        progress("sweeps", chip.count)
    found = []
    for _ in range(attempts):  # the fits restart at random: rank the tables by how well they explain M1
        phases = fitter.peel(sweeps_u, sweeps_v, base, float(np.mean(gains)))
        with th.no_grad():
            model = topology.ideal_matrix(th.as_tensor(phases)).numpy()
        residual = 1.0 - abs(float(np.sum(model * base) / (np.linalg.norm(model) * np.linalg.norm(base))))
        found.append((residual, phases - drive))
    found.sort(key=lambda f: f[0])
    if progress is not None:
        progress("fits", chip.count)
    return Characterization(
        offsets=found[0][1],
        n_measurements=chip.count,
        residual=found[0][0],
        candidates=[f[1] for f in found],
    )


class _Peeling:
    """The fits of :func:`characterize_offsets`, on one topology's layout."""

    def __init__(self, topology: Topology, rng: np.random.Generator) -> None:
        self.topo, self.rng = topology, rng
        self.layout = topology.meshes[0]
        self.n, self.nm = topology.n, self.layout.n_mzis
        self.cols = self.layout.column_slices
        self.att0 = 2 * self.nm
        self.quarter = rotation_blocks(th.tensor([SWEEP], dtype=th.float64))[0]

    def attenuators(self, chip: _Chip, drive: np.ndarray) -> list[float]:
        """Offsets of the attenuators (set into ``drive`` at full transmission) and the gain."""
        gains = []
        shifts = np.array([0.0, 4 * math.pi / 3, 8 * math.pi / 3])
        for j in range(self.n):
            k = self.att0 + j
            rows = []
            for d in shifts:
                trial = drive.copy()
                trial[k] += d
                rows.append(chip.matrix(trial).ravel())
            x = (drive[k] + shifts) / 2
            coef = np.linalg.solve(np.stack([np.ones(3), np.cos(x), np.sin(x)], 1), np.array(rows))
            b_mat, c_mat = coef[1].reshape(self.n, self.n), coef[2].reshape(self.n, self.n)
            u, _, vt = np.linalg.svd(b_mat if np.linalg.norm(b_mat) > np.linalg.norm(c_mat) else c_mat)
            rank1 = np.outer(u[:, 0], vt[0])
            b, c = float((b_mat * rank1).sum()), float((c_mat * rank1).sum())
            gains.append(math.hypot(b, c))
            offset = 2 * math.atan2(-c, b)  # transmission cos((drive + offset) / 2) * (+-1)
            drive[k] = np.mod(-offset - drive[k], 4 * math.pi) + drive[k]  # drive + offset = 0 (mod 4 pi)
        return gains

    def sweeps(self, chip: _Chip, drive: np.ndarray, base_inv: np.ndarray) -> tuple[dict, dict]:
        out_u, out_v = {}, {}
        for mesh, out in ((1, out_u), (0, out_v)):
            for k in range(self.nm):
                trial = drive.copy()
                trial[mesh * self.nm + k] += SWEEP
                m = chip.matrix(trial)
                out[k] = th.as_tensor(m @ base_inv if mesh == 1 else base_inv @ m)
        return out_u, out_v

    def _column(self, c: int, angles: th.Tensor) -> th.Tensor:
        blocks = rotation_blocks(angles)
        m = th.eye(self.n, dtype=th.float64)
        for i, k in enumerate(range(*self.cols[c])):
            top = int(self.layout.top[k])
            m = m.clone()
            m[top : top + 2, top : top + 2] = blocks[i]
        return m

    def _turn(self, k: int) -> th.Tensor:
        top = int(self.layout.top[k])
        m = th.eye(self.n, dtype=th.float64)
        m[top : top + 2, top : top + 2] = self.quarter
        return m

    def _fit(self, sizes: list[int], loss_fn: Callable[..., th.Tensor], restarts: int) -> list[th.Tensor]:
        best: tuple[float, list[th.Tensor]] | None = None
        for _ in range(restarts):
            ys = [
                th.tensor(self.rng.uniform(0, 4 * math.pi, s), dtype=th.float64, requires_grad=True)
                for s in sizes
            ]
            opt = th.optim.LBFGS(ys, max_iter=150, line_search_fn="strong_wolfe")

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

    def peel(self, sweeps_u: dict, sweeps_v: dict, base: np.ndarray, gain: float) -> np.ndarray:
        cols, nm, n_cols = self.cols, self.nm, len(self.cols)
        size = [b - a for a, b in cols]
        phases = np.zeros(self.topo.n_controls)
        after = th.eye(self.n, dtype=th.float64)  # U columns found so far, from the output side
        for c in range(n_cols - 1, 0, -1):

            def loss_u(y: th.Tensor, c: int = c, after: th.Tensor = after) -> th.Tensor:
                p = after @ self._column(c, y)
                return sum(((p @ self._turn(k) @ p.T - sweeps_u[k]) ** 2).sum() for k in range(*cols[c - 1]))

            (y,) = self._fit([size[c]], loss_u, RESTARTS)
            phases[nm + cols[c][0] : nm + cols[c][1]] = y.numpy()
            after = after @ self._column(c, y)
        before = th.eye(self.n, dtype=th.float64)  # V columns found so far, from the input side
        for c in range(n_cols - 1):

            def loss_v(y: th.Tensor, c: int = c, before: th.Tensor = before) -> th.Tensor:
                q = self._column(c, y) @ before
                return sum(((q.T @ self._turn(k) @ q - sweeps_v[k]) ** 2).sum() for k in range(*cols[c + 1]))

            (y,) = self._fit([size[c]], loss_v, RESTARTS)
            phases[cols[c][0] : cols[c][1]] = y.numpy()
            before = self._column(c, y) @ before
        middle = th.as_tensor(after.T.numpy() @ base @ before.T.numpy() / gain)

        def loss_mid(yu: th.Tensor, yv: th.Tensor, att: th.Tensor) -> th.Tensor:
            m = self._column(0, yu) @ th.diag(th.cos(att / 2)) @ self._column(n_cols - 1, yv)
            return ((m - middle) ** 2).sum()

        yu, yv, att = self._fit([size[0], size[-1], self.n], loss_mid, 2 * RESTARTS)
        phases[nm + cols[0][0] : nm + cols[0][1]] = yu.numpy()
        phases[cols[-1][0] : cols[-1][1]] = yv.numpy()
        phases[self.att0 :] = att.numpy()
        return phases
