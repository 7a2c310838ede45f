"""A mutation check of our own: apply plausible one-line bugs to the core modules, one at a time, run the
test files that should catch each, and report which survive.  Not part of CI (too slow).

    python tools/mutate.py [--only NAME ...] [--list]

Each mutation replaces one exact piece of source text; the script refuses a mutation whose text is not
found exactly once (so the list cannot silently rot), and always restores the file.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = "sb3_photonic_snn"

# (name, file, original, mutated, test files)
MUTATIONS: list[tuple[str, str, str, str, list[str]]] = [
    (
        "lif threshold >= to > (hard reset)",
        "snn.py",
        "(np.less if hard else np.greater_equal)(m, v_th, out=gate)",
        "(np.less_equal if hard else np.greater_equal)(m, v_th, out=gate)",
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    (
        "lif threshold >= to > (soft reset)",
        "snn.py",
        "(np.less if hard else np.greater_equal)(m, v_th, out=gate)",
        "(np.less if hard else np.greater)(m, v_th, out=gate)",
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    (
        "soft reset subtracts 1",
        "snn.py",
        "np.multiply(gate, -v_th, out=nxt)",
        "np.multiply(gate, -1.0, out=nxt)",
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    (
        "atan default alpha",
        "snn.py",
        'DEFAULT_ALPHA = {"atan": 2.0',
        'DEFAULT_ALPHA = {"atan": 2.5',
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    (
        "population width halved",
        "snn.py",
        "self.sigma = float(2 * value_range / (pop_size - 1))",
        "self.sigma = float(value_range / (pop_size - 1))",
        ["tests/test_reference_values.py"],
    ),
    (
        "loss dB/10",
        "photonics/chip.py",
        "10 ** (-cfg.loss_db_per_mzi / 20)",
        "10 ** (-cfg.loss_db_per_mzi / 10)",
        ["tests/test_reference_values.py"],
    ),
    (
        "drift grows with n",
        "photonics/chip.py",
        "self.config.drift_std * math.sqrt(n_vectors)",
        "self.config.drift_std * n_vectors",
        ["tests/test_reference_values.py"],
    ),
    (
        "adc step halved",
        "photonics/chip.py",
        "step = 2 * full_scale / (2**cfg.adc_bits - 1)",
        "step = full_scale / (2**cfg.adc_bits - 1)",
        ["tests/test_reference_values.py"],
    ),
    (
        "live ignores gain",
        "mzi_layers.py",
        "np.asarray(reading) * self.gain",
        "np.asarray(reading)",
        ["tests/test_reference_values.py"],
    ),
    (
        "deviation not over range",
        "evaluation.py",
        "dev = 100.0 * np.abs(a - b) / (action_space.high - action_space.low)",
        "dev = 100.0 * np.abs(a - b)",
        ["tests/test_reference_values.py"],
    ),
    (
        "energy per op x1000",
        "photonics/energy.py",
        '"energy_per_op_pj": total / ops * 1e12',
        '"energy_per_op_pj": total / ops * 1e15',
        ["tests/test_reference_values.py"],
    ),
    (
        "n-step discounts ignored",
        "fast/step.py",
        "if batch.discounts is None:",
        "if True:",
        ["tests/test_sb3_compat.py"],
    ),
    (
        "rollout full range",
        "fast/step.py",
        "0.5 * (high - low))",
        "(high - low))",
        ["tests/test_sb3_compat.py"],
    ),
    (
        "timeouts not masked",
        "fast/kernels.py",
        "_float(done.sub_(done * timeouts.index_select(0, rows)))",
        "_float(done)",
        ["tests/test_td3.py"],
    ),
    (
        "env_idx dropped (memory path)",
        "fast/kernels.py",
        "th.from_numpy(((idx + 1) % buffer.buffer_size) * n + env_idx)",
        "th.from_numpy(((idx + 1) % buffer.buffer_size) * n)",
        ["tests/test_td3.py"],
    ),
    (
        "recalibration not reinstalled",
        "callbacks.py",
        "result = model.map_to_chip(backend, install=mode, **settings)",
        "result = model.map_to_chip(backend, **settings)",
        ["tests/test_hardware.py"],
    ),
    (
        "recalibration counts calls",
        "callbacks.py",
        "period = self.num_timesteps // self.every  # environment steps",
        "period = self.n_calls // self.every  # environment steps",
        ["tests/test_hardware.py"],
    ),
    (
        "cli ValueError exit 1",
        "cli/common.py",
        "return 2, None",
        "return 1, None",
        ["tests/test_cli_errors.py"],
    ),
    (
        "reading check dropped",
        "calibration/meter.py",
        "if not np.all(np.isfinite(y)):",
        "if False:",
        ["tests/test_failures.py"],
    ),
    (
        "failed calibration installed",
        "td3.py",
        "if problem is not None:",
        "if False:",
        ["tests/test_failures.py"],
    ),
    (
        "phase grad sign",
        "fast/mesh_model.py",
        "0.5 * (built.blocks[:, 0, 0] * d_sin - built.blocks[:, 1, 0] * d_cos)",
        "0.5 * (built.blocks[:, 0, 0] * d_sin + built.blocks[:, 1, 0] * d_cos)",
        ["tests/test_manual.py"],
    ),
    (
        "newton table dropped",
        "calibration/spgd.py",
        "return np.asarray(offsets.offsets, dtype=np.float64)",
        "return np.zeros_like(u)",
        ["tests/test_hardware.py"],
    ),
]


def run(name: str, rel: str, original: str, mutated: str, tests: list[str]) -> bool:
    """True when the mutation is caught (a test fails)."""
    path = ROOT / PKG / rel
    text = path.read_text()
    if text.count(original) != 1:
        raise SystemExit(f"{name}: the original text occurs {text.count(original)} times in {rel}")
    try:
        path.write_text(text.replace(original, mutated))
        done = subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
            cwd=ROOT, capture_output=True, text=True, timeout=1200,
        )  # fmt: skip
    finally:
        path.write_text(text)
    return done.returncode != 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--only", nargs="*", help="names of the mutations to run")
    p.add_argument("--list", action="store_true")
    args = p.parse_args()
    chosen = [m for m in MUTATIONS if not args.only or m[0] in args.only]
    if args.list:
        print("\n".join(m[0] for m in chosen))
        return
    caught = 0
    for name, rel, original, mutated, tests in chosen:
        t0 = time.perf_counter()
        ok = run(name, rel, original, mutated, tests)
        caught += ok
        print(
            f"{'caught  ' if ok else 'SURVIVED'} {name} ({rel}, {time.perf_counter() - t0:.0f} s)", flush=True
        )
    print(f"score: {caught} of {len(chosen)} caught ({100 * caught / max(len(chosen), 1):.0f} %)")


if __name__ == "__main__":
    main()
