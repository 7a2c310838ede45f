"""enjoy on the shipped zoo/ layout (ENV_PRESET/seed_K), and the mode its mapped layers play in: live by
default (every forward measured), static on request or where the chip cannot be had, said each time."""

from __future__ import annotations

from pathlib import Path

import pytest

from sb3_photonic_snn.cli import enjoy
from sb3_photonic_snn.cli.config import ConfigError
from sb3_photonic_snn.photonics import SimulatedChip

ZOO = Path(__file__).resolve().parents[1] / "zoo"


def _found(*flags: str) -> str:
    path = enjoy.find_model(enjoy.parse_args(["--env", "Pendulum-v1", "-f", str(ZOO), *flags]))
    return path.relative_to(ZOO / "photonic_snn_td3").as_posix()


def test_enjoy_finds_the_agents_in_the_shipped_zoo_layout():
    assert _found() == "Pendulum-v1_best/seed_0/Pendulum-v1.zip"  # best, seed 0 by default
    assert _found("--exp-id", "2") == "Pendulum-v1_best/seed_2/Pendulum-v1.zip"
    assert _found("--preset", "hybrid") == "Pendulum-v1_hybrid/Pendulum-v1.zip"  # one run, no seed folders
    with pytest.raises(ConfigError, match=r"no preset 'fast' for Pendulum-v1 .*\['best', 'hybrid'\]"):
        _found("--preset", "fast")
    with pytest.raises(
        ConfigError, match=r"no seed_7 in .*Pendulum-v1_best: choose --exp-id from \['0', '1', '2'\]"
    ):
        _found("--exp-id", "7")


@pytest.mark.parametrize("hardware, measured", [(None, True), ("live", True), ("static", False)])
def test_the_mapped_layer_plays_in_the_mode_asked_and_says_so(capsys, monkeypatch, hardware, measured):
    reads = []
    original = SimulatedChip.measure
    monkeypatch.setattr(SimulatedChip, "measure", lambda self, x: reads.append(len(x)) or original(self, x))
    flags = ["--env", "Pendulum-v1", "-f", str(ZOO), "--no-render", "-n", "20"]
    assert enjoy.main([*flags, *(["--hardware", hardware] if hardware else [])]) == 0
    mode = hardware or "live"
    assert f"playing with L2 in {mode} mode" in capsys.readouterr().out
    assert (len(reads) >= 20) == measured  # live: a reading per step; static: none


def test_a_model_whose_chip_is_not_here_plays_static_and_refuses_live(tmp_path, capsys):
    import lab_driver

    from sb3_photonic_snn import PhotonicSNNTD3

    kw = dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16]))
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=kw, seed=0)
    model.map_to_chip(lab_driver.make_chip(), install="static", init="random", iterations=20, seed=0)
    model.save(tmp_path / "lab.zip")  # a lab's driver: loaded elsewhere without it, its chip is not here
    flags = ["--env", "Pendulum-v1", "--model", str(tmp_path / "lab.zip"), "--no-render", "-n", "10"]
    assert enjoy.main(flags) == 0
    said = capsys.readouterr().out
    assert "playing with L2 in static mode (the saved hardware-equivalent matrix; no chip here)" in said
    assert enjoy.main([*flags, "--hardware", "live"]) == 2
    assert "['L2'] have no chip here (a lab's driver): pass --backend" in capsys.readouterr().err
