"""UNFINISHED EXPERIMENT (issue #4): characterize an svd chip's phase offsets through the protocol.

    python benchmarks/experiments/offset_peeling.py [--preset offsets|typical] [--seed 0]

Not part of the package and not a working characterization: it records how far the idea got.

1. Attenuators: 3 settings each.  The response to attenuator j is rank-1,
   ``A + cos((theta + o_j)/2) g u_j v_j^T``, so its offset (mod 2 pi), the gain g and u_j v_j^T follow
   exactly.  Then every attenuator is set to |t| = 1, so the base matrix M1 is invertible.
2. Sweeps: every mesh MZI k once by +pi.  For the U mesh (after the attenuators)
   ``M_k M1^-1 = P B_k P^T`` with P the U columns after k; for the V mesh ``M1^-1 M_k = Q^T B_k Q`` with Q
   the V columns before k.  Peeling: fit column c+1 of U (c-1 of V) to the sweeps of column c, given the
   columns already found (small L-BFGS fits with restarts); the two columns next to the attenuators and
   the attenuators themselves come from a last fit to M1.
3. Repair: whole-column 2 pi shifts and single 2 pi shifts, kept when they lower the prediction error on a
   few extra random settings.

Measured with this script on the offsets-only chip (seed 0, N=16, 4,752 measurements): the peeled table
reproduces M1 and every sweep exactly (in a scratch run of the same steps), yet only 68 % of the offsets
are right; 32 % sit in gauge-equivalent branches (mostly whole columns shifted by 2 pi; a scratch run
also showed edge MZIs negated and sign swaps between the attenuators and their neighbours).  Programming
a target with it gives cos 0.731; the repair found no improving shift in this run (the scratch run,
with other validation settings, reached 0.86).  What is missing is a resolution
of those branches (sweeps by pi/2 see the orientation that pi sweeps do not, for instance).  The
``typical`` preset was not tried.  Uses the simulator's true offsets only to report the error.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch as th

from sb3_photonic_snn.photonics import ChipConfig, SimulatedChip
from sb3_photonic_snn.photonics.mesh import rotation_blocks
from sb3_photonic_snn.photonics.programming import cosine_similarity, program


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="offsets", choices=["offsets", "typical"])
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    th.set_default_dtype(th.float64)
    n = 16
    cfg = ChipConfig(phase_offsets=True) if args.preset == "offsets" else ChipConfig.preset(args.preset)
    chip = SimulatedChip("svd", n, cfg, seed=args.seed)
    topo, law = chip.topology, chip.phase_law
    lay = topo.meshes[0]
    nm, cols = lay.n_mzis, lay.column_slices
    n_cols, att0 = len(cols), 2 * lay.n_mzis
    eye = np.eye(n)
    count = [0]
    rng = np.random.default_rng(1)

    def meas(theta: np.ndarray) -> np.ndarray:
        chip.set_voltages(law.voltage(np.mod(theta, 4 * np.pi)))
        count[0] += n
        return chip.measure(eye).T

    theta = rng.uniform(0, 4 * np.pi, topo.n_controls)
    # 1. attenuators
    gains, o_att = [], np.zeros(n)
    shifts = np.array([0, 4 * np.pi / 3, 8 * np.pi / 3])
    for j in range(n):
        rows = []
        for d in shifts:
            t = theta.copy()
            t[att0 + j] += d
            rows.append(meas(t).ravel())
        x = (theta[att0 + j] + shifts) / 2
        coef = np.linalg.solve(np.stack([np.ones(3), np.cos(x), np.sin(x)], 1), np.array(rows))
        b_mat, c_mat = coef[1].reshape(n, n), coef[2].reshape(n, n)
        u, _, vt = np.linalg.svd(b_mat if np.linalg.norm(b_mat) > np.linalg.norm(c_mat) else c_mat)
        r = np.outer(u[:, 0], vt[0])
        b, c = (b_mat * r).sum(), (c_mat * r).sum()
        gains.append(math.hypot(b, c))
        o_att[j] = 2 * math.atan2(-c, b)
    theta[att0:] = np.mod(-o_att, 4 * np.pi)
    m1 = meas(theta)
    m1_inv = np.linalg.inv(m1)

    # 2. sweeps and peeling
    def generators(mesh: int) -> dict[int, th.Tensor]:
        out = {}
        for k in range(nm):
            t = theta.copy()
            t[mesh * nm + k] += np.pi
            mk = meas(t)
            out[k] = th.as_tensor(mk @ m1_inv if mesh == 1 else m1_inv @ mk)
        return out

    gen_u, gen_v = generators(1), generators(0)

    def column(c: int, y: th.Tensor) -> th.Tensor:
        blocks, m = rotation_blocks(y), th.eye(n)
        for i, k in enumerate(range(*cols[c])):
            top = int(lay.top[k])
            m = m.clone()
            m[top : top + 2, top : top + 2] = blocks[i]
        return m

    b_pi = rotation_blocks(th.tensor([np.pi]))[0]

    def sweep_block(k: int) -> th.Tensor:
        top, m = int(lay.top[k]), th.eye(n)
        m[top : top + 2, top : top + 2] = b_pi
        return m

    def fit(params: list[th.Tensor], loss_fn, starts: int) -> list[th.Tensor]:
        best = None
        for _ in range(starts):
            ys = [th.tensor(rng.uniform(0, 4 * np.pi, len(q)), requires_grad=True) for q in params]
            opt = th.optim.LBFGS(ys, max_iter=150, line_search_fn="strong_wolfe")

            def closure(ys=ys, opt=opt):
                opt.zero_grad()
                loss = loss_fn(*ys)
                loss.backward()
                return loss

            opt.step(closure)
            value = float(closure().detach())
            if best is None or value < best[0]:
                best = (value, [y.detach().clone() for y in ys])
        return best[1]

    est = np.zeros(topo.n_controls)
    after = th.eye(n)
    for c in range(n_cols - 1, 0, -1):  # U, from its output side
        ks = range(*cols[c - 1])
        (y,) = fit(
            [np.zeros(cols[c][1] - cols[c][0])],
            lambda y, after=after, c=c, ks=ks: sum(
                (((after @ column(c, y)) @ sweep_block(k) @ (after @ column(c, y)).T - gen_u[k]) ** 2).sum()
                for k in ks
            ),
            12,
        )
        est[nm + cols[c][0] : nm + cols[c][1]] = y.numpy()
        after = after @ column(c, y)
    before = th.eye(n)
    for c in range(n_cols - 1):  # V, from its input side
        ks = range(*cols[c + 1])
        (y,) = fit(
            [np.zeros(cols[c][1] - cols[c][0])],
            lambda y, before=before, c=c, ks=ks: sum(
                (((column(c, y) @ before).T @ sweep_block(k) @ (column(c, y) @ before) - gen_v[k]) ** 2).sum()
                for k in ks
            ),
            12,
        )
        est[cols[c][0] : cols[c][1]] = y.numpy()
        before = column(c, y) @ before
    x_mid = th.as_tensor(after.T.numpy() @ m1 @ before.T.numpy() / np.mean(gains))
    yu, yv, att = fit(
        [np.zeros(cols[0][1] - cols[0][0]), np.zeros(cols[-1][1] - cols[-1][0]), np.zeros(n)],
        lambda yu, yv, at: (
            (column(0, yu) @ th.diag(th.cos(at / 2)) @ column(n_cols - 1, yv) - x_mid) ** 2
        ).sum(),
        20,
    )
    est[nm + cols[0][0] : nm + cols[0][1]] = yu.numpy()
    est[cols[-1][0] : cols[-1][1]] = yv.numpy()
    est[att0:] = att.numpy()
    table = est - theta

    def report(label: str, off: np.ndarray) -> None:
        err = np.angle(np.exp(1j * (off - chip.offsets) / 2)) * 2
        w = np.random.default_rng(0).normal(size=(n, n))
        cos = cosine_similarity(meas(program(w, topo).phases - off), w)
        print(
            f"{label}: offsets right to 0.3 rad {np.mean(np.abs(err) < 0.3):.0%}, "
            f"off by 2 pi {np.mean(np.abs(np.abs(err) - 2 * np.pi) < 0.3):.0%}; "
            f"programmed target cos {cos:.3f}; {count[0]} measurements"
        )

    report("peeled", table)
    # 3. repair by 2 pi shifts, judged on a few extra random settings
    extra = [rng.uniform(0, 4 * np.pi, topo.n_controls) for _ in range(6)]
    seen = [meas(t) for t in extra]

    def prediction_error(off: np.ndarray) -> float:
        return float(
            np.mean(
                [
                    1 - abs(cosine_similarity(topo.ideal_matrix(th.as_tensor(t + off)).numpy(), m))
                    for t, m in zip(extra, seen, strict=True)
                ]
            )
        )

    groups = [np.arange(mesh * nm + a, mesh * nm + b) for mesh in (0, 1) for a, b in cols]
    groups += [np.array([k]) for k in range(topo.n_controls)]
    current = prediction_error(table)
    for _ in range(3):
        improved = False
        for idx in groups:
            trial = table.copy()
            trial[idx] += 2 * np.pi
            e = prediction_error(trial)
            if e < current - 1e-9:
                table, current, improved = trial, e, True
        if not improved:
            break
    report("repaired", table)


if __name__ == "__main__":
    main()
