"""Heater power of a programmed chip against the naive expectation, and the resulting efficiency.

    python benchmarks/heaters.py [--seeds 0 1 2]

Maps a trained L2 layer (the shipped Pendulum-v1 agent's, 16x16) onto simulated paper-topology chips of
the ``typical`` and ``paper`` presets, the project's way (model start programmed with an offset table
characterized in situ at the cheapest equivalent setting, Newton steps, 500 SPGD iterations) and the
paper's (2000 SPGD iterations from random voltages), one chip seed per ``--seeds`` entry.  For each: the
mapping cosine, the programmed heaters' power, the naive expectation (offsets uniform over a period,
drives uniform over 4 pi), and the energy model's TOPS/W with the programmed heaters.
Writes ``benchmarks/out/heaters.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.calibration import spgd_calibrate
from sb3_photonic_snn.photonics import EnergySpec, SimulatedChip, estimate
from sb3_photonic_snn.photonics.heater_power import naive_heater_power_w

AGENT = Path(__file__).resolve().parents[1] / "zoo/photonic_snn_td3/Pendulum-v1_hybrid/Pendulum-v1.zip"
WAYS = {
    "ours": dict(init="model", offsets="characterize", iterations=500),
    "paper": dict(init="random", iterations=2000),
}


def one(preset: str, way: str, seed: int, target: np.ndarray) -> dict:
    chip = SimulatedChip("paper", 16, preset, seed=seed)
    t0 = time.perf_counter()
    result = spgd_calibrate(chip, target, seed=seed, **WAYS[way])
    chip.set_voltages(result.voltages)
    power, naive = chip.heater_power_w(), naive_heater_power_w(chip.config, chip.n_controls)
    e = estimate(EnergySpec(), power)
    return {
        "preset": preset,
        "way": way,
        "seed": seed,
        "cosine": result.cosine,
        "heater_power_w": power,
        "naive_heater_power_w": naive,
        "below_naive_pct": 100 * (1 - power / naive),
        "tops_per_w": e["tops_per_w"],
        "total_power_w": e["power_w"]["total_w"],
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = p.parse_args()
    target = PhotonicSNNTD3.load(AGENT).mzi_target_weight()
    rows = []
    for seed in args.seeds:
        for preset in ("typical", "paper"):
            for way in WAYS:
                rows.append(one(preset, way, seed, target))
                r = rows[-1]
                print(
                    f"{preset:8s} {way:6s} seed {seed}: cosine {r['cosine']:.4f}, heaters "
                    f"{r['heater_power_w']:.3f} W (naive {r['naive_heater_power_w']:.3f} W, "
                    f"{r['below_naive_pct']:.0f}% below), {r['tops_per_w']:.2f} TOPS/W",
                    flush=True,
                )
    write_json("heaters.json", {"command": "benchmarks/heaters.py", "args": vars(args), "rows": rows})


if __name__ == "__main__":
    main()
