"""Sweeps on Ray Tune: the sweep file, the table against hand-computed values, and a real 2-trial grid
that is killed after its first trial and resumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sb3_photonic_snn.cli.config import ConfigError
from sb3_photonic_snn.cli.sweep import load_sweep, trial_argv
from sb3_photonic_snn.cli.sweep_results import rows

pytestmark = pytest.mark.slow  # end-to-end: deselect with -m 'not slow'

TINY = Path(__file__).resolve().parents[1] / "sweeps" / "tiny.yml"


def test_a_trial_is_the_train_command_with_its_grid_values(tmp_path):
    sweep = load_sweep(TINY)
    argv = trial_argv(sweep, {"policy_kwargs.time_steps": "2", "seed": 0}, str(tmp_path))
    assert argv[argv.index("--seed") + 1] == "0" and argv[argv.index("-n") + 1] == "400"
    assert argv[-1] == "policy_kwargs.time_steps:2" and "learning_starts:100" in argv
    from sb3_photonic_snn.cli import train
    from sb3_photonic_snn.cli.config import apply_overrides

    args = train.parse_args(argv)
    entry = apply_overrides({"policy_kwargs": {"time_steps": 1}}, args.hyperparams)
    assert entry["policy_kwargs"] == {"time_steps": 2, "net_arch": {"pi": [8, 8], "qf": [16, 16]}}
    bad = tmp_path / "bad.yml"
    bad.write_text("env: Pendulum-v1\nn_timesteps: 10\nseeds: [0]\ngrid: {gamma: []}\n")
    with pytest.raises(ConfigError, match="non-empty list"):
        load_sweep(bad)
    bad.write_text("env: Pendulum-v1\nn_timesteps: 10\nseeds: [0]\ngrid: {gamma: [0.9]}\nbogus: 1\n")
    with pytest.raises(ConfigError, match=r"unknown sweep key\(s\) \['bogus'\]"):
        load_sweep(bad)


def test_the_table_has_one_row_per_configuration_over_its_seeds():
    sweep = load_sweep(TINY)
    trials = [
        {"policy_kwargs.time_steps": "1", "seed": 0, "final_reward": -300.0, "best_reward": -250.0,
         "steps_to_threshold": 1000, "wall_s": 10.0},
        {"policy_kwargs.time_steps": "1", "seed": 1, "final_reward": -100.0, "best_reward": -50.0,
         "steps_to_threshold": None, "wall_s": 14.0},
        {"policy_kwargs.time_steps": "2", "seed": 0, "final_reward": -200.0, "best_reward": -200.0,
         "steps_to_threshold": 3000, "wall_s": 20.0},
    ]  # fmt: skip
    one, two = rows(sweep, trials)
    assert one["T"] == "1" and one["seeds"] == [0, 1]
    assert one["final_reward"] == (-200.0, 100.0) and one["best_reward"] == (-150.0, 100.0)
    assert one["steps_to_threshold"] == (1000.0, 0.0) and one["reached_threshold"] == "1 of 2"
    assert one["wall_s"] == (12.0, 2.0) and two["final_reward"] == (-200.0, 0.0)


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (an orphan's new parent may be slow to reap it)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_trial_process_ends_when_its_parent_is_killed():
    child = (
        "from sb3_photonic_snn.cli.sweep import exit_with_parent; import time; "
        "exit_with_parent(0.05); print('ready', flush=True); time.sleep(60)"
    )
    parent = (
        "import subprocess, sys, time; "
        f"p = subprocess.Popen([sys.executable, '-c', {child!r}]); print(p.pid, flush=True); time.sleep(60)"
    )
    middle = subprocess.Popen([sys.executable, "-c", parent], stdout=subprocess.PIPE, text=True)
    worker = int(middle.stdout.readline())
    assert middle.stdout.readline().strip() == "ready" and _alive(worker)
    middle.kill()  # SIGKILL: nothing of the parent runs, as when Ray's raylet is killed
    middle.wait()
    deadline = time.time() + 10
    while _alive(worker) and time.time() < deadline:
        time.sleep(0.05)
    assert not _alive(worker), "the worker outlived its parent"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid that no longer runs: a raylet that is gone while the worker's parent lives
    orphan = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.DEVNULL,
                              env={**os.environ, "RAY_RAYLET_PID": str(dead.pid)})  # fmt: skip
    assert orphan.wait(timeout=30) == 1  # the watchdog's exit code, long before the 60 s sleep ends


def test_stored_trials_are_the_finished_ones_with_their_grid_values(tmp_path):
    from sb3_photonic_snn.cli.sweep_results import stored_trials

    def trial(name, result=None, error=False, params=None):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "params.json").write_text(json.dumps(params or {"T": "1", "seed": 0}))
        if result is not None:  # Ray appends one json line per report; the last one counts
            (folder / "result.json").write_text(
                json.dumps({"final_reward": -1.0}) + "\n" + json.dumps(result)
            )
        if error:
            (folder / "error.txt").write_text("Traceback ...")

    trial("run_trial_0", {"final_reward": -100.0, "timestamp": 1000.0, "time_total_s": 50.0})
    trial("run_trial_1", {"final_reward": -50.0, "timestamp": 1300.0, "time_total_s": 100.0}, error=True)
    trial("run_trial_2", error=True)  # failed before reporting
    trial("run_trial_3")  # still running
    trials, failed, span = stored_trials(tmp_path, ["T", "seed"])
    assert [t["final_reward"] for t in trials] == [-100.0, -50.0] and trials[0]["T"] == "1"
    assert failed == 1 and span == 1300.0 - 950.0  # first start (1000 - 50) to last end
    with pytest.raises(ConfigError, match=r"has no \['hidden'\]"):
        stored_trials(tmp_path, ["T", "hidden", "seed"])


def test_an_included_results_json_joins_the_stored_trials_once(tmp_path):
    from sb3_photonic_snn.cli.sweep import parse_args, sweep_command
    from sb3_photonic_snn.cli.sweep_results import write_results

    sweep = load_sweep(TINY)
    curve = {"steps_to_threshold": 200, "wall_s": 10.0, "eval_steps": [200, 400]}
    one = {"policy_kwargs.time_steps": "1", "seed": 0, "final_reward": -300.0, "best_reward": -250.0}
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    write_results(sweep, [{**one, **curve, "eval_means": [-250.0, -300.0]}], 0, 10.0, earlier)
    store = tmp_path / "store" / sweep.name  # the other slice (T=2), as Ray stores it
    (store / "run_trial_0").mkdir(parents=True)
    (store / "experiment_state-2026.json").write_text("{}")
    (store / "run_trial_0" / "params.json").write_text(
        json.dumps({"policy_kwargs.time_steps": "2", "seed": 0})
    )
    two = {"final_reward": -100.0, "best_reward": -100.0, "eval_means": [-150.0, -100.0], **curve}
    (store / "run_trial_0" / "result.json").write_text(
        json.dumps({**two, "timestamp": 50, "time_total_s": 10})
    )
    argv = ["--config", str(TINY), "--storage", str(tmp_path / "store"), "--results-only"]
    include = ["--include", str(earlier / "results.json")]
    result = sweep_command(parse_args([*argv, *include, "--out", str(tmp_path / "out")]))
    assert (result["trials"], result["of"]) == (2, 2)
    assert [(r["T"], r["final_reward"]) for r in result["rows"]] == [
        ("1", (-300.0, 0.0)),
        ("2", (-100.0, 0.0)),
    ]
    assert (
        "2 of 2 trials finished, 0 failed; 1 of them from --include"
        in (tmp_path / "out" / "results.md").read_text()
    )
    alone = ["--config", str(TINY), "--storage", str(tmp_path / "none"), "--results-only", *include]
    sweep_command(
        parse_args([*alone, "--out", str(tmp_path / "alone")])
    )  # no store: the included trials only
    head = (tmp_path / "alone" / "results.md").read_text().splitlines()[2]
    assert head.startswith("1 of 2 trials finished, 0 failed; 1 of them from --include ")
    assert head.endswith("their training walls add up to 10 s. " + head.split(" s. ", 1)[1])
    with pytest.raises(ConfigError, match=r"'policy_kwargs.time_steps': '1', 'seed': 0\} is there twice"):
        sweep_command(parse_args([*argv, *include, *include, "--out", str(tmp_path / "out")]))
    other = json.loads((earlier / "results.json").read_text())
    other["runs"][0]["policy_kwargs.time_steps"] = "8"
    (earlier / "results.json").write_text(json.dumps(other))
    with pytest.raises(
        ConfigError, match=r"not in the grid of tiny \(grid key\(s\) \['policy_kwargs.time_steps'\]\)"
    ):
        sweep_command(parse_args([*argv, *include]))
    run = ["--config", str(TINY), "--storage", str(tmp_path / "new"), "-f", str(tmp_path / "logs"), *include]
    with pytest.raises(ConfigError, match="not in the grid"):  # refused before Ray starts or a folder is made
        sweep_command(parse_args(run))
    assert not (tmp_path / "new").exists() and not (tmp_path / "logs").exists()


def _finished_runs(logs: Path) -> list[str]:
    done = []
    for summary in logs.glob("photonic_snn_td3/*/summary.json"):
        if json.loads(summary.read_text()).get("status") == "complete":
            done.append(str(summary.parent))
    return done


def test_a_killed_sweep_resumes_and_keeps_its_finished_trial(tmp_path):
    logs, store = tmp_path / "logs", tmp_path / "store"
    # trials long enough that the second is still running when Ray has stored the first as done, even on
    # a loaded machine; Ray stores its state every second (its default period adapts, and can lag a trial)
    config = tmp_path / "tiny.yml"
    config.write_text(TINY.read_text().replace("n_timesteps: 400", "n_timesteps: 2000"))
    cmd = [sys.executable, "-m", "sb3_photonic_snn.sweep", "--config", str(config), "-f", str(logs)]
    cmd += ["--storage", str(store), "--cpus", "1"]  # one trial at a time
    env = {**os.environ, "TUNE_GLOBAL_CHECKPOINT_S": "1"}
    first = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=env
    )
    deadline = time.time() + 600
    while time.time() < deadline and first.poll() is None:
        states = list((store / "tiny").glob("experiment_state-*.json"))
        stored = states and "TERMINATED" in states[0].read_text()  # Ray holds the first trial as done
        if stored and len(list(logs.glob("photonic_snn_td3/*/*/config.yml"))) == 2:  # the second began
            break
        time.sleep(0.2)
    # the sweep's own process group: the driver and Ray's head; the trial worker has its own group and
    # must end by itself (its watchdog: the test below), not train on beside the restored sweep
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    kept = _finished_runs(logs)
    assert len(kept) == 1, "the sweep was not killed during its second trial"
    partial = subprocess.run([*cmd, "--results-only"], capture_output=True, text=True, timeout=300)
    assert partial.returncode == 0, partial.stderr[-3000:]
    stored = json.loads((store / "tiny" / "results.json").read_text())  # the table so far: 1 of 2
    assert (stored["trials"], stored["of"]) == (1, 2) and [r["run_dir"] for r in stored["runs"]] == kept
    assert "1 of 2 trials finished" in (store / "tiny" / "results.md").read_text()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "restoring the sweep" in done.stdout
    results = json.loads((store / "tiny" / "results.json").read_text())
    assert results["trials"] == 2 and results["failed"] == 0
    assert kept[0] in {r["run_dir"] for r in results["runs"]}  # restored, not trained again
    assert len(_finished_runs(logs)) == 2
    for r in results["runs"]:  # the table's numbers are the runs' own evaluations
        means = np.load(Path(r["run_dir"]) / "evaluations.npz")["results"].mean(axis=1)
        assert r["final_reward"] == pytest.approx(means[-1]) and r["best_reward"] == pytest.approx(
            means.max()
        )
    assert (store / "tiny" / "curves_T.png").stat().st_size > 10_000
    assert "| T | seeds | final_reward |" in (store / "tiny" / "results.md").read_text()


@pytest.mark.parametrize("path", sorted(TINY.parent.glob("*.yml")), ids=lambda p: p.name)
def test_every_shipped_sweep_file_gives_train_commands_that_parse(path):
    from sb3_photonic_snn.cli import train
    from sb3_photonic_snn.cli.config import apply_overrides

    sweep = load_sweep(path)
    first = {key: next(iter(values)) for key, values in sweep.grid.items()}
    args = train.parse_args(trial_argv(sweep, {**first, "seed": sweep.seeds[0]}, "logs"))
    assert args.env == sweep.env and args.n_timesteps == sweep.n_timesteps
    entry = apply_overrides({}, args.hyperparams)
    for key, label in first.items():  # each grid key lands where its dotted name points
        *blocks, name = key.split(".")
        for block in blocks:
            entry = entry[block]
        assert entry[name] == sweep.grid[key][label]
        entry = apply_overrides({}, args.hyperparams)
