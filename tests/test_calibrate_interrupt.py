"""Ctrl-C during a calibration: spgd_calibrate raises the interrupt on with the best setting so far;
the calibrate command saves it, exits 130, and its resume command (--init-voltages) goes on from it.
The result's files are written whole or not at all."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sb3_photonic_snn.calibration import CalibrationResult, spgd_calibrate
from sb3_photonic_snn.calibration import result as result_module
from sb3_photonic_snn.cli import calibrate
from sb3_photonic_snn.photonics import SimulatedChip, cosine_similarity

W = np.random.default_rng(3).normal(size=(4, 4))


def _chip() -> SimulatedChip:
    return SimulatedChip("paper", 4, "ideal", seed=0)  # exact readings: a setting reads back the same


def test_an_interrupted_calibration_raises_on_with_its_best_setting():
    def stop_at(step, _cosine, _n):
        if step == 30:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt) as caught:
        spgd_calibrate(_chip(), W, iterations=200, init="random", seed=0, progress=stop_at)
    kept = caught.value.calibration
    assert isinstance(kept, CalibrationResult) and kept.stop == "interrupted"
    assert kept.error == "interrupted (KeyboardInterrupt)" and len(kept.cosine_history) < 200
    fresh = _chip()
    fresh.set_voltages(kept.voltages)  # the kept voltages realize the kept cosine
    measured = fresh.measure(np.eye(4)).T
    assert cosine_similarity(measured, W) == pytest.approx(kept.cosine, abs=1e-9)
    assert kept.cosine >= max(kept.cosine_history) - 1e-12  # the best setting seen, not the last one


def test_a_result_is_saved_whole_or_not_at_all(tmp_path, monkeypatch):
    first = spgd_calibrate(_chip(), W, iterations=5, init="random", seed=0)
    first.save(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    second = spgd_calibrate(_chip(), W, iterations=5, init="random", seed=1)

    def broken(*_a, **_k):
        raise OSError("disk full")

    monkeypatch.setattr(result_module.json, "dumps", broken)
    with pytest.raises(OSError, match="disk full"):
        second.save(tmp_path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # nothing half-written
    monkeypatch.undo()
    second.save(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["equivalent.npy", "result.json", "voltages.csv"]
    back = CalibrationResult.load(tmp_path)
    np.testing.assert_array_equal(back.voltages, second.voltages)


def test_the_command_saves_the_best_setting_on_ctrl_c_and_resumes_from_it(tmp_path, monkeypatch, capsys):
    weights = tmp_path / "w.npy"
    np.save(weights, W)
    out = tmp_path / "cal"
    argv = ["--weights", str(weights), "--out", str(out), "--init", "random", "--iterations", "150",
            "--backend", "interrupting:make_chip"]  # fmt: skip
    monkeypatch.setenv("INTERRUPT_AT", "200")  # the 200th reading, mid-SPGD
    assert calibrate.main(argv) == 130
    err = capsys.readouterr().err
    cut = json.loads((out / "result.json").read_text())
    assert cut["stop"] == "interrupted" and (out / "voltages.csv").is_file()
    assert f"resume with: python -m sb3_photonic_snn.calibrate {' '.join(argv)} --init-voltages {out}" in err
    monkeypatch.delenv("INTERRUPT_AT")
    assert calibrate.main([*argv, "--init-voltages", str(out)]) == 0
    resumed = json.loads((out / "result.json").read_text())
    assert resumed["stop"] != "interrupted" and resumed["cosine"] >= cut["cosine"] - 1e-3
    history = resumed["cosine_history"]
    assert history[0] == pytest.approx(cut["cosine"], abs=0.05)  # it starts where the cut one ended


@pytest.mark.parametrize(
    "content, says",
    [("control,voltage_v\n0,1.0\n", "holds 1 voltages; the chip takes"),
     ("not,a,csv\nx,y\n", "is not a voltages.csv")],
    ids=["too-few", "garbled"],
)  # fmt: skip
def test_init_voltages_that_do_not_fit_the_chip_are_refused(tmp_path, capsys, content, says):
    weights = tmp_path / "w.npy"
    np.save(weights, W)
    (tmp_path / "v.csv").write_text(content)
    argv = [
        "--weights",
        str(weights),
        "--out",
        str(tmp_path / "o"),
        "--init-voltages",
        str(tmp_path / "v.csv"),
    ]
    assert calibrate.main(argv) == 2 and says in capsys.readouterr().err
