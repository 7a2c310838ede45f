"""Calibration at scale: one N x N chip against a layer on tiles of 16 x 16 chips.

    python benchmarks/calibration_scale.py [--single 16 32 64 128] [--tiled 32 64 128] \
        [--topologies paper svd] [--targets 3] [--tag NAME] [--characterize-reads R]

Every row maps a random Gaussian target (std 0.4, seeds 7, 8, ...) onto `typical` chips with the
documented best settings, ``init='model', offsets='characterize', iterations=500`` (the plateau stop on):

* ``single N``: one chip of size N (chip seed 3), ``spgd_calibrate``;
* ``tiled N``: an N x N layer on (N/16)^2 typical 16 x 16 chips of the topology (chip seeds 3, 4, ...),
  ``calibrate`` (each tile in turn).

``--oracle N ...`` adds, to the one-chip rows of those sizes, the cosine over an oracle's: the best a fit
knowing the simulator's hidden parameters reaches on the same chip (:func:`oracle`).

Columns: the fraction of the ceiling (the topology's ``expressivity_ceiling`` of the target for one chip;
for tiles the tiled ceiling ``sqrt(sum_k c_k^2 |W_k|^2) / |W|`` over the blocks' own ceilings), the
measurements, the wall time, the stop and whether the result was flagged; a chip the characterization
refuses as too noisy (``NoisyChipError``) gives a row with its message (``refused``) and what it
measured.  Rows are appended to ``benchmarks/out/calibration_scale{tag}.json`` as they finish, so a
killed run keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, write_json

from sb3_photonic_snn.calibration import NoisyChipError, calibrate, tiled_ceiling
from sb3_photonic_snn.photonics import SimulatedChip, TiledChip, cosine_similarity, expressivity_ceiling

TILE = 16
SETTINGS = dict(init="model", offsets="characterize", iterations=500, seed=0)


def one_row(kind: str, topology: str, n: int, target_seed: int, **extra) -> dict:
    w = np.random.default_rng(target_seed).normal(0, 0.4, (n, n))
    if kind == "single":
        backend = SimulatedChip(topology, n, "typical", seed=3)
        ceiling = expressivity_ceiling(w, topology)
    else:
        backend = TiledChip.of_chips(
            (n, n), lambda k: SimulatedChip(topology, TILE, "typical", seed=3 + k), TILE
        )
        blocks = [backend.block(w, k) for k in range(backend.n_tiles)]
        ceiling = tiled_ceiling(blocks, [expressivity_ceiling(b, topology) for b in blocks])
    head = dict(kind=kind, topology=topology, n=n, target_seed=target_seed, controls=backend.n_controls)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = calibrate(backend, w, **SETTINGS, **extra)
        except NoisyChipError as refusal:  # the characterization's up-front refusal: a row of its own
            spent = getattr(backend, "n_measurements", 0)
            return {**head, **extra, "refused": str(refusal), "flagged": False, "measurements": spent,
                    "wall_s": time.perf_counter() - t0}  # fmt: skip
    wall = time.perf_counter() - t0
    row = {
        **head,
        "cosine": result.cosine,
        "ceiling": ceiling,
        "fraction": result.cosine / ceiling,
        "measurements": result.n_measurements,
        "wall_s": wall,
        "stop": result.stop,
        "flagged": result.warning is not None or any("ceiling" in str(c.message) for c in caught),
        **extra,
    }
    row["probe"] = result.settings.get("probe")
    if kind == "single":  # the simulator's noise-free matrix at the final voltages (no lab can see it)
        backend.set_voltages(result.voltages)
        m = backend.field_matrix()
        row["true_fraction"] = cosine_similarity((m.real if m.is_complex() else m).numpy(), w) / ceiling
    if result.tiles:
        row["tile_fractions"] = [t["cosine"] / t["ceiling"] for t in result.tiles if t["ceiling"]]
    return row


def oracle(topology: str, n: int, target_seed: int, iterations: int = 1500) -> float:
    """The best cosine of the row's chip for its target when the simulator's hidden parameters (offsets,
    coupler errors, loss) are known: L-BFGS on the phases of the simulator's own noise-free model, from
    the ideal solution.  A reference for what the calibration could reach, not something a lab has."""
    import torch as th

    from sb3_photonic_snn.photonics.programming import program

    w = np.random.default_rng(target_seed).normal(0, 0.4, (n, n))
    chip = SimulatedChip(topology, n, "typical", seed=3)
    target = th.as_tensor(w)
    phases = th.tensor(program(w, chip.topology).phases, dtype=th.float64, requires_grad=True)

    def cosine() -> th.Tensor:
        m = chip._build(phases)
        m = m.real if m.is_complex() else m
        return (m * target).sum() / (m.norm() * target.norm())

    opt = th.optim.LBFGS([phases], max_iter=iterations, line_search_fn="strong_wolfe", tolerance_change=1e-14)

    def closure() -> th.Tensor:
        opt.zero_grad()
        loss = -cosine()
        loss.backward()
        return loss

    opt.step(closure)
    return float(cosine().detach())


def table(rows: list[dict]) -> str:
    lines = [
        "| layout | topology | N | controls | fraction of the ceiling | noise-free | of the oracle "
        "| measurements | wall (s) | flagged |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted({(r["kind"], r["topology"], r["n"]) for r in rows})
    for kind, topo, n in keys:
        group = [r for r in rows if (r["kind"], r["topology"], r["n"]) == (kind, topo, n)]
        frac = ", ".join("refused" if "refused" in r else f"{r['fraction']:.4f}" for r in group)
        meas = np.mean([r["measurements"] for r in group])
        wall = np.mean([r["wall_s"] for r in group])
        layout = f"one {n}x{n} chip" if kind == "single" else f"{(n // TILE) ** 2} tiles of 16x16"
        flagged = sum(r["flagged"] for r in group)
        true = ", ".join(f"{r['true_fraction']:.4f}" for r in group if "true_fraction" in r) or "-"
        best = ", ".join(f"{r['oracle_fraction']:.4f}" for r in group if "oracle_fraction" in r) or "-"
        lines.append(
            f"| {layout} | {topo} | {n} | {group[0]['controls']} | {frac} | {true} | {best} | {meas:,.0f} | "
            f"{wall:.0f} | {flagged} of {len(group)} |"
        )
    return "\n".join(lines)


def _mean(rows: list[dict], layout: tuple, key: str) -> float:
    return float(
        np.mean([r[key] for r in rows if (r["kind"], r["topology"], r["n"]) == layout and "refused" not in r])
    )


def exponents(rows: list[dict]) -> str:
    """The measured growth of measurements and wall time with N, one chip per topology: the slope of a
    least-squares line through (log N, log mean) over the sizes measured."""
    lines = []
    for topo in sorted({r["topology"] for r in rows if r["kind"] == "single"}):
        kept = [r for r in rows if r["kind"] == "single" and r["topology"] == topo and "refused" not in r]
        sizes = sorted({r["n"] for r in kept})
        if len(sizes) < 2:
            continue
        for key in ("measurements", "wall_s"):
            means = [_mean(rows, ("single", topo, n), key) for n in sizes]
            slope = np.polyfit(np.log(sizes), np.log(means), 1)[0]
            lines.append(f"{topo}: {key} grow as N^{slope:.2f} over N = {sizes}")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--single", type=int, nargs="*", default=[16])
    p.add_argument("--tiled", type=int, nargs="*", default=[32, 64])
    p.add_argument("--topologies", nargs="+", default=["paper"])
    p.add_argument("--targets", type=int, default=3)
    p.add_argument("--tag", default="")
    p.add_argument(
        "--characterize-reads", type=int, default=None, help="readouts per characterization reading"
    )
    p.add_argument(
        "--oracle", type=int, nargs="*", default=[], help="sizes whose one-chip rows get the oracle"
    )
    args = p.parse_args()
    name = f"calibration_scale{args.tag}.json"
    path = OUT_DIR / name
    rows = json.loads(path.read_text())["rows"] if path.is_file() else []
    done = {(r["kind"], r["topology"], r["n"], r["target_seed"]) for r in rows}
    plan = [("single", t, n) for n in args.single for t in args.topologies]
    plan += [("tiled", t, n) for n in args.tiled for t in args.topologies]
    for kind, topo, n in plan:
        for seed in range(7, 7 + args.targets):
            if (kind, topo, n, seed) in done:
                continue
            extra = {} if args.characterize_reads is None else {"characterize_reads": args.characterize_reads}
            row = one_row(kind, topo, n, seed, **extra)
            rows.append(row)
            write_json(name, {"settings": SETTINGS, "rows": rows})
            print(json.dumps(row), flush=True)
    for row in rows:
        if row["kind"] == "single" and row["n"] in args.oracle and "oracle_fraction" not in row:
            row["oracle_fraction"] = row["cosine"] / oracle(row["topology"], row["n"], row["target_seed"])
            write_json(name, {"settings": SETTINGS, "rows": rows})
            print(
                f"oracle N={row['n']} target {row['target_seed']}: {row['oracle_fraction']:.4f}", flush=True
            )
    print(table(rows))
    print(exponents(rows))


if __name__ == "__main__":
    main()
