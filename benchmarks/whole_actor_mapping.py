"""Every layer of a trained actor mapped onto chips, one after the other, with no fine-tuning.

    python benchmarks/whole_actor_mapping.py --model PATH.zip [--preset suite] [--episodes 5] [--tag NAME]
        [-params hardware.KEY:VALUE ...]

The layers go onto the chips of the preset's hardware block (its tiles, calibration settings and chip
seeds, as ``--pipeline hybrid`` with ``hardware.layers: all`` maps them), from L1 to the output layer.
After each mapping: the reward of deterministic episodes with every layer mapped so far on its static
twin and on its live chip, and the layer's calibration cosine.  This is the whole actor's loss before
any fine-tuning can repair it: what the hybrid pipeline starts its fine-tuning from.
Writes ``benchmarks/out/whole_actor_mapping{tag}.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli.config import apply_overrides, load_hyperparams
from sb3_photonic_snn.evaluation import chip_in_slot, episode_rewards
from sb3_photonic_snn.pipeline import HardwareConfig
from sb3_photonic_snn.pipeline.chips import make_chip, make_layer_chip
from sb3_photonic_snn.pipeline.hybrid import chip_settings


def rewards(model: PhotonicSNNTD3, env: str, episodes: int) -> dict:
    row = {}
    for mode in ("static", "live"):
        with chip_in_slot(model, mode):
            r = episode_rewards(model, env, episodes, seed=0)
        row[mode] = {"mean": r["mean"], "std": r["std"], "falls": r["falls"]}
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", required=True)
    p.add_argument("--preset", default="suite")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--tag", default="")
    p.add_argument("-params", "--hyperparams", nargs="*", default=[], help="hardware.KEY:VALUE overrides")
    args = p.parse_args()
    th.set_num_threads(1)
    warnings.simplefilter("ignore")
    model = PhotonicSNNTD3.load(args.model)
    env = model.env_id
    entry = apply_overrides(load_hyperparams(env, preset=args.preset)[0], args.hyperparams)
    hw = HardwareConfig.parse(entry["hardware"]).replace(layers="all")
    chip_settings(model, hw)
    with model.software_path():
        software = episode_rewards(model, env, args.episodes, seed=0)
    print(f"software: {software['mean']:.0f} +- {software['std']:.0f}, falls {software['falls']}", flush=True)
    rows = []
    actor = model.spiking_policy.actor
    for index in range(actor.n_layers):
        layer = None if index == actor.mzi_index else index
        chip = make_chip(model, hw) if layer is None else make_layer_chip(model, hw, index)
        settings = dict(hw.calibration)
        t0 = time.perf_counter()
        r = model.map_to_chip(chip, install="static", layer=layer, **settings)
        row = {"layer": f"L{index + 1}", "shape": list(actor.layer_shape(index)), "cosine": r.cosine,
               "ceiling": r.ceiling, "measurements": r.n_measurements, "seconds": time.perf_counter() - t0,
               **rewards(model, env, args.episodes)}  # fmt: skip
        rows.append(row)
        print(f"{row['layer']} {row['shape']}: cosine {r.cosine:.4f} (ceiling {r.ceiling}), "
              f"twin {row['static']['mean']:.0f} ({row['static']['falls']} falls), live "
              f"{row['live']['mean']:.0f} ({row['live']['falls']} falls)", flush=True)  # fmt: skip
    write_json(
        f"whole_actor_mapping{args.tag}.json",
        {"model": args.model, "preset": args.preset, "overrides": args.hyperparams,
         "episodes": args.episodes, "software": software, "rows": rows},
    )  # fmt: skip


if __name__ == "__main__":
    main()
