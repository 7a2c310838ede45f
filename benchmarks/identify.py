"""Devices the package has no model of: ``init='identify'`` against SPGD from random voltages.

    python benchmarks/identify.py [--targets 3] [--random-iterations 3000] [--budget 10000]

The six device families of ``tests/devices.py`` (8x8; a microring bank with 64 heaters, phase-change
cells behind 40 shared drivers, a heater bank with 10 % crosstalk, rings whose dip lies inside the range,
phase shifters with unknown periods, saturating cells; the last three with 5 % crosstalk), each with
read noise; reachable targets (the noise-free matrix at random voltages, seeds 100, 101, ...).  Rows: the
cosine, measured vectors and wall time of ``calibrate(device, W, init='identify', budget=...)`` and of
``spgd_calibrate(device, W, init='random', iterations=...)``, the paper's procedure.  Writes
``benchmarks/out/identify.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))
import devices  # noqa: E402
from _common import write_json  # noqa: E402

from sb3_photonic_snn.calibration import calibrate, spgd_calibrate  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--targets", type=int, default=3)
    p.add_argument("--random-iterations", type=int, default=3000)
    p.add_argument("--budget", type=int, default=10_000, help="vectors the identified calibration may send")
    args = p.parse_args()
    rows = []
    for family in devices.FAMILIES:
        for t in range(args.targets):
            target = devices.reachable_target(family(), seed=100 + t)
            for method in ("identify", "random"):
                t0 = time.perf_counter()
                if method == "identify":
                    r = calibrate(family(), target, init="identify", seed=0, budget=args.budget)
                else:
                    r = spgd_calibrate(
                        family(), target, init="random", iterations=args.random_iterations, seed=0
                    )
                wall = time.perf_counter() - t0
                row = {"device": family.__name__, "target": 100 + t, "method": method}
                rows.append({**row, "cosine": r.cosine, "measurements": r.n_measurements, "wall_s": wall})
                print(rows[-1], flush=True)
    for family in devices.FAMILIES:
        for method in ("identify", "random"):
            group = [r for r in rows if r["device"] == family.__name__ and r["method"] == method]
            cos = ", ".join(f"{r['cosine']:.4f}" for r in group)
            meas = np.mean([r["measurements"] for r in group])
            print(f"| {family.__name__} | {method} | {cos} | {meas:,.0f} |")
    write_json("identify.json", {"args": vars(args), "rows": rows})


if __name__ == "__main__":
    main()
