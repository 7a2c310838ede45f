"""Ctrl-C in the train command, in a subprocess (a real SIGINT at a chosen step): the model with every
chip layer mapped so far and its replay buffer are saved, the run says where and how to resume, exits
130 without a traceback, and the resume command it gives finishes the run's steps."""

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # end-to-end

TESTS = Path(__file__).resolve().parent
TINY = [
    "--env", "Pendulum-v1", "--pipeline", "hybrid", "--seed", "1", "-n", "600", "--eval-freq", "-1",
    "--verbose", "0", "-params", "learning_starts:200", "hardware.finetune_steps:200",
    "hardware.calibration:dict(iterations=20)", "callback:'interrupting.InterruptAt'",
    "policy_kwargs:dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16]))",
]  # fmt: skip


def _train(args: list[str], cwd: Path, interrupt_at: int | None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    env.pop("INTERRUPT_AT", None)
    if interrupt_at is not None:
        env["INTERRUPT_AT"] = str(interrupt_at)
    command = [sys.executable, "-m", "sb3_photonic_snn.train", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=cwd, env=env)


@pytest.mark.parametrize("at, on_chip", [(300, []), (500, ["L2"])], ids=["pretraining", "fine-tuning"])
def test_an_interrupted_run_keeps_its_work_and_resumes_to_the_end(tmp_path, at, on_chip):
    stopped = _train([*TINY, "-f", "logs"], tmp_path, interrupt_at=at)
    assert stopped.returncode == 130, stopped.stderr[-3000:]
    assert "Traceback" not in stopped.stderr
    run = tmp_path / "logs" / "photonic_snn_td3" / "Pendulum-v1_1"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["step"] == at
    assert summary["steps_left"] == 600 - at and summary["on_chip"] == on_chip
    assert (run / summary["model"]).is_file() and (run / summary["replay_buffer"]).is_file()
    assert (
        f"interrupted at step {at} ({600 - at} steps left)" in stopped.stderr
        and str(run.relative_to(tmp_path)) in stopped.stderr
    )
    resume = shlex.split(summary["resume"])
    assert resume[:3] == ["python", "-m", "sb3_photonic_snn.train"]
    assert resume[-4:] == [
        "-i",
        str(Path("logs/photonic_snn_td3/Pendulum-v1_1/Pendulum-v1.zip")),
        "-n",
        str(600 - at),
    ]
    done = _train(resume[3:], tmp_path, interrupt_at=None)
    assert done.returncode == 0, done.stderr[-3000:]
    final = json.loads(
        (tmp_path / "logs" / "photonic_snn_td3" / "Pendulum-v1_2" / "summary.json").read_text()
    )
    assert final["steps"] == 600 and final["mapped_at_step"] == 400  # mapped once, at the planned step
    assert "continuing from" in done.stdout and "with its replay buffer replay_buffer.pkl" in done.stdout


def test_the_resume_command_sets_i_and_n_anew_and_keeps_the_rest():
    from sb3_photonic_snn.cli.train import resume_command

    line = ["--env", "Hopper-v4", "-n", "1000", "-i", "old.zip", "--seed", "2", "--n-timesteps=5", "-P"]
    assert shlex.split(resume_command(line, Path("runs/x/Hopper-v4.zip"), 250)) == [
        "python", "-m", "sb3_photonic_snn.train", "--env", "Hopper-v4", "--seed", "2", "-P",
        "-i", "runs/x/Hopper-v4.zip", "-n", "250",
    ]  # fmt: skip
