"""train and evaluate end to end in subprocesses with tiny budgets, and every error's exit code."""

import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli.common import PRETRAINED_SUFFIX, run_file
from sb3_photonic_snn.cli.config import ConfigError
from sb3_photonic_snn.cli.figures import episodes
from sb3_photonic_snn.pipeline.hybrid import stages_of_mapped_checkpoint

pytestmark = pytest.mark.slow  # end-to-end: deselect with -m 'not slow'

TINY = [
    "-n",
    "600",
    "-params",
    "learning_starts:200",
    "hardware.finetune_steps:200",
    "hardware.calibration:dict(iterations=20)",
    "hardware.live_reads:2",  # the live chip averages two readouts per forward
    "policy_kwargs:dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16]))",  # the best mapping, fast
    "--eval-freq",
    "500",  # once before the mapping at 400 would not show the chip's metrics: once after it
    "--eval-episodes",
    "1",
    "--verbose",
    "0",
]


QUIET = ("--eval-freq", "-1", "--verbose", "0")


def run(module: str, *args: str, timeout: int = 300, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", f"sb3_photonic_snn.{module}", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    logs = tmp_path_factory.mktemp("logs")
    done = run(
        "train",
        "--env",
        "Pendulum-v1",
        "--pipeline",
        "hybrid",
        "-f",
        str(logs),
        "--seed",
        "3",
        "--save-freq",
        "500",
        "--save-replay-buffer",
        "--tensorboard-log",
        str(logs / "tb"),
        "--log-interval",
        "1",
        *TINY,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "hw vs twin (paper's metric, 1000 deployed states)" in done.stdout
    assert "calibration similarity" in done.stdout
    return logs / "photonic_snn_td3" / "Pendulum-v1_1"


def test_train_writes_the_zoo_layout(trained):
    for name in (
        "Pendulum-v1.zip",
        "best_model.zip",
        "evaluations.npz",
        "Pendulum-v1/config.yml",
        "Pendulum-v1/args.yml",
        "Pendulum-v1/command.txt",
        "learning_curve.png",
        "0.monitor.csv",
        "calibration/voltages.csv",
        "calibration/result.json",
        "calibration/similarity.png",
        "summary.json",
    ):
        assert (trained / name).stat().st_size > 0, name
    evaluations = np.load(trained / "evaluations.npz")
    assert set(evaluations.files) >= {"timesteps", "results", "ep_lengths"}
    assert np.isfinite(evaluations["results"]).all()
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["steps"] == 600 and summary["mapped_at_step"] == 400  # -n counts both stages
    stages = ("software_before_mapping", "chip_right_after_mapping", "chip_after_finetuning_")
    assert set(summary["rewards"]) == {*stages[:2], stages[2] + "twin", stages[2] + "live"}
    twin = summary["hardware_vs_twin"]
    assert 0 <= twin["mean_pct"] <= twin["max_pct"] and 0 <= twin["spike_flip_fraction"] <= 1
    assert (twin["n_states"], twin["seed"]) == (1000, 0) and twin["states"].startswith(
        "visited by the deployed"
    )
    config = yaml.safe_load((trained / "Pendulum-v1" / "config.yml").read_text())
    assert config["policy_kwargs"]["time_steps"] == 1 and config["hardware"]["finetune_steps"] == 200
    assert list(trained.glob("rl_model_*_steps.zip")) and list(trained.glob("*replay_buffer*.pkl"))
    assert summary["status"] == "complete" and (trained / "Pendulum-v1_pretrained.zip").is_file()
    assert summary["mapping"] == "best" and summary["calibration_cosine"] > 0.9  # aware + characterized
    hardware = summary["hardware"]  # what "best" meant for this run: the preset under the yaml's own keys
    assert hardware["hardware_aware"] is True and hardware["read_noise"] is True
    assert PhotonicSNNTD3.load(trained / "Pendulum-v1.zip").live_reads == hardware["live_reads"] == 2
    assert hardware["calibration"] == {"offsets": "characterize", "iterations": 20}  # -params over the preset
    result = json.loads((trained / "calibration" / "result.json").read_text())
    # paper N=8: the attenuators in 2 groups (3 settings each), the base twice, one setting per column (9)
    assert result["settings"]["characterization_measurements"] == (2 * 3 + 2 + 9) * 8
    command = (trained / "Pendulum-v1" / "command.txt").read_text()
    assert shlex.split(command)[:3] == ["python", "-m", "sb3_photonic_snn.train"]
    assert "hardware.calibration:dict(iterations=20)" in shlex.split(command)  # quoted, pastes back
    tb = list((trained.parent.parent / "tb").rglob("events.out.tfevents*"))
    assert tb, "no TensorBoard events"
    assert tb[0].parent.name == "photonic_snn_td3_Pendulum-v1_1"  # the algorithm in the run's name
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tb[0].parent))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"hardware/calibration_cosine", "snn/firing_rate_lif1", "eval/mean_reward"} <= tags
    assert {"eval/hw_vs_twin_pct", "eval/spike_flip_fraction", "rollout/ep_rew_mean"} <= tags


