"""In-situ characterization across chip sizes: fraction of the ceiling after a characterized model start.

    python benchmarks/characterization_sizes.py [--sizes 3 4 5 6 7 8 9] [--chips 2] [--iterations 20]

For each topology and size N, and chips (= target seeds) 0..k-1 of the ``typical`` preset, runs
``spgd_calibrate(init='model', offsets='characterize')`` (8 Newton steps, then ``--iterations`` SPGD
iterations) on a random Gaussian N x N target and records the final cosine over the topology's
expressivity ceiling, the measurements the characterization spent, and the wall time.  Odd and even N
differ for the paper topology (the sign of the unseen mode), which is why both are here.  Writes
``benchmarks/out/characterization_sizes.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn.calibration import spgd_calibrate
from sb3_photonic_snn.photonics import SimulatedChip, expressivity_ceiling


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[3, 4, 5, 6, 7, 8, 9])
    p.add_argument("--chips", type=int, default=2)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--topologies", nargs="+", default=["paper", "svd"])
    args = p.parse_args()
    th.set_num_threads(1)
    runs = []
    for topology in args.topologies:
        for n in args.sizes:
            for seed in range(args.chips):
                w = np.random.default_rng(seed).normal(size=(n, n))
                chip = SimulatedChip(topology, n, "typical", seed=seed)
                r = spgd_calibrate(
                    chip, w, iterations=args.iterations, init="model", offsets="characterize", seed=seed
                )
                fraction = r.cosine / expressivity_ceiling(w, topology)
                runs.append(
                    {
                        "topology": topology,
                        "n": n,
                        "chip": seed,
                        "cosine": r.cosine,
                        "fraction_of_ceiling": fraction,
                        "characterization_measurements": r.settings["characterization_measurements"],
                        "wall_s": r.wall_time_s,
                    }
                )
                print(
                    f"{topology:5s} N={n:2d} chip {seed}: {fraction:.4f} of the ceiling, "
                    f"{r.settings['characterization_measurements']} measurements, {r.wall_time_s:.1f} s",
                    flush=True,
                )
    out = write_json(
        "characterization_sizes.json", {"command": " ".join(sys.argv), "args": vars(args), "runs": runs}
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
