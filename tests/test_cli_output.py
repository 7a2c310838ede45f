"""What the commands print: gymnasium's v4 deprecation once per env and MuJoCo's compiler warnings once,
not at every env they make."""

import pytest

SAY_ONCE = """
import subprocess, sys
import gymnasium as gym
from sb3_photonic_snn.cli.common import quiet_repeats
quiet_repeats()  # what every command does first (run_cli)
for _ in range(3):
    for env in ("Walker2d-v4", "Hopper-v4", "HalfCheetah-v4"):
        gym.make(env).close()
    subprocess.run([sys.executable, "-c", "pass"])  # changes the warning filters (os.get_exec_path)
"""


def test_the_v4_deprecation_and_mujocos_compiler_warning_are_said_once_per_command():
    import subprocess
    import sys

    err = subprocess.run([sys.executable, "-c", SAY_ONCE], capture_output=True, text=True, check=True).stderr
    for env in ("Walker2d-v4", "Hopper-v4", "HalfCheetah-v4"):
        assert err.count(f"The environment {env} is out of date") == 1
    assert err.count("settotalmass") == 1 and "MuJoCoWarning: MuJoCo: compiler attribute" in err


def test_a_tiled_calibrations_curve_keeps_its_tiles_apart_and_a_single_one_stars_its_result(
    tmp_path, monkeypatch
):
    import numpy as np

    from sb3_photonic_snn.calibration import CalibrationResult
    from sb3_photonic_snn.cli import plots

    seen = []
    monkeypatch.setattr(plots, "similarity_curve", lambda *a, **k: seen.append((a, k)))
    tiled = CalibrationResult(
        voltages=np.zeros(2), equivalent=np.eye(2), gain=1.0, cosine=0.7, cosine_history=[0.5, 0.6, 0.2, 0.8],
        nmse_history=[0.0] * 4, measurements_history=[10, 20, 40, 50], n_measurements=50, wall_time_s=0.0,
        seed=0, backend={}, settings={}, tiles=[{"n_measurements": 30}, {"n_measurements": 20}],
    )  # fmt: skip
    plots.calibration_curve(tiled, tmp_path / "t.png", "L2's mapping")
    (curves, _path, _xlabel, title), kwargs = seen[-1]
    ((x, y),) = curves.values()
    assert x == [10, 20, 30, 40, 50] and np.isnan(y[2]) and y[:2] == [0.5, 0.6]  # no line from tile 1 to 2
    assert title == "L2's mapping on 2 tiles: the whole layer's cosine 0.7000" and kwargs["boundaries"] == [
        30
    ]
    single = CalibrationResult(**{**tiled.__dict__, "tiles": None, "cosine": 0.95})
    plots.calibration_curve(single, tmp_path / "s.png", "L2's mapping")
    (curves, _path, _xlabel, title), kwargs = seen[-1]
    assert kwargs["final"] == 0.95 and "cosine 0.9500 (the best setting, re-measured)" in title


@pytest.mark.heavy
def test_train_is_quiet_by_default_and_shows_sb3s_logs_with_v(tmp_path, capsys):
    from sb3_photonic_snn.cli import train

    base = ["--env", "Pendulum-v1", "-n", "600", "--eval-freq", "-1", "--log-interval", "1"]
    base += ["-params", "learning_starts:100"]
    assert train.main([*base, "-f", str(tmp_path / "quiet")]) == 0
    quiet = capsys.readouterr().out
    assert "rollout/" not in quiet and "software reward" in quiet  # the summary, not SB3's tables
    assert train.main([*base, "-f", str(tmp_path / "loud"), "-v"]) == 0
    loud = capsys.readouterr().out
    assert "rollout/" in loud and len(loud.splitlines()) > len(quiet.splitlines()) + 10


def test_ctrl_c_outside_a_stage_that_keeps_work_ends_a_command_with_130_and_one_line(capsys):
    import argparse

    from sb3_photonic_snn.cli.common import run_cli

    def setup(_args):
        raise KeyboardInterrupt  # as Python raises it on SIGINT, say while the env is being made

    assert run_cli(setup, argparse.Namespace()) == (130, None)
    assert capsys.readouterr().err == "interrupted (Ctrl-C)\n"
