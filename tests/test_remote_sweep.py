"""Hybrid trials of a Ray Tune sweep share one chip server: both map onto it in turn (the lease keeps
their calls apart) and both finish."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from sb3_photonic_snn.photonics import SimulatedChip
from sb3_photonic_snn.remote import serve

TOKEN = "sweep-token-0123456789abc"


@pytest.mark.slow
def test_two_hybrid_trials_map_onto_one_chip_server(tmp_path, monkeypatch):
    chip = SimulatedChip("paper", 8, "typical", seed=0)
    server, port = serve(chip, TOKEN, "127.0.0.1:0", lease_ttl_s=1.0)
    monkeypatch.setenv("SB3_PHOTONIC_CHIP_TOKEN", TOKEN)  # the trials inherit it
    config = tmp_path / "shared.yml"
    config.write_text(
        "env: Pendulum-v1\nn_timesteps: 500\npipeline: hybrid\nseeds: [0]\n"
        "grid:\n  policy_kwargs.time_steps: [1, 2]\n"
        'params: ["learning_starts:200", "policy_kwargs.net_arch:dict(pi=[8, 8], qf=[16, 16])",'
        ' "hardware.finetune_steps:200", "hardware.mapping:paper",'
        ' "hardware.calibration:dict(iterations=20)",'
        f' "hardware.backend:grpc://127.0.0.1:{port}"]\n'
        "names: {policy_kwargs.time_steps: T}\nthreshold: -1500\nwindow: 1\n"
        "eval_freq: 250\neval_episodes: 1\n"
    )
    logs, store = tmp_path / "logs", tmp_path / "store"
    cmd = [sys.executable, "-m", "sb3_photonic_snn.sweep", "--config", str(config), "-f", str(logs)]
    try:
        done = subprocess.run([*cmd, "--storage", str(store), "--cpus", "2"], capture_output=True, text=True,
                              timeout=900)  # fmt: skip
    finally:
        server.stop(0)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((store / "shared" / "results.json").read_text())
    assert results["trials"] == 2 and results["failed"] == 0
    backends = [json.loads(p.read_text())["backend"] for p in sorted(logs.rglob("calibration/result.json"))]
    assert len(backends) == 2
    assert {b["backend"] for b in backends} == {"RemoteChip"}
    assert {b["address"] for b in backends} == {f"127.0.0.1:{port}"}
    assert chip.n_measurements > 0  # the served chip did the measuring