def test_continue_training_from_checkpoint(trained, tmp_path):
    ckpt = sorted(trained.glob("rl_model_*_steps.zip"))[-1]
    done = run(
        "train",
        "--env",
        "Pendulum-v1",
        "-i",
        ckpt.name,  # relative to the folder the command runs in
        "-f",
        str(tmp_path),
        "-n",
        "300",
        *QUIET,
        cwd=ckpt.parent,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    args_file = next(tmp_path.glob("photonic_snn_td3/*/Pendulum-v1/args.yml"))
    agent = yaml.safe_load(args_file.read_text())["trained_agent"]
    assert not Path(agent).is_absolute()  # relative to the run folder: the folders can move together
    assert (args_file.parent.parent / agent).resolve() == ckpt.resolve()
    steps = ckpt.name.split("_")[2]
    assert f"with its replay buffer rl_model_replay_buffer_{steps}_steps.pkl" in done.stdout
    summary = json.loads(next(tmp_path.glob("photonic_snn_td3/*/summary.json")).read_text())
    assert summary["steps"] == int(steps) + 300  # the step count goes on (the zoo restarts it)


def test_hybrid_resume_after_the_mapping_fine_tunes_on_without_mapping_again(trained, tmp_path):
    ckpt = trained / "rl_model_500_steps.zip"  # saved on the chip: the fixture mapped at step 400
    args = ["--env", "Pendulum-v1", "--pipeline", "hybrid", "-i", str(ckpt), "-f", str(tmp_path)]
    done = run("train", *args, "-n", "300", *TINY[2:])  # 300 < finetune_steps: fine-tuning only
    assert done.returncode == 0, done.stderr[-3000:]
    assert "is already on the chip (mapped at step 400): 300 more steps of fine-tuning" in done.stdout
    resumed = next(tmp_path.glob("photonic_snn_td3/Pendulum-v1_*"))
    first, summary = (json.loads((d / "summary.json").read_text()) for d in (trained, resumed))
    assert summary["steps"] == 800 and summary["mapped_at_step"] == 400
    for stage in ("software_before_mapping", "chip_right_after_mapping"):  # the first run's record
        assert summary["rewards"][stage] == first["rewards"][stage]
    voltages = [(d / "calibration" / "voltages.csv").read_text() for d in (trained, resumed)]
    assert voltages[0] == voltages[1]  # the calibration of step 400, not a new one
    assert (resumed / "hybrid_stages.json").read_text() == (trained / "hybrid_stages.json").read_text()
    # the change since the mapping is measured on the states of the first run (--seed 3), not this one's
    assert yaml.safe_load(run_file(resumed, "args.yml").read_text())["seed"] == 0
    assert summary["probe_seed"] == first["probe_seed"] == 3
    (tmp_path / "alone").mkdir()
    lone = Path(shutil.copy(ckpt, tmp_path / "alone"))  # without its run folder's record
    done = run("train", *args[:5], str(lone), "-f", str(tmp_path / "alone"), "-n", "300", *TINY[2:])
    assert done.returncode == 2 and "has no hybrid_stages.json" in done.stderr
    (tmp_path / "alone" / "hybrid_stages.json").write_text('{"mapped_at_step": 4')  # cut short
    with pytest.raises(ConfigError, match=r"cannot read .*hybrid_stages\.json"):
        stages_of_mapped_checkpoint(str(lone))


def test_hybrid_resume_from_the_mapping_step_maps_at_the_start(trained, tmp_path):
    pretrained = trained / "Pendulum-v1_pretrained.zip"  # saved in software at step 400, then mapped
    args = ["--env", "Pendulum-v1", "--pipeline", "hybrid", "-f", str(tmp_path), "-n", "200", *TINY[2:]]
    fresh = run("train", *args)  # -n equal to finetune_steps leaves nothing to pre-train
    assert fresh.returncode == 2 and "must be below the run's 200 steps" in fresh.stderr
    done = run("train", *args, "-i", str(pretrained))  # a resume may spend every step on the chip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "hybrid pipeline: 0 steps" in done.stdout and "the chip for the last 200" in done.stdout
    resumed = next(tmp_path.glob("photonic_snn_td3/Pendulum-v1_*"))
    summary = json.loads((resumed / "summary.json").read_text())
    assert summary["steps"] == 600 and summary["mapped_at_step"] == 400
    stages = json.loads((resumed / "hybrid_stages.json").read_text())
    assert stages["mapped_at_step"] == 400 and (resumed / "calibration" / "voltages.csv").is_file()
    assert "empty replay buffer (Pendulum-v1_pretrained_replay_buffer.pkl not found)" in done.stdout
    assert episodes(resumed)[0].tolist() == [200, 400, 600]  # the first run up to its mapping, then this one


def test_evaluate_report(trained, tmp_path):
    out = tmp_path / "report"
    done = run(
        "evaluate",
        "--model",
        str(trained / "Pendulum-v1.zip"),
        "--episodes",
        "2",
        "--states",
        "60",
        "--hardware",
        "both",
        "--compare",
        str(trained / "best_model.zip"),
        "--out",
        str(out),
    )
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    for mode in ("static", "live"):
        hw = report["hardware"][mode]
        assert np.isfinite(hw["reward"]["mean"]) and np.isfinite(hw["action_deviation"]["mean_pct"])
        assert np.isfinite(hw["layer_error"]["std"])
    twin = report["hardware_vs_twin"]
    assert 0 <= twin["mean_pct"] <= twin["max_pct"] and 0 <= twin["spike_flip_fraction"] <= 1
    assert twin["states"] == report["states_visited_by"] and "pre" not in report["software_path"][:5]
    assert "**The software path** is the model's own software layers" in (out / "report.md").read_text()
    # recorded paths are relative to the report's folder, so a report can move with its model
    assert (out / report["model"]).resolve() == (trained / "Pendulum-v1.zip").resolve()
    assert not Path(report["model"]).is_absolute() and report["training_curve"] == "training_curve.png"
    assert "compare" in report and "the paper's metric" in (out / "report.md").read_text()
    whole = report["actor_per_inference"]  # every layer of the 3-layer actor, the chip's L2 among them
    assert [(layer["layer"], layer["on_chip"]) for layer in whole["layers"]][1] == ("L2", True)
    assert len(whole["layers"]) == 3 and whole["energy_nj"]["chips"] > 0 and whole["cpu_us_measured"] > 0
    # beside it, the same ops on the TPU v1 at its peak (92 TOPS at 40 W busy, cited)
    assert whole["accelerator"]["nj_same_ops"] == pytest.approx(whole["ops"] / 2.3e12 * 1e9)
    assert f"{whole['accelerator']['nj_same_ops']:.2f} nJ" in (out / "report.md").read_text()
    # energy: the 8x8 layer on a typical paper-topology chip has 8*9/2 + 8 = 44 heaters; naive, each
    # draws 2 P_pi = 50 mW (2.2 W); the mapping programs the cheapest equivalent setting
    heaters, energy = report["heaters"], report["energy_estimate"]
    assert heaters["naive_expectation_w"] == pytest.approx(44 * 0.050, rel=1e-6)
    assert heaters["programmed_w"] == pytest.approx(sum(heaters["per_control_mw"]) / 1e3)
    assert len(heaters["per_control_mw"]) == 44 and heaters["below_naive_pct"] >= 30
    parts = {k: v for k, v in energy["power_w"].items() if k != "total_w"}
    assert parts["heaters_w"] == pytest.approx(heaters["programmed_w"])
    assert energy["power_w"]["total_w"] == pytest.approx(sum(parts.values()))
    # the fixture's live chip averages 2 readouts per forward (hardware.live_reads:2): half the useful ops
    assert report["chip"]["live_reads"] == 2 and energy["reads"] == 2
    assert energy["throughput_tops"] == pytest.approx(2 * 8**2 * 4.883e9 / 2 / 1e12)
    assert energy["tops_per_w"] == pytest.approx(energy["throughput_tops"] / energy["power_w"]["total_w"])
    text = (out / "report.md").read_text()
    assert "hardware (live)" in text and "estimates" in text and "naive expectation" in text
    assert "the live chip averages 2 readouts per forward" in text
    pngs = ("rewards.png", "action_deviation.png", "layer_error.png", "channels.png", "similarity.png")
    for png in (*pngs, "heaters.png", "training_curve.png"):
        assert (out / png).stat().st_size > 5000, png


def test_the_whole_actor_on_chips_from_the_command_line(tmp_path):
    """hardware.layers: all maps L1, L2 and the output layer at the split step; the summary, the saved
    zip and the evaluate report carry every layer, and all the actor's MACs are on chips."""
    done = run("train", "--env", "Pendulum-v1", "--pipeline", "hybrid", "-f", str(tmp_path), "--seed", "3",
               *TINY[:3], "hardware.layers:all", "hardware.layer_stagger:50", *TINY[3:])  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    run_dir = tmp_path / "photonic_snn_td3" / "Pendulum-v1_1"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert sorted(summary["other_chip_layers"]) == ["L1", "L3"] and summary["chip_mac_fraction"] == 1.0
    at = summary["mapped_at_step"]  # L1 at the split (400), then L2 and L3 50 steps apart
    assert [summary["other_chip_layers"][k]["mapped_at_step"] for k in ("L1", "L3")] == [at, at + 100]
    stages = json.loads((run_dir / "hybrid_stages.json").read_text())
    assert stages["mzi_mapped_at_step"] == at + 50 and "after_mapping" in stages["other_layers"]["L3"]
    assert stages["mzi_after_mapping"]["episodes"]  # the reward right after each later mapping
    model = PhotonicSNNTD3.load(run_dir / "Pendulum-v1.zip")
    cosines = {s.name: s.calibration.cosine for s in model.hardware.mapped()}
    assert cosines == {
        "L2": summary["calibration_cosine"],
        **{k: v["cosine"] for k, v in summary["other_chip_layers"].items()},
    }
    out = tmp_path / "report"
    done = run("evaluate", "--model", str(run_dir / "Pendulum-v1.zip"), "--out", str(out), "--episodes", "1",
               "--states", "50")  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["chip_mac_fraction"] == 1.0
    assert [layer["layer"] for layer in report["chip_layers"]] == ["L1", "L3"]
    assert [layer["shape"] for layer in report["chip_layers"]] == [[8, 3], [1, 8]]
    assert "## Layers on chips" in (out / "report.md").read_text()


def test_a_run_resumed_between_two_mappings_maps_the_rest_on_schedule(tmp_path):
    """A whole-actor checkpoint saved after L1's mapping (step 400) and before L2's (450): ``-i`` on it
    keeps L1 on its chips as calibrated, and maps L2 at 450 and the output layer at 500, as the first
    run would have."""
    layers = ("hardware.layers:all", "hardware.layer_stagger:50")
    first = run("train", "--env", "Pendulum-v1", "--pipeline", "hybrid", "-f", str(tmp_path / "a"), "--seed",
                "3", "--save-freq", "25", "--save-replay-buffer", *TINY[:3], *layers, *TINY[3:])  # fmt: skip
    assert first.returncode == 0, first.stderr[-3000:]
    folder = tmp_path / "a" / "photonic_snn_td3" / "Pendulum-v1_1"
    ckpt = folder / "rl_model_425_steps.zip"
    saved = PhotonicSNNTD3.load(ckpt)
    assert [saved.hardware.slot(i).mode for i in range(3)] == ["static", "phase", "phase"]  # best: aware
    done = run("train", "--env", "Pendulum-v1", "--pipeline", "hybrid", "-f", str(tmp_path / "b"), "--seed",
               "3", "-i", str(ckpt), "-n", "175", *TINY[2:3], *layers, *TINY[3:])  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "mapping L2, L3 as its schedule goes on" in done.stdout
    resumed = next((tmp_path / "b" / "photonic_snn_td3").glob("Pendulum-v1_*"))
    stages = json.loads((resumed / "hybrid_stages.json").read_text())
    assert stages["mapped_at_step"] == 400 and stages["mzi_mapped_at_step"] == 450
    assert stages["other_layers"]["L3"]["mapped_at_step"] == 500
    model = PhotonicSNNTD3.load(resumed / "Pendulum-v1.zip")
    assert model.hardware.chip_fraction() == 1.0
    np.testing.assert_array_equal(
        model.hardware.slot(0).calibration.voltages, saved.hardware.slot(0).calibration.voltages
    )


def test_the_whole_actor_trains_in_its_tiles_phases_then_maps_from_the_command_line(tmp_path):
    """hardware.hardware_aware with tile_size: every layer of ``layers: all`` trains in the phases of its
    4 x 4 tiles until the split (the pretrained zip holds them), then each is mapped onto typical tiles
    from the characterized model and comes out close to what it trained, unlike a software layer cut
    to the tiles (ceilings about 0.9 at this size)."""
    done = run("train", "--env", "Pendulum-v1", "--pipeline", "hybrid", "-f", str(tmp_path), "--seed", "3",
               *TINY[:5], "hardware.layers:all", "hardware.tile_size:4", "hardware.hardware_aware:true",
               "hardware.calibration:dict(offsets='characterize', iterations=20)",  # init from the model
               *TINY[6:])  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("hardware-aware training of") == 3  # L1, L2, L3, each with its projection
    run_dir = tmp_path / "photonic_snn_td3" / "Pendulum-v1_1"
    pretrained = PhotonicSNNTD3.load(run_dir / f"Pendulum-v1{PRETRAINED_SUFFIX}")
    assert [pretrained.hardware.slot(i).mode for i in range(3)] == ["phase"] * 3
    assert pretrained.hardware.chip_fraction() == 0.0  # trained in phases, not yet on a chip
    model = PhotonicSNNTD3.load(run_dir / "Pendulum-v1.zip")
    assert [model.hardware.slot(i).mode for i in range(3)] == ["static"] * 3
    assert all(s.calibration.cosine > 0.97 for s in model.hardware.mapped()), [
        s.calibration.cosine for s in model.hardware.mapped()
    ]


def test_evaluate_plain_saved_model(tmp_path):
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", seed=0)
    model.save(tmp_path / "plain.zip")
    done = run(
        "evaluate",
        "--model",
        str(tmp_path / "plain.zip"),
        "--episodes",
        "1",
        "--states",
        "30",
        "--hardware",
        "static",
        "--iterations",
        "10",
        "--out",
        str(tmp_path / "r"),
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "mapping it onto" in done.stdout and (tmp_path / "r" / "report.md").is_file()


def _error(module: str, *args: str) -> str:
    done = run(module, *args, timeout=120)
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, done.stderr
    return lines[0]


def test_train_errors(tmp_path):
    assert "unknown env id" in _error("train", "--env", "NoSuchEnv-v9", "-f", str(tmp_path))
    bad_yaml = tmp_path / "bad.yml"
    bad_yaml.write_text("Pendulum-v1: [unclosed\n")
    assert "malformed yaml" in _error("train", "--env", "Pendulum-v1", "--yaml-file", str(bad_yaml))
    no_default = tmp_path / "nodefault.yml"
    no_default.write_text("CartPole-v1:\n  n_timesteps: 10\n")
    assert "no 'default' entry" in _error("train", "--env", "Pendulum-v1", "--yaml-file", str(no_default))
    assert "bad override" in _error(
        "train", "--env", "Pendulum-v1", "-params", "learning_rate0.1", "-f", str(tmp_path)
    )
    assert "unsupported expression" in _error(
        "train",
        "--env",
        "Pendulum-v1",
        "-f",
        str(tmp_path),
        "-params",
        "policy_kwargs:__import__('os').getcwd()",
    )
    assert "unknown hyperparameter" in _error(
        "train", "--env", "Pendulum-v1", "-params", "lr:0.1", "-f", str(tmp_path)
    )


def test_env_missing_from_yaml_uses_default(tmp_path):
    yml = tmp_path / "h.yml"
    yml.write_text("default:\n  n_timesteps: 300\n  policy: SpikingMlpPolicy\n  learning_starts: 100\n")
    done = run(
        "train",
        "--env",
        "MountainCarContinuous-v0",
        "--yaml-file",
        str(yml),
        "-f",
        str(tmp_path),
        *QUIET,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "using its 'default' entry" in done.stdout


def test_evaluate_errors(trained, tmp_path):
    out = str(tmp_path / "o")
    assert "not found" in _error("evaluate", "--model", str(tmp_path / "none.zip"), "--out", out)
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"not a zip at all")
    assert "cannot load model" in _error("evaluate", "--model", str(corrupt), "--out", out)
    model = str(trained / "Pendulum-v1.zip")
    assert "trained on Pendulum-v1" in _error(
        "evaluate", "--model", model, "--env", "HalfCheetah-v4", "--out", out
    )
    assert "unknown env id" in _error("evaluate", "--model", model, "--env", "Nope-v0", "--out", out)


def _monitor(folder, rows):
    folder.mkdir(parents=True, exist_ok=True)
    lines = ['#{"t_start": 0, "env_id": "Pendulum-v1"}', "r,l,t", *(f"{r},{n},0.1" for r, n in rows)]
    (folder / "0.monitor.csv").write_text("\n".join(lines) + "\n")


def test_figure_curves_follow_a_resumed_run_back_to_its_checkpoint(tmp_path):
    from sb3_photonic_snn.cli.figures import moving_average

    first, second = tmp_path / "ENV_1", tmp_path / "ENV_2"
    _monitor(first, [(-5, 200), (-4, 200), (-3, 200)])  # episodes end at 200, 400, 600
    (first / "args.yml").write_text("trained_agent: ''\n")
    _monitor(second, [(-2, 200), (-1, 200)])  # resumed from the 400-step checkpoint: ends at 600, 800
    (second / "args.yml").write_text(f"trained_agent: {first / 'rl_model_400_steps.zip'}\n")
    steps, rewards = episodes(second)
    assert steps.tolist() == [200, 400, 600, 800] and rewards.tolist() == [-5, -4, -2, -1]
    assert episodes(first)[0].tolist() == [200, 400, 600]
    (first / "rl_model_400_steps.zip").touch()  # an older run's -i, relative to where its command ran
    (second / "args.yml").write_text("trained_agent: ENV_1/rl_model_400_steps.zip\n")
    assert episodes(second)[0].tolist() == [200, 400, 600, 800]  # found from the folders above the run
    # resumed from the model saved at the mapping, by a first run stopped during fine-tuning (no summary)
    (first / "hybrid_stages.json").write_text('{"mapped_at_step": 400}')
    (second / "args.yml").write_text(f"trained_agent: {first / 'ENV_pretrained.zip'}\n")
    assert episodes(second)[0].tolist() == [200, 400, 600, 800]
    # the mean of the last (up to) 2 values at each point
    assert moving_average(np.array([1.0, 3.0, 5.0, 9.0]), 2).tolist() == [1.0, 2.0, 4.0, 7.0]


def test_figure4_of_a_hybrid_run(trained, tmp_path):
    done = run("figures", "--run", str(trained), "--states", "40", "--window", "3", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr[-3000:]
    fig = json.loads((tmp_path / "fig4.json").read_text())
    summary = json.loads((trained / "summary.json").read_text())
    assert fig["mapped_at_step"] == summary["mapped_at_step"] == 400  # -n 600, the last 200 on the chip
    assert (tmp_path / fig["run"]).resolve() == trained.resolve()  # relative to fig4.json's folder
    assert summary["run_dir"] == "." and summary["model"] == "Pendulum-v1.zip"  # relative to the run folder
    assert summary["learning_curve"] == "learning_curve.png"
    monitor = np.genfromtxt(trained / "0.monitor.csv", delimiter=",", skip_header=2)
    ends = np.cumsum(monitor[:, 1])
    assert fig["episodes"] == len(monitor)
    assert fig["pretraining_last_average"] == pytest.approx(monitor[ends <= 400, 0][-3:].mean())
    assert fig["error_values"] == 40 * 1 * 8  # states x T x the 8 channels of L2
    assert fig["calibration_cosine"] == pytest.approx(summary["calibration_cosine"])
    assert (tmp_path / "fig4.png").stat().st_size > 20_000
    bad = run("figures", "--run", str(tmp_path))
    assert bad.returncode == 2 and "summary.json" in bad.stderr
