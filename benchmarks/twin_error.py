"""How far the software twin (the calibration's equivalent matrix) is from the chip it stands for, by
the inputs it is read with.

    python benchmarks/twin_error.py [--chips 8] [--n 16] [--reads 16 64]

Calibrates ``--chips`` `typical` paper chips (seeds 0, 1, ...) of size ``--n`` to a random target each
(normal, std 0.4, seed = the chip's) with the settings the tiles use (``init='model',
offsets='characterize', iterations=500``), once per ``equivalent_probe`` (``probe``: the search's own
inputs, the unit vectors at N = 16; ``hadamard``) and ``reads``.  The search is the same in every run
of a chip (same seed, and the final readings come after it), so the rows differ only in how the
equivalent was read.  The twin's error: ``||equivalent - g M|| / ||g M||``, M the simulator's own
matrix at the final voltages (which no lab sees).  Writes ``benchmarks/out/twin_error.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn.calibration import spgd_calibrate
from sb3_photonic_snn.photonics import SimulatedChip

SETTINGS = dict(init="model", offsets="characterize", iterations=500, seed=0)


def twin_error(seed: int, n: int, probe: str, reads: int) -> dict:
    chip = SimulatedChip("paper", n, "typical", seed=seed)
    target = np.random.default_rng(seed).normal(0, 0.4, (n, n))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = spgd_calibrate(chip, target, **SETTINGS, reads=reads, equivalent_probe=probe)
    wall = time.perf_counter() - t0
    chip.set_voltages(result.voltages)
    truth = result.gain * chip.field_matrix().real.numpy()
    error = float(np.linalg.norm(result.equivalent - truth) / np.linalg.norm(truth))
    return {"chip_seed": seed, "equivalent_probe": probe, "reads": reads, "twin_error": error,
            "cosine": result.cosine, "n_measurements": result.n_measurements, "wall_s": wall}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--chips", type=int, default=8)
    p.add_argument("--n", type=int, default=16)
    p.add_argument("--reads", type=int, nargs="+", default=[16, 64])
    args = p.parse_args()
    rows = []
    for reads in args.reads:
        for probe in ("probe", "hadamard"):
            group = [twin_error(seed, args.n, probe, reads) for seed in range(args.chips)]
            rows += group
            errors = [100 * r["twin_error"] for r in group]
            cosine = np.mean([r["cosine"] for r in group])
            spread = f"{np.mean(errors):.2f} +- {np.std(errors):.2f} % (max {max(errors):.2f})"
            print(f"{probe:9s} reads {reads:3d}: twin error {spread}, cosine {cosine:.4f}", flush=True)
    out = write_json("twin_error.json", {"command": " ".join(sys.argv), "args": vars(args), "rows": rows})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
