"""How much of a whole-actor agent's hw vs twin is its twin's own error: every tile's equivalent read
again with more readings, and with the simulator's own matrix.

    python benchmarks/twin_reads.py --model ZIP [ZIP ...] [--states 200] [--reads 16 64 256]
        [--live-reads R] [--tag _NAME]

For each fine-tuned model with layers on tiled chips (``hardware.layers``), on ``--states`` states its
chip policy visits: the paper's metric (:func:`~sb3_photonic_snn.evaluation.hardware_vs_twin`, % of the
action range) with the twin as saved (each tile's equivalent read with the calibration's ``reads``);
with every tile's equivalent read again at the same voltages from ``R`` Hadamard readings, for each
``--reads`` R (``gain_k * M_k``, the tile's calibrated gain times the matrix those readings give, as the
calibration reads it); and with the simulator's own matrix in place of every reading (the best twin a
measurement can approach; no lab sees it).  The live chips (averaging ``--live-reads`` readouts per
forward, default the model's own) and the digital sides stay as they are, so only the twin changes.
Also each layer's twin error, ``||twin - g M|| / ||g M||`` against the simulator's matrix.  Writes
``benchmarks/out/twin_reads{TAG}.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.calibration.meter import Meter, hadamard_inputs
from sb3_photonic_snn.evaluation import collect_states, hardware_vs_twin
from sb3_photonic_snn.photonics import TiledChip


def tile_matrices(tiled: TiledChip, voltages: np.ndarray, reads: int | None) -> list[np.ndarray]:
    """Each tile's matrix at its voltages: from ``reads`` Hadamard readings, or (None) the simulator's."""
    out = []
    for k, v in enumerate(tiled.split_voltages(voltages)):
        chip = tiled.tile(k)  # one chip each, or the one reprogrammed with tile k's voltages
        if reads is None:
            chip.set_voltages(v)
            out.append(chip.field_matrix().real.double().numpy())
            continue
        inputs = hadamard_inputs(chip.n_inputs)
        meter = Meter(chip, inputs=inputs)
        y, _ = meter.repeated(v, reads)
        out.append(meter.as_matrix(y))
    return out


def twin(slot: Any, reads: int | None) -> np.ndarray:
    """The slot's equivalent with every tile read again (``gain_k`` times its matrix), assembled."""
    cal, tiled = slot.calibration, slot.backend
    gains = [t["gain"] for t in cal.tiles]
    blocks = [g * m for g, m in zip(gains, tile_matrices(tiled, cal.voltages, reads), strict=True)]
    return tiled.assemble(blocks)


def one_model(path: Path, args: argparse.Namespace) -> dict[str, Any]:
    model = PhotonicSNNTD3.load(path)
    if args.live_reads is not None:
        model.live_reads = args.live_reads
    slots = [s for s in model.hardware.mapped() if isinstance(s.backend, TiledChip)]
    if not slots:
        raise SystemExit(f"{path}: no layer on tiled chips")
    states = collect_states(model, model.env_id, args.states, seed=args.seed, deployed=True)
    saved = {s.name: s.calibration for s in slots}
    oracle = {s.name: twin(s, None) for s in slots}

    def error(equivalents: dict[str, np.ndarray]) -> dict[str, float]:
        return {
            n: float(np.linalg.norm(e - oracle[n]) / np.linalg.norm(oracle[n]))
            for n, e in equivalents.items()
        }

    def measured(equivalents: dict[str, np.ndarray]) -> dict[str, Any]:
        for s in slots:
            s.calibration = dataclasses.replace(saved[s.name], equivalent=equivalents[s.name])
        model.hardware.rebuild()
        return {**hardware_vs_twin(model, states), "twin_error": error(equivalents)}

    rows = {"as saved": measured({n: c.equivalent for n, c in saved.items()})}
    for reads in args.reads:
        rows[f"{reads} readings"] = measured({s.name: twin(s, reads) for s in slots})
    rows["the simulator's matrix"] = measured(oracle)
    return {"model": str(path), "layers": [s.name for s in slots], "live_reads": model.live_reads,
            "states": args.states, "rows": rows}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", nargs="+", required=True, help="fine-tuned models with layers on tiles")
    p.add_argument("--states", type=int, default=200)
    p.add_argument("--seed", type=int, default=0, help="the seed of the visited states' episodes")
    p.add_argument("--reads", type=int, nargs="+", default=[16, 64, 256])
    p.add_argument("--live-reads", type=int, default=None, help="readouts per live forward (the model's)")
    p.add_argument("--tag", default="", help="suffix of the output file name")
    args = p.parse_args()
    th.set_num_threads(1)
    results = []
    for path in args.model:
        results.append(one_model(Path(path), args))
        print(results[-1]["model"], flush=True)
        for name, row in results[-1]["rows"].items():
            errors = ", ".join(f"{k} {100 * v:.2f} %" for k, v in row["twin_error"].items())
            print(f"  {name:24s} hw vs twin {row['mean_pct']:.2f} %  twin error {errors}", flush=True)
    out = write_json(f"twin_reads{args.tag}.json", {"command": " ".join(sys.argv), "models": results})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
