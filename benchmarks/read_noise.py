"""Read noise against calibration: one reading's signal-to-noise ratio per chip size, and what it costs.

    python benchmarks/read_noise.py [--snr 16 32 64 128] [--noise 0 0.0005 0.001 0.002 0.004] \
        [--reads 1 4 16 64] [--turns auto|each|column] [--tag NAME]

* ``--snr``: one Hadamard reading's signal-to-noise ratio (``calibration.meter.read_snr`` of 8 readings) of a
  `typical` chip (chip seed 3) of each topology and size, at random voltages.
* ``--noise``: an svd chip at N = 32 with 0.4 dB per MZI (its paths then lose 25.7 dB, as those of a
  typical svd chip at N = 128 do) and the given read noise (fraction of full scale; typical: 0.002),
  calibrated with the documented best settings (``init='model', offsets='characterize',
  iterations=500``, target seed 7).
* ``--reads``: the same chip at read noise 0.004 (one reading's ratio about 1.5, that of N = 128),
  with ``characterize_reads = newton_reads = R``.

Each calibration row gives the fraction of the ceiling (1 on svd) measured and noise-free (the
simulator's own matrix at the final voltages, which no lab sees), ``read_snr``, measurements and wall.
Writes ``benchmarks/out/read_noise{tag}.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn.calibration import spgd_calibrate
from sb3_photonic_snn.calibration.meter import Meter, hadamard_inputs, read_snr
from sb3_photonic_snn.photonics import ChipConfig, SimulatedChip, cosine_similarity

# min_read_snr=0: the rows below the characterization's refusal are measured too (they set its threshold)
SETTINGS = dict(init="model", offsets="characterize", iterations=500, seed=0, min_read_snr=0)
LOSSY = 0.4  # dB per MZI: a 32-mode svd chip's paths then lose what a 128-mode one's do at 0.1


def snr_row(topology: str, n: int) -> dict:
    chip = SimulatedChip(topology, n, "typical", seed=3)
    voltages = np.random.default_rng(0).uniform(0, chip.voltage_bounds[1], chip.n_controls)
    y, spread = Meter(chip, inputs=hadamard_inputs(n)).repeated(voltages, 8)
    return {"topology": topology, "n": n, "read_snr": read_snr(y, spread)}


def calibration_row(noise: float, reads: int | None, turns: str = "auto") -> dict:
    config = dataclasses.replace(ChipConfig.preset("typical"), loss_db_per_mzi=LOSSY, detector_noise=noise)
    chip = SimulatedChip("svd", 32, config, seed=3)
    w = np.random.default_rng(7).normal(0, 0.4, (32, 32))
    extra = {} if reads is None else {"characterize_reads": reads, "newton_reads": reads}
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = spgd_calibrate(chip, w, **SETTINGS, **extra, turns=turns)
    wall = time.perf_counter() - t0
    chip.set_voltages(result.voltages)
    m = chip.field_matrix()
    return {
        "noise": noise,
        "reads": reads,
        "turns": turns,
        "fraction": result.cosine,
        "true_fraction": cosine_similarity((m.real if m.is_complex() else m).numpy(), w),
        "read_snr": result.read_snr,
        "base_read_snr": result.settings.get("characterization_read_snr"),  # what the refusal judges
        "measurements": result.n_measurements,
        "wall_s": wall,
        "flagged": result.warning is not None,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--snr", type=int, nargs="*", default=[16, 32, 64, 128])
    p.add_argument("--noise", type=float, nargs="*", default=[0.0, 0.0005, 0.001, 0.002, 0.004])
    p.add_argument("--reads", type=int, nargs="*", default=[1, 4, 16, 64])
    p.add_argument("--turns", default="auto", help="the characterization's turns (svd's auto: each)")
    p.add_argument("--tag", default="", help="rows go to benchmarks/out/read_noise{tag}.json")
    args = p.parse_args()
    rows: dict[str, list] = {"snr": [], "noise": [], "reads": []}
    for topology in ("paper", "svd"):
        for n in args.snr:
            rows["snr"].append(snr_row(topology, n))
            print(rows["snr"][-1], flush=True)
    for noise in args.noise:
        rows["noise"].append(calibration_row(noise, None, args.turns))
        print(rows["noise"][-1], flush=True)
    for reads in args.reads:
        rows["reads"].append(calibration_row(0.004, reads, args.turns))
        print(rows["reads"][-1], flush=True)
    write_json(f"read_noise{args.tag}.json", {"loss_db_per_mzi": LOSSY, **rows})


if __name__ == "__main__":
    main()
