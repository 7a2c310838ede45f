"""Rectangular layers on tiles of 16 x 16 paper chips: the edge tiles' padding fitted free or zero.

    python benchmarks/tiles_rectangular.py [--shapes 64x17 6x64] [--targets 2] [--tag NAME]

The shapes default to HalfCheetah-v4's L1 (64 x 17: 8 tiles, four of them using one input column) and
output layer (6 x 64: 4 tiles using 6 outputs) of the 64-wide actor.  Each row maps a random Gaussian
target (std 0.4, seeds 7, 8, ...) onto `typical` chips (chip seeds 100, 101, ...) with the documented
best settings (``init='model', offsets='characterize', iterations=500``), once with the padding of the
edge tiles fitted free (``fill_padding=True``, the default of ``calibrate_tiles``) and once calibrated
to the zero-padded blocks.  Columns: the whole-layer cosine (on the layer's own entries), the tiled
ceiling the result reports (None for zero padding: the blocks' own ceilings then), each tile's cosine,
measurements and wall time.  Rows go to ``benchmarks/out/tiles_rectangular{tag}.json`` as they finish.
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

from sb3_photonic_snn.calibration import calibrate_tiles
from sb3_photonic_snn.photonics import SimulatedChip, TiledChip

SETTINGS = dict(init="model", offsets="characterize", iterations=500, seed=0)


def one_row(shape: tuple[int, int], target_seed: int, fill: bool) -> dict:
    w = np.random.default_rng(target_seed).normal(0, 0.4, shape)
    tiled = TiledChip.of_chips(shape, lambda k: SimulatedChip("paper", 16, "typical", seed=100 + k), 16)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = calibrate_tiles(tiled, w, fill_padding=fill, **SETTINGS)
    return {
        "shape": list(shape),
        "target_seed": target_seed,
        "padding": "fitted" if fill else "zero",
        "cosine": r.cosine,
        "ceiling": r.ceiling,
        "tile_cosines": [t["cosine"] for t in r.tiles],
        "measurements": r.n_measurements,
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--shapes", nargs="+", default=["64x17", "6x64"])
    p.add_argument("--targets", type=int, default=2)
    p.add_argument("--tag", default="")
    args = p.parse_args()
    rows: list[dict] = []
    for text in args.shapes:
        shape = tuple(int(v) for v in text.split("x"))
        for seed in range(7, 7 + args.targets):
            for fill in (True, False):
                rows.append(one_row(shape, seed, fill))
                r = rows[-1]
                print(f"{text} target {seed} padding {r['padding']}: cosine {r['cosine']:.4f}, "
                      f"{r['measurements']} measurements, {r['wall_s']:.0f} s", flush=True)  # fmt: skip
                write_json(f"tiles_rectangular{args.tag}.json", {"rows": rows, "settings": SETTINGS})


if __name__ == "__main__":
    main()
