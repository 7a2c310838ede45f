"""Fingerprints for a behaviour-preserving refactor: run before and after, compare the two files.

    python tools/refactor_check.py OUT.npz          # writes the fingerprints
    python tools/refactor_check.py OUT.npz --against BEFORE.npz

1. 2,000 steps of Pendulum-v1 training (seed 0), the hybrid pipeline included: map at step 1,500 onto a
   seeded `typical` paper chip, fine-tune static; the actor's weights at the end.
2. One calibration of a seeded `typical` paper chip (N=6, in-situ characterization, model start, Newton,
   30 SPGD iterations): the voltages.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch as th

th.set_num_threads(1)


def training() -> dict[str, np.ndarray]:
    from sb3_photonic_snn import PhotonicSNNTD3
    from sb3_photonic_snn.callbacks import HybridFineTuneCallback
    from sb3_photonic_snn.photonics import SimulatedChip

    model = PhotonicSNNTD3(
        "SpikingMlpPolicy", "Pendulum-v1", learning_starts=500, seed=0,
        policy_kwargs=dict(time_steps=2), verbose=0,
    )  # fmt: skip
    chip = SimulatedChip("paper", 16, "typical", seed=0)
    callback = HybridFineTuneCallback(chip, at_step=1500, iterations=20, seed=0)
    model.learn(2000, callback=callback)
    state = model.actor.state_dict()
    return {f"actor.{k}": v.detach().cpu().numpy() for k, v in state.items()}


def calibration() -> dict[str, np.ndarray]:
    from sb3_photonic_snn.calibration import spgd_calibrate
    from sb3_photonic_snn.photonics import SimulatedChip

    chip = SimulatedChip("paper", 6, "typical", seed=3)
    target = np.random.default_rng(1).normal(size=(6, 6))
    result = spgd_calibrate(chip, target, iterations=30, init="model", offsets="characterize", seed=0)
    return {"voltages": result.voltages, "equivalent": result.equivalent}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--against")
    args = p.parse_args()
    prints = {**training(), **calibration()}
    np.savez(args.out, **prints)
    if args.against:
        before = np.load(args.against)
        same = set(before.files) == set(prints)
        for k in sorted(prints):
            equal = k in before.files and np.array_equal(before[k], prints[k])
            same &= equal
            print(f"{k:40s} {'identical' if equal else 'DIFFERENT'}")
        print("bit-identical" if same else "NOT bit-identical")


if __name__ == "__main__":
    main()
