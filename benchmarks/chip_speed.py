"""Speed of the chip simulator: building the transfer matrix, and measuring a batch of 256 inputs.

    python benchmarks/chip_speed.py [--sizes 16 64 128] [--preset typical]

Each figure is the median of repeated runs on one thread; the ratio column compares measuring with a
dense torch matmul of the same size in the same run.  Writes ``benchmarks/out/chip_speed.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import median_seconds, write_json

from sb3_photonic_snn.photonics import SimulatedChip


def median_ms(fn, repeats: int) -> float:
    return 1e3 * median_seconds(fn, repeats)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[16, 64, 128])
    p.add_argument("--preset", default="typical")
    p.add_argument("--batch", type=int, default=256)
    args = p.parse_args()
    th.set_num_threads(1)
    rows = []
    for topology in ("paper", "svd"):
        for n in args.sizes:
            chip = SimulatedChip(topology, n, args.preset, seed=0)
            gen = np.random.default_rng(0)
            chip.set_voltages(gen.uniform(0, chip.config.v_max, chip.n_controls))
            x = gen.normal(size=(args.batch, n))
            repeats = 20 if n <= 64 else 7

            def build(chip=chip):
                chip._matrix = None
                chip.field_matrix()

            chip.field_matrix()
            # with drift on (typical) every call re-derives the matrix; a drift-free chip reuses it
            measure_ms = median_ms(lambda chip=chip, x=x: chip.measure(x), 50)
            steady = SimulatedChip(topology, n, dataclasses.replace(chip.config, drift_std=0.0), seed=0)
            steady.set_voltages(chip.get_voltages())
            static_ms = median_ms(lambda chip=steady, x=x: chip.measure(x), 50)
            build_ms = median_ms(build, repeats)
            w, xt = th.randn(n, n, dtype=th.float64), th.as_tensor(x)
            matmul_ms = median_ms(lambda w=w, xt=xt: xt @ w.T, 200)
            rows.append(
                dict(
                    topology=topology,
                    n=n,
                    controls=chip.n_controls,
                    build_ms=round(build_ms, 3),
                    measure_ms=round(measure_ms, 4),
                    measure_no_drift_ms=round(static_ms, 4),
                    matmul_ms=round(matmul_ms, 4),
                    measure_over_matmul=round(measure_ms / matmul_ms, 1),
                )
            )
            print(rows[-1], flush=True)
    out = write_json("chip_speed.json", {"command": " ".join(sys.argv), "args": vars(args), "rows": rows})
    print(f"wrote {out}")
    print(
        "\n| topology | N | controls | build (ms) | measure 256, drift on (ms) | measure 256, no drift (ms) "
        "| dense matmul (ms) | drift-on / matmul |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['topology']} | {r['n']} | {r['controls']} | {r['build_ms']} | {r['measure_ms']} "
            f"| {r['measure_no_drift_ms']} "
            f"| {r['matmul_ms']} | {r['measure_over_matmul']}x |"
        )


if __name__ == "__main__":
    main()
