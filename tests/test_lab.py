"""A lab's own driver (tests/lab_driver.py: not an MZI mesh, not a SimulatedChip) through the Python API
and the command line: loading warns or refuses when the chip is missing or another, and evaluate never
reports a simulated chip's figures for a model mapped on the lab's chip."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import lab_driver
import numpy as np
import pytest

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli import evaluate
from sb3_photonic_snn.photonics import BackendError, PhaseLaw, check_backend
from sb3_photonic_snn.photonics.backend import load_backend

TESTS = Path(__file__).parent
KW = dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16]))
DRIVER = "lab_driver:make_chip"


@pytest.fixture(scope="module")
def mapped(tmp_path_factory) -> tuple[Path, PhotonicSNNTD3]:
    """A model whose L2 was mapped on a LabChip (static mode), saved."""
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=KW, seed=0)
    model.map_to_chip(lab_driver.make_chip(), install="static", init="random", iterations=60, seed=0)
    path = tmp_path_factory.mktemp("lab") / "on_lab_chip.zip"
    model.save(path)
    return path, model


def test_load_backend_builds_the_driver_and_names_what_is_wrong():
    chip = load_backend(DRIVER)
    assert chip is lab_driver.BUILT[-1] and chip.describe()["serial"] == "LAB-0001"
    for spec, says in (
        ("lab_driver", "module:factory"),
        ("no_such_module_here:make", "cannot import"),
        ("lab_driver:nothing", "no callable 'nothing'"),
        ("lab_driver:LabChip.describe", "module:factory"),
    ):
        with pytest.raises(BackendError, match=says):
            load_backend(spec)


def test_a_voltage_range_short_of_4_pi_warns():
    chip = lab_driver.LabChip(span=4.36 * math.sqrt(2.25))  # the power law at v_pi 4.36: 2.25 pi
    chip.phase_law = PhaseLaw("power", v_pi=4.36)
    with pytest.warns(UserWarning, match="64 of 64 controls span only 2.25 pi"):
        check_backend(chip)
    chip = lab_driver.LabChip(span=4.36 * 2.0)  # exactly 4 pi: no warning
    chip.phase_law = PhaseLaw("power", v_pi=4.36)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_backend(chip)


def test_load_without_the_lab_chip_warns_and_keeps_the_saved_matrix(mapped):
    path, model = mapped
    with pytest.warns(UserWarning, match="'LabChip' backend, which load cannot rebuild"):
        loaded = PhotonicSNNTD3.load(path)
    assert loaded.backend is None and loaded.hardware_mode == "static"
    np.testing.assert_array_equal(loaded.calibration.equivalent, model.calibration.equivalent)


def test_a_live_model_loaded_without_its_lab_chip_comes_back_static_and_says_so(mapped, tmp_path):
    path, _ = mapped
    with pytest.warns(UserWarning) as said:  # saved static: nothing to say about the mode
        PhotonicSNNTD3.load(path)
    assert not any("in static mode" in str(w.message) for w in said)
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=KW, seed=0)
    model.map_to_chip(lab_driver.make_chip(), install="live", init="random", iterations=20, seed=0)
    assert model.hardware_mode == "live"
    model.save(tmp_path / "live.zip")
    with pytest.warns(UserWarning, match="without its chip in static mode"):
        loaded = PhotonicSNNTD3.load(tmp_path / "live.zip")
    assert loaded.backend is None and loaded.hardware_mode == "static"  # live needs the chip


def test_load_on_another_chip_warns_on_its_serial_and_refuses_other_sizes(mapped):
    path, model = mapped
    other = lab_driver.LabChip(serial="LAB-0002")
    with pytest.warns(UserWarning, match="serial: saved 'LAB-0001', now 'LAB-0002'"):
        loaded = PhotonicSNNTD3.load(path, backend=other)
    np.testing.assert_array_equal(other.get_voltages(), model.calibration.voltages)  # programmed
    assert loaded.backend is other
    with pytest.raises(ValueError, match=r"\(n_outputs, n_inputs, n_controls\) = \(4, 4, 16\)"):
        PhotonicSNNTD3.load(path, backend=lab_driver.LabChip(n=4))


def _evaluate(capsys, path: Path, out: Path, *extra: str) -> tuple[int, dict, str]:
    argv = ["--model", str(path), "--episodes", "1", "--states", "20", "--out", str(out), *extra]
    code = evaluate.main(argv)
    captured = capsys.readouterr()
    report = json.loads((out / "report.json").read_text()) if code == 0 else {}
    return code, report, captured.out + captured.err


@pytest.mark.heavy
def test_evaluate_without_the_driver_reports_the_saved_matrix_not_a_simulated_chip(mapped, capsys, tmp_path):
    path, model = mapped
    with pytest.warns(UserWarning, match="cannot rebuild"):
        code, report, said = _evaluate(capsys, path, tmp_path / "r")
    assert code == 0
    assert "mapping it onto" not in said and "static mode only" in said
    assert report["chip"]["source"].startswith("none: the saved hardware-equivalent matrix")
    assert report["chip"]["backend"]["backend"] == "LabChip" and report["chip"]["modes"] == ["static"]
    assert list(report["hardware"]) == ["static"]
    saved = model.calibration
    assert report["calibration"]["cosine"] == saved.cosine  # the saved mapping, not one made here
    assert report["calibration"]["n_measurements"] == saved.n_measurements
    assert report["energy_estimate"]["power_w"]["heaters_w"] == pytest.approx(64 * 4e-3)  # 64 controls
    assert "Chip: none: the saved hardware-equivalent matrix" in (tmp_path / "r" / "report.md").read_text()
    with pytest.warns(UserWarning):
        code, _, said = _evaluate(capsys, path, tmp_path / "live", "--hardware", "live")
    assert code == 2 and "pass --backend module:factory" in said


@pytest.mark.heavy
def test_evaluate_on_the_driver_runs_live_through_it(mapped, capsys, tmp_path):
    path, model = mapped
    before = len(lab_driver.BUILT)
    code, report, _ = _evaluate(capsys, path, tmp_path / "r", "--backend", DRIVER)
    assert code == 0
    chip = lab_driver.BUILT[before]  # the chip the flag built
    assert report["chip"] == {
        "source": "--backend",
        "backend": chip.describe(),
        "modes": ["static", "live"],
        "live_reads": 1,
    }
    # live: every forward went through the lab chip (20 states + 1 episode of 200 steps, at least)
    assert chip.measured_vectors >= 220 and "hardware_vs_twin" in report
    np.testing.assert_array_equal(chip.get_voltages(), model.calibration.voltages)
    # three readouts averaged per live forward: three times the chip's vectors, the same forwards (a
    # Pendulum episode has no early end), and three times the energy per op
    code, averaged, _ = _evaluate(capsys, path, tmp_path / "r3", "--backend", DRIVER, "--live-reads", "3")
    assert code == 0 and averaged["chip"]["live_reads"] == 3
    assert "averages 3 readouts per forward" in (tmp_path / "r3" / "report.md").read_text()
    assert lab_driver.BUILT[before + 1].measured_vectors == 3 * chip.measured_vectors
    energy, once = averaged["energy_estimate"], report["energy_estimate"]
    assert energy["energy_per_op_pj"] == pytest.approx(3 * once["energy_per_op_pj"])
    code, _, said = _evaluate(capsys, path, tmp_path / "r0", "--backend", DRIVER, "--live-reads", "0")
    assert code == 2 and "--live-reads must be >= 1" in said and not (tmp_path / "r0").exists()


def _cli(module: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, "-m", f"sb3_photonic_snn.{module}", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env=env,
    )


@pytest.mark.slow
def test_the_command_line_runs_on_the_lab_driver(tmp_path):
    """calibrate, train (hybrid), evaluate and enjoy, each on the driver by import path."""
    w = np.random.default_rng(0).uniform(-0.9, 0.9, (8, 8))
    np.save(tmp_path / "w.npy", w)
    done = _cli("calibrate", "--weights", "w.npy", "--backend", DRIVER, "--init", "random",
                "--iterations", "300", "--out", "cal", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads((tmp_path / "cal" / "result.json").read_text())
    assert result["backend"] == lab_driver.LabChip().describe() and result["n_measurements"] > 300
    assert len((tmp_path / "cal" / "voltages.csv").read_text().splitlines()) == 1 + 64  # a header, 64 rows
    done = _cli(
        "train", "--env", "Pendulum-v1", "--pipeline", "hybrid", "-f", "logs", "--seed", "0", "-n", "500",
        "--eval-freq", "-1", "--verbose", "0", "-params", "learning_starts:200",
        "hardware.finetune_steps:200", f"hardware.backend:{DRIVER}", "hardware.mapping:paper",
        "hardware.calibration:dict(iterations=30)",
        "policy_kwargs:dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16]))",
        cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    run = tmp_path / "logs" / "photonic_snn_td3" / "Pendulum-v1_1"
    cal = json.loads((run / "calibration" / "result.json").read_text())
    assert cal["backend"]["backend"] == "LabChip" and cal["backend"]["serial"] == "LAB-0001"
    done = _cli("evaluate", "--model", str(run / "Pendulum-v1.zip"), "--backend", DRIVER, "--episodes",
                "1", "--states", "20", "--out", "rep", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert report["chip"]["backend"]["backend"] == "LabChip" and "live" in report["hardware"]
    done = _cli("enjoy", "--env", "Pendulum-v1", "-f", "logs", "--backend", DRIVER, "--no-render",
                "-n", "50", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "on LabChip" in done.stdout or "<fakes.LabChip" in done.stdout
