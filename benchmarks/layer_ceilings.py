"""How well each layer of a trained actor fits tiles of ideal 16 x 16 paper chips, by weight and by output.

    python benchmarks/layer_ceilings.py [--model PATH] [--states 2000] [--tag NAME]

For every affine layer of the model (default: the tiles64 agent of seed 0 at 800k steps, the start of the
whole-actor runs): each tile's ceiling with its padding free (``fit_paper(mask=...)``), the tiled
ceiling, the weight's condition number, and the relative error of the layer's output
``|(W_hat - W) X| / |W X|`` on ``--states`` states the model visits, where ``W_hat`` is the ideal chips'
best fit, plain and with the input columns first scaled to equal norms (a digital scale per input).
Writes ``benchmarks/out/layer_ceilings{tag}.json``.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.calibration import tiled_ceiling
from sb3_photonic_snn.calibration.tiled import used_part
from sb3_photonic_snn.evaluation import collect_states
from sb3_photonic_snn.photonics import SimulatedChip, TiledChip, cosine_similarity
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.photonics.programming import program

MODEL = "/work/runs/t64_s0/photonic_snn_td3/HalfCheetah-v4_1/rl_model_800000_steps.zip"
TOPOLOGY = Topology.build("paper", 16)


def ideal_tiles(shape: tuple[int, int]) -> TiledChip:
    """A layer of this shape on tiles of ideal 16 x 16 paper chips."""
    return TiledChip.of_chips(shape, lambda k: SimulatedChip("paper", 16, "ideal", seed=k), 16)


def fitted(w: np.ndarray, tiled: TiledChip) -> tuple[np.ndarray, list[float]]:
    """The ideal paper tiles' best fit of ``w`` (each tile on its used part, its own gain) and each
    tile's cosine there."""
    blocks, cosines = [], []
    for k in range(tiled.n_tiles):
        block = tiled.block(w, k)
        rows, cols = used_part(tiled, k)
        used = np.zeros(block.shape, dtype=bool)
        used[:rows, :cols] = True
        fit = program(block, TOPOLOGY, mask=used)
        ideal = fit.gain * TOPOLOGY.ideal_matrix(th.as_tensor(fit.phases)).numpy()
        gain = float(ideal[used] @ block[used] / (ideal[used] @ ideal[used]))
        blocks.append(np.where(used, gain * ideal, 0.0))
        cosines.append(cosine_similarity(ideal[used], block[used]))
    return tiled.assemble(blocks), cosines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", default=MODEL)
    p.add_argument("--states", type=int, default=2000)
    p.add_argument("--tag", default="")
    args = p.parse_args()
    th.set_num_threads(1)
    warnings.simplefilter("ignore")
    model = PhotonicSNNTD3.load(args.model)
    actor = model.policy.actor
    states = collect_states(model, model.env_id, args.states)
    rows = []
    for layer in range(actor.n_layers):
        w = actor.software_layer(layer).weight.detach().double().numpy()
        x = model.hardware.slot(layer).inputs(states)
        tiled = ideal_tiles(w.shape)
        plain, cosines = fitted(w, tiled)
        scale = np.linalg.norm(w, axis=0)
        scaled = fitted(w / scale, tiled)[0] * scale
        blocks = [tiled.block(w, k) for k in range(tiled.n_tiles)]
        sv = np.linalg.svd(w, compute_uv=False)

        def output_error(w_hat: np.ndarray, w=w, x=x) -> float:
            return float(np.linalg.norm((w_hat - w) @ x.T) / np.linalg.norm(w @ x.T))

        rows.append(
            {
                "layer": f"L{layer + 1}",
                "shape": list(w.shape),
                "tile_ceilings": cosines,
                "tiled_ceiling": tiled_ceiling(blocks, cosines),
                "condition_number": float(sv[0] / sv[-1]),
                "column_norms": scale.tolist(),
                "output_error_plain": output_error(plain),
                "output_error_column_scaled": output_error(scaled),
                "weight_cosine_column_scaled": cosine_similarity(scaled, w),
            }
        )
        r = rows[-1]
        print(f"{r['layer']} {w.shape}: tiled ceiling {r['tiled_ceiling']:.4f}, condition "
              f"{r['condition_number']:.0f}, output error plain {r['output_error_plain']:.3f}, "
              f"column-scaled {r['output_error_column_scaled']:.3f}", flush=True)  # fmt: skip
    write_json(f"layer_ceilings{args.tag}.json", {"model": args.model, "states": args.states, "rows": rows})


if __name__ == "__main__":
    main()
