"""The chip server's overhead on loopback against the same chip in the process, measured in one run.

    python benchmarks/remote_overhead.py [--n 16] [--repeats 3] [--finetune-steps 2000]

Three figures, each timed in-process and through ``RemoteChip`` on ``127.0.0.1`` (the server in a
subprocess, ``python -m sb3_photonic_snn.chip_server``), alternating, the median of ``--repeats``:

* the round trip of one ``measure`` call of the N unit inputs;
* a 16x16 calibration with the documented best settings (``init='model', offsets='characterize'``) on a
  `typical` paper chip;
* live-mode fine-tuning: ``--finetune-steps`` steps of Pendulum-v1 with L2 live on the chip (every
  forward measured), the paper's actor sizes.

Writes ``benchmarks/out/remote_overhead.json``.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_json

from sb3_photonic_snn.calibration import spgd_calibrate
from sb3_photonic_snn.photonics import SimulatedChip
from sb3_photonic_snn.remote import RemoteChip

TOKEN = "benchmark-token-0123456789"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _server(n: int, port: int, token_file: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "sb3_photonic_snn.chip_server", "--simulated", f"paper:{n}:typical:0",
         "--port", str(port), "--token-file", str(token_file)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    assert proc.stdout.readline().startswith("serving")
    return proc


def _round_trip(chip, n: int, calls: int = 200) -> float:
    x = np.eye(n)
    t0 = time.perf_counter()
    for _ in range(calls):
        chip.measure(x)
    return (time.perf_counter() - t0) / calls


def _calibration(chip, n: int) -> float:
    w = np.random.default_rng(7).normal(0, 0.4, (n, n))
    t0 = time.perf_counter()
    spgd_calibrate(chip, w, init="model", offsets="characterize", iterations=500, seed=0)
    return time.perf_counter() - t0


def _finetune(chip, n: int, steps: int) -> float:
    from sb3_photonic_snn import PhotonicSNNTD3

    kw = dict(time_steps=1, net_arch=dict(pi=[n, n], qf=[32, 32]))
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=kw, learning_starts=100, seed=0)
    model.map_to_chip(chip, install="live", init="random", iterations=20, seed=0)
    t0 = time.perf_counter()
    model.learn(steps)
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=16)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--finetune-steps", type=int, default=2000)
    args = p.parse_args()
    th.set_num_threads(1)  # as the train command runs; the server's process is set the same way
    token_file = Path(tempfile.mkdtemp()) / "token"
    token_file.write_text(TOKEN)
    port = _port()
    server = _server(args.n, port, token_file)
    os.environ["SB3_PHOTONIC_CHIP_TOKEN"] = TOKEN
    rows: dict[str, dict[str, list[float]]] = {}
    try:
        remote = RemoteChip(f"127.0.0.1:{port}")
        for name, fn in (
            ("measure_round_trip_s", lambda c: _round_trip(c, args.n)),
            ("calibration_s", lambda c: _calibration(c, args.n)),
            ("live_finetune_s", lambda c: _finetune(c, args.n, args.finetune_steps)),
        ):
            rows[name] = {"in_process": [], "loopback": []}
            for _ in range(args.repeats):
                rows[name]["in_process"].append(fn(SimulatedChip("paper", args.n, "typical", seed=0)))
                rows[name]["loopback"].append(fn(remote))
                print(name, {k: f"{v[-1]:.4g}" for k, v in rows[name].items()}, flush=True)
    finally:
        server.terminate()
        server.wait(10)
    summary = {
        name: {
            "in_process": statistics.median(r["in_process"]),
            "loopback": statistics.median(r["loopback"]),
            "ratio": statistics.median(r["loopback"]) / statistics.median(r["in_process"]),
            "runs": r,
        }
        for name, r in rows.items()
    }
    for name, s in summary.items():
        print(
            f"{name}: in-process {s['in_process']:.4g}, loopback {s['loopback']:.4g}, ratio {s['ratio']:.2f}"
        )
    write_json("remote_overhead.json", {"args": vars(args), "results": summary})


if __name__ == "__main__":
    main()
