"""In-situ characterization of a chip's phase offsets, through the backend protocol only.

A model start (``spgd_calibrate(init='model')``) needs each shifter's phase offset: with offsets uniform in
[0, 2 pi) the ideal-model voltages land on a random-looking matrix.  This finds a table of offsets from
measurements alone (``set_voltages`` + ``measure`` of the unit inputs), using the chip's design
(topology) and datasheet phase law.  Both topologies start the same way:

1. Attenuators, 3 settings each.  The response to attenuator j is rank one (``svd``:
   ``A + cos((theta + o_j) / 2) g u_j v_j^T``; ``paper``: row j alone), which gives its offset; then every
   attenuator is set to full transmission so that the base matrix ``M1`` is well conditioned.
2. One sweep of every mesh MZI k by a quarter turn (pi/2 of drive phase).  Turning MZI k multiplies the
   mesh by ``Q^T B_k Q`` on its input side, Q being the columns before k (``B_k``: the quarter turn on
   its two modes), and by ``P B_k P^T`` on its output side, P the columns after k.

Then the angles are peeled column by column, each column fitted to the sweeps of the next one given the
columns already found.  A sweep's term ties two neighbouring angles of the column, so each column's loss
is a chain, minimized exactly over a grid by dynamic programming and refined by L-BFGS from there
(``chain_fit.py``); random restarts of a joint fit, used before, miss at N = 32:

* ``svd`` (U mesh, attenuators, V mesh; all N modes seen): ``M_k M1^-1 = P B_k P^T`` for U,
  ``M1^-1 M_k = Q^T B_k Q`` for V, each mesh peeled from its outer end; the two columns next to the
  attenuators and the attenuators come from a last fit to ``M1`` and to a second base with every other
  attenuator at half transmission (with equal ones, odd N shows only the sum of those columns' angles).
* ``paper`` (one (N+1)-mode mesh, N modes seen): the unseen mode is recovered from orthogonality.
  ``M1 / g`` is the top-left block of the mesh matrix O, with g the chip's gain (N - 1 of its singular
  values equal g); the block's missing column c follows from ``c c^T = I - M1 M1^T / g^2``.  The seen
  part of a sweep is then ``M_k / g = [M1 / g, c] Q^T B_k Q [:, :N]``: the columns are peeled from the
  input side, the attenuators' unknown signs cancel, and the last column and the attenuators come from
  a last fit to ``M1``.  The sign of c: for even N either fits (a symmetry of what is seen); for odd N
  only one does, so the first two columns are peeled with both and the better is kept.

A half-turn sweep would be blind to an angle's sign.  The table is right up to the mesh's symmetries
(e.g. a whole column shifted by 2 pi), which change no matrix.  Cost: ``N x 3 + 1`` settings plus one
per mesh MZI (svd: one more, the second base), each of N inputs, except that a chip read with Hadamard
inputs (past 16) reads each MZI's turn with ``turn_inputs`` of them (``max(16, N/4)``): a turn changes
the mesh by a rank-2 term with two unknown angles in its column's fit (on svd the U mesh's turns are then
seen through ``M1 X^T``, the V mesh's through X after ``M1^-1``).  At N = 16, svd 4,656 measurements,
paper 2,960 (about 2 s of fitting per attempt); paper at N = 32, 11,552 (20,000 with every input).  The
attempts shift the fits' grids.  No RL imports.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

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
from sb3_photonic_snn.calibration.meter import Coordinates, Meter, auto_probe, probe_set
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.chip import PhaseLaw
from sb3_photonic_snn.photonics.counts import is_count
from sb3_photonic_snn.photonics.mesh import Topology, rotation_blocks

SWEEP = math.pi / 2  # drive phase of each MZI sweep
RESTARTS = 12
ATTENUATOR_STEP = 2 * math.pi / 3  # drive phase of the svd's second base: transmission 1 -> 1/2
TURN_INPUTS = 16  # the fewest Hadamard inputs that read a quarter turn by default; N/4 past N = 64
ATTEMPTS = 3  # peelings of the same measurements, each on grids shifted by a third of a step


@dataclass
class Characterization:
    """A phase-offset table (rad per control, ``phase = drive + offset``) and what it cost.

    :param offsets: the table.
    :param n_measurements: what the characterization measured.
    :param residual: ``1 - cos`` between the model with this table and the chip at the base setting.
    :param candidates: every attempt's table, best first.
    """

    offsets: np.ndarray
    n_measurements: int
    residual: float  # 1 - cos between the model with this table and the chip, at the base setting
    candidates: list[np.ndarray] = field(default_factory=list)  # every attempt's table, best first


def characterize_offsets(
    backend: PhotonicBackend,
    topology: Topology | None = None,
    phase_law: PhaseLaw | None = None,
    seed: int = 0,
    progress: Callable[[str, int], object] | None = None,
    attempts: int = ATTEMPTS,
    probe: str = "auto",
    turn_inputs: int | None = None,
    reads: int = 1,
) -> Characterization:
    """Measure a phase-offset table of a chip of either topology (see the module docstring).

    ``topology`` and ``phase_law`` default to the backend's own attributes; ``progress(stage, n_measured)``
    is called as each of the ``2 + attempts`` stages finishes ('attenuators', 'sweeps', 'fit 1', ...).
    The fits run ``attempts`` times on the same measurements (no extra cost on the chip) and the table
    that best reproduces the base matrix is kept.

    :param backend: the chip.
    :param topology: its mesh design (default: ``backend.topology``).
    :param phase_law: its voltage-to-phase law (default: ``backend.phase_law``).
    :param seed: the seed of the base setting and of the fits' restarts.
    :param progress: called as ``progress(stage, measurements)`` after each stage.
    :param attempts: fits of the same measurements.
    :param probe: the inputs of each reading: ``"basis"``, ``"hadamard"`` (+-1 inputs, N times less noise
        variance), or ``"auto"``: hadamard past 16 inputs.  (A ``"data"`` probe of a calibration reads
        the matrix here from the unit inputs.)
    :param turn_inputs: with the Hadamard probe: how many of its input vectors read each MZI's quarter
        turn (a random subset of its rows, the same for every turn); None: ``max(16, N / 4)``
        (measured on typical paper chips: 16 at N = 64 reach 0.997 of the ceiling as every input does;
        at N = 128, 16 reach 0.960 and 32 0.981); N or more: all.  A turn changes the mesh by a rank-2
        term whose column fit has two unknown angles, so a few inputs pin it, and the turns are most of
        the cost (one reading per MZI).  The unit inputs read every input.
    :param reads: readouts averaged into every reading (each costs ``reads`` times the measurements).
        A reading's noise is a fixed fraction of the full scale while the signal falls with the path's
        loss, so a long lossy mesh needs it: on a typical svd chip at N = 128 (257 MZIs, 25.7 dB) one
        reading's signal-to-noise ratio is about 1.4 (``CalibrationResult.read_snr``).
    """
    if not is_count(reads):
        raise ValueError(f"reads must be an int >= 1, got {reads!r}")
    topology = topology if topology is not None else getattr(backend, "topology", None)
    phase_law = phase_law if phase_law is not None else getattr(backend, "phase_law", None)
    if not isinstance(topology, Topology) or phase_law is None:
        raise ValueError("characterization needs the chip's topology and phase law")
    if topology.n_controls != backend.n_controls:
        raise ValueError(f"topology has {topology.n_controls} controls, backend has {backend.n_controls}")
    probe = auto_probe("basis" if probe == "data" else probe, backend.n_inputs)
    meter = Meter(backend, inputs=probe_set(probe, backend.n_inputs))
    coords = Coordinates(backend, phase_law, 0.0)
    if not coords.periodic:
        raise ValueError("characterization needs every shifter to span 4 pi of phase")
    turns = _turn_count(meter, topology, turn_inputs)

    def read(drive: np.ndarray) -> np.ndarray:
        return meter.as_matrix(meter.repeated(coords.wrapped_voltages(drive), reads)[0])

    rng = np.random.default_rng(seed)
    drive = rng.uniform(0, 4 * math.pi, topology.n_controls) + coords.lo
    gains = _measure_attenuators(read, topology, drive)
    if progress is not None:
        progress("attenuators", meter.count)
    base = read(drive)
    turn_probe, read_turn = None, read
    if turns is not None:  # a random subset: rows of a Sylvester matrix taken in order repeat columns
        turn_probe = meter.inputs[np.sort(rng.choice(meter.inputs.shape[0], turns, replace=False))]

        def read_turn(drive: np.ndarray) -> np.ndarray:  # M X^T: the subset's readings (outputs, inputs)
            return meter.repeated(coords.wrapped_voltages(drive), reads, turn_probe)[0].T

    # svd: a second base with every other attenuator at half transmission.  With all of them equal, the
    # 2x2 blocks of the two columns beside them (same parity for odd N) show only the sum of the two
    # angles; unequal transmissions pin each (one more setting)
    split = None
    if topology.name == "svd":
        split = drive.copy()
        split[topology.n_mesh_controls :] += split_shift(topology.n)
        split = read(split)
    sweeps = _measure_sweeps(read_turn, topology, drive, base, whole=turn_probe is None)
    if progress is not None:
        progress("sweeps", meter.count)
    fitter = _Peeling(topology, rng, turn_probe)
    found = []
    for attempt in range(attempts):  # the fits differ per attempt: rank tables by how well they explain M1
        fitter.attempt = attempt
        if topology.name == "svd":
            phases = fitter.peel_svd(*sweeps, base, float(np.mean(gains)), split)
        else:
            phases = fitter.peel_paper(sweeps[0], base)
        with th.no_grad():
            model = topology.ideal_matrix(th.as_tensor(phases)).numpy()
        residual = 1.0 - abs(float(np.sum(model * base) / (np.linalg.norm(model) * np.linalg.norm(base))))
        found.append((residual, phases - drive))
        if progress is not None:
            progress(f"fit {attempt + 1}", meter.count)
    found.sort(key=lambda f: f[0])
    return Characterization(
        offsets=found[0][1],
        n_measurements=meter.count,
        residual=found[0][0],
        candidates=[f[1] for f in found],
    )


def _turn_count(meter: Meter, topology: Topology, turn_inputs: int | None) -> int | None:
    """How many of the meter's Hadamard inputs read each quarter turn (default ``max(TURN_INPUTS, N/4)``);
    None: the whole probe (the unit inputs, or ``turn_inputs`` >= N).  Checked before anything is
    measured."""
    n = meter.inputs.shape[0]
    if turn_inputs is not None and not (isinstance(turn_inputs, int) and turn_inputs >= 2):
        raise ValueError(f"turn_inputs must be None or an int >= 2, got {turn_inputs!r}")
    if meter.basis:
        if turn_inputs is not None and turn_inputs < n:
            raise ValueError("turn_inputs < N needs the Hadamard probe")
        return None
    k = max(TURN_INPUTS, meter.backend.n_inputs // 4) if turn_inputs is None else turn_inputs
    return None if k >= n else k


def split_shift(n: int) -> np.ndarray:
    """The attenuators' drive shift of the svd's second base: every other one by ``ATTENUATOR_STEP``."""
    shift = np.zeros(n)
    shift[1::2] = ATTENUATOR_STEP
    return shift


def _measure_attenuators(
    read: Callable[[np.ndarray], np.ndarray], topo: Topology, drive: np.ndarray
) -> list[float]:
    """Offsets of the attenuators (set into ``drive`` at full transmission) and the gain."""
    gains = []
    shifts = np.array([0.0, 4 * math.pi / 3, 8 * math.pi / 3])
    for j in range(topo.n):
        k = topo.n_mesh_controls + j
        rows = []
        for d in shifts:
            trial = drive.copy()
            trial[k] += d
            rows.append(read(trial).ravel())
        x = (drive[k] + shifts) / 2
        coef = np.linalg.solve(np.stack([np.ones(3), np.cos(x), np.sin(x)], 1), np.array(rows))
        b_mat, c_mat = coef[1].reshape(topo.n, topo.n), coef[2].reshape(topo.n, topo.n)
        u, _, vt = np.linalg.svd(b_mat if np.linalg.norm(b_mat) > np.linalg.norm(c_mat) else c_mat)
        rank1 = np.outer(u[:, 0], vt[0])
        b, c = float((b_mat * rank1).sum()), float((c_mat * rank1).sum())
        gains.append(math.hypot(b, c))
        offset = 2 * math.atan2(-c, b)  # transmission cos((drive + offset) / 2) * (+-1)
        drive[k] = np.mod(-offset - drive[k], 4 * math.pi) + drive[k]  # drive + offset = 0 (mod 4 pi)
    return gains


def _measure_sweeps(
    read: Callable[[np.ndarray], np.ndarray],
    topo: Topology,
    drive: np.ndarray,
    base: np.ndarray,
    whole: bool = True,
) -> list[dict]:
    """Per mesh, each MZI's quarter-turn response as ``read`` gives it (``M_k`` when ``whole``, else
    ``M_k X^T`` read through a subset X of the inputs): paper ``[M_k]``; svd ``[M_k M1^-1 (U), M1^-1 M_k
    (V)]``, or with a subset ``[M_k X^T (U), M1^-1 M_k X^T (V)]`` (the U mesh's change is then seen
    through ``M1 X^T``)."""
    base_inv = np.linalg.pinv(base) if topo.name == "svd" else None
    order = (1, 0) if topo.name == "svd" else (0,)
    nm = topo.meshes[0].n_mzis
    out: list[dict] = []
    for mesh in order:
        found = {}
        for k in range(nm):
            trial = drive.copy()
            trial[mesh * nm + k] += SWEEP
            m = read(trial)
            if base_inv is not None and mesh == 0:
                m = base_inv @ m
            elif base_inv is not None and whole:  # P B_k P^T
                m = m @ base_inv
            found[k] = th.as_tensor(m)
        out.append(found)
    return out


class _Peeling:
    """The fits of :func:`characterize_offsets`, on one topology's layout."""

    def __init__(
        self, topology: Topology, rng: np.random.Generator, turn_probe: np.ndarray | None = None
    ) -> None:
        self.topo, self.rng = topology, rng
        self.turn_probe = turn_probe  # (k, N): the turns were read as M_k X^T
        self.layout = topology.meshes[0]  # the svd topology's two meshes share one layout
        self.n, self.nm, self.modes = topology.n, self.layout.n_mzis, self.layout.modes
        self.cols = self.layout.column_slices
        self.att0 = topology.n_mesh_controls
        self.quarter = rotation_blocks(th.tensor([SWEEP], dtype=th.float64))[0]
        self.attempt = 0  # shifts the grids of the column fits, so that attempts differ

    def _column(self, c: int, angles: th.Tensor) -> th.Tensor:
        blocks = rotation_blocks(angles)
        m = th.eye(self.modes, dtype=th.float64)
        for i, k in enumerate(range(*self.cols[c])):
            top = int(self.layout.top[k])
            m = m.clone()
            m[top : top + 2, top : top + 2] = blocks[i]
        return m

    def _fit(
        self, sizes: list[int], loss_fn: Callable[..., th.Tensor], restarts: int, start: list | None = None
    ) -> list[th.Tensor]:
        """A local L-BFGS fit from ``start`` (given), or the best of ``restarts`` random starts."""
        if start is not None:
            starts = [start]
        else:
            starts = [[self.rng.uniform(0, 4 * math.pi, size) for size in sizes] for _ in range(restarts)]
        best: tuple[float, list[th.Tensor]] | None = None
        for point in starts:
            ys = [th.tensor(np.asarray(y, dtype=np.float64), requires_grad=True) for y in point]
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
            angles = self._chain_fit(terms, c)
            total += chain_value(terms, angles)
            y = th.as_tensor(angles)
            found.append(y)
            before = self._column(c, y) @ before
        return total, before, found
