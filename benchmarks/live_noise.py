"""What makes live inference differ from static: each chip effect switched off in turn.

    python benchmarks/live_noise.py [--model zoo/photonic_snn_td3/Pendulum-v1_best/seed_0/Pendulum-v1.zip]

Takes a fine-tuned model in static mode (any hybrid run's model zip; the figures in
docs/benchmarks/live_noise.md came from the earlier pipeline script's ``benchmarks/out/tmp/`` models),
collects states with that chip policy, and measures the static-vs-live action
deviation with the model's own chip as simulated, then with read noise, ADC quantization and drift off
(one at a time and all together), and with 4 and 16 reads averaged per forward.  Writes
``benchmarks/out/live_noise.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.evaluation import collect_states, compare_actions
from sb3_photonic_snn.mzi_layers import LiveMZILayer
from sb3_photonic_snn.photonics import SimulatedChip

VARIANTS = {
    "as simulated": ({}, 1),
    "no read noise": ({"detector_noise": 0.0}, 1),
    "no ADC quantization": ({"adc_bits": None}, 1),
    "no drift": ({"drift_std": 0.0}, 1),
    "none of the three": ({"detector_noise": 0.0, "adc_bits": None, "drift_std": 0.0}, 1),
    "4 reads averaged": ({}, 4),
    "16 reads averaged": ({}, 16),
}


class Averaged:
    """A backend whose ``measure`` is the mean of ``reads`` measurements (everything else delegated)."""

    def __init__(self, backend: SimulatedChip, reads: int) -> None:
        self._backend, self._reads = backend, reads

    def __getattr__(self, name: str):
        return getattr(self._backend, name)

    def measure(self, x: np.ndarray) -> np.ndarray:
        return np.mean([self._backend.measure(x) for _ in range(self._reads)], axis=0)


def live_copy(path: Path, changes: dict, reads: int) -> PhotonicSNNTD3:
    model = PhotonicSNNTD3.load(path)
    desc = dict(model.backend.describe())
    desc["config"] = {**desc["config"], **changes}
    backend = SimulatedChip.from_description(desc)
    cal = model.calibration
    backend.set_voltages(cal.voltages)
    bias = model.spiking_policy.mzi_layer_weight()[1].numpy()
    chip = backend if reads == 1 else Averaged(backend, reads)
    model.install_hardware(LiveMZILayer(chip, cal.gain, cal.equivalent, bias))
    return model


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="zoo/photonic_snn_td3/Pendulum-v1_best/seed_0/Pendulum-v1.zip")
    p.add_argument("--env", default=None, help="default: the model's own")
    p.add_argument("--states", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    th.set_num_threads(1)
    path = Path(args.model)
    if not path.is_file():
        raise SystemExit(f"{path} not found: run benchmarks/pipeline.py first (it leaves the models there)")
    static = PhotonicSNNTD3.load(path)
    if static.hardware_mode != "static":
        raise SystemExit(f"{path} is in mode {static.hardware_mode!r}; this needs a static-mode model")
    env_id = args.env or static.env_id
    states = collect_states(static, env_id, args.states, seed=args.seed, deployed=True)
    rows = {}
    for name, (changes, reads) in VARIANTS.items():
        rows[name] = compare_actions(static, live_copy(path, changes, reads), states)
        print(
            f"{name:22s} mean {rows[name]['mean_pct']:.2f} %  p95 {rows[name]['p95_pct']:.2f} %", flush=True
        )
    out = write_json("live_noise.json", {"command": " ".join(sys.argv), "args": vars(args), "rows": rows})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
