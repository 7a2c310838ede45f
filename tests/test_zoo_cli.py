"""The train command on rl_zoo3's ExperimentManager: the zoo's own yaml under both algorithms, the zoo's
keys and flags, our safe parsing against code payloads, Optuna, and enjoy's recording."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rl_zoo3
import yaml
from stable_baselines3 import TD3

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli import train

pytestmark = pytest.mark.slow  # end-to-end: deselect with -m 'not slow'

ZOO_TD3 = str(Path(rl_zoo3.__file__).parent / "hyperparams" / "td3.yml")
QUIET = ["--eval-freq", "-1", "--verbose", "0"]


def _run_dir(logs: Path, algo: str, env: str = "Pendulum-v1") -> Path:
    (run,) = (logs / algo).glob(f"{env}_*")
    return run


def test_the_zoos_td3_entry_trains_the_same_network_under_both_algos(tmp_path):
    zoo_entry = yaml.safe_load(Path(ZOO_TD3).read_text())["Pendulum-v1"]
    budget = ["-n", "300", "--seed", "1", *QUIET, "-params", "learning_starts:100"]
    assert (
        train.main(["--algo", "td3", "--env", "Pendulum-v1", "-conf", ZOO_TD3, "-f", str(tmp_path), *budget])
        == 0
    )
    ours = ["--algo", "photonic_snn_td3", "--env", "Pendulum-v1", "-conf", ZOO_TD3, "-f", str(tmp_path)]
    assert train.main([*ours, *budget, "fast:false"]) == 0  # fast:false: SB3's own train()
    sb3 = TD3.load(_run_dir(tmp_path, "td3") / "Pendulum-v1.zip")
    run = _run_dir(tmp_path, "photonic_snn_td3")
    model = PhotonicSNNTD3.load(run / "Pendulum-v1.zip")
    assert type(model.policy) is type(sb3.policy)  # MlpPolicy: SB3's TD3Policy, an ANN actor
    assert [m.out_features for m in model.actor.mu if hasattr(m, "out_features")] == [400, 300, 1]
    assert model.gamma == zoo_entry["gamma"] == 0.98 and model.buffer_size == zoo_entry["buffer_size"]
    theirs, mine = sb3.policy.state_dict(), model.policy.state_dict()
    assert max(float((theirs[k] - mine[k]).abs().max()) for k in theirs) == 0.0  # the same math, bit for bit
    config = yaml.safe_load((run / "Pendulum-v1" / "config.yml").read_text())
    assert config["policy_kwargs"] == {"net_arch": [400, 300]} and config["learning_starts"] == 100


PAYLOAD = "__import__('pathlib').Path('PWNED').touch()"


@pytest.mark.parametrize("key", ["policy_kwargs", "normalize", "monitor_kwargs", "replay_buffer_kwargs"])
def test_no_string_from_a_yaml_or_the_command_line_is_evaluated(capsys, tmp_path, monkeypatch, key):
    monkeypatch.chdir(tmp_path)
    yml = tmp_path / "h.yml"
    yml.write_text(yaml.safe_dump({"Pendulum-v1": {"n_timesteps": 100, "policy": "MlpPolicy", key: PAYLOAD}}))
    for argv in (
        ["--algo", "td3", "-conf", str(yml)],
        ["--algo", "td3", "-conf", ZOO_TD3, "-params", f"{key}:{PAYLOAD}"],
        ["--algo", "td3", "-conf", ZOO_TD3, "--env-kwargs", f"g:{PAYLOAD}"],
    ):
        assert train.main(["--env", "Pendulum-v1", "-f", str(tmp_path), *argv, *QUIET]) == 2
        assert "unsupported expression" in capsys.readouterr().err
    assert not (tmp_path / "PWNED").exists()


def test_zoo_keys_n_envs_normalize_wrapper_callback_and_schedules(tmp_path):
    params = [
        "learning_starts:50",
        "n_envs:2",
        "normalize:dict(norm_obs=True, norm_reward=False)",
        "env_wrapper:[{'gymnasium.wrappers.RescaleAction': dict(min_action=-1.0, max_action=1.0)}]",
        "callback:[{'stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes': dict(max_episodes=2)}]",
        "learning_rate:lin_1e-3",
    ]
    argv = ["--env", "Pendulum-v1", "-n", "5000", "-f", str(tmp_path), "-params", *params, *QUIET]
    assert train.main(argv) == 0
    run = _run_dir(tmp_path, "photonic_snn_td3")
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 800  # 2 envs x 2 episodes x 200 steps: the callback stopped it, not -n
    assert -200 * 16.3 < summary["software_reward"]["mean"] <= 0  # Pendulum: at most 16.27 a step
    lengths = [
        np.genfromtxt(m, delimiter=",", skip_header=2)[:, 1] for m in sorted(run.glob("*.monitor.csv"))
    ]
    assert len(lengths) == 2 and all(list(x) == [200, 200] for x in lengths)  # one monitor per env
    model = PhotonicSNNTD3.load(run / "Pendulum-v1.zip")
    assert model.action_space.high.tolist() == [1.0]  # the wrapper's rescaled actions (Pendulum's: 2)
    assert model.lr_schedule(1.0) == pytest.approx(1e-3) and model.lr_schedule(0.5) == pytest.approx(5e-4)
    assert (run / "Pendulum-v1" / "vecnormalize.pkl").is_file()


def test_zoo_frame_stack_reaches_the_spiking_actor(tmp_path):
    argv = ["--env", "Pendulum-v1", "-n", "300", "-f", str(tmp_path), *QUIET]
    assert train.main([*argv, "-params", "learning_starts:100", "frame_stack:2"]) == 0
    model = PhotonicSNNTD3.load(_run_dir(tmp_path, "photonic_snn_td3") / "Pendulum-v1.zip")
    assert model.observation_space.shape == (6,)  # two stacked 3-d observations
    assert model.policy.actor.linears[0].in_features == 6


def test_zoo_flags_refuse_a_hybrid_run_without_our_algorithm(capsys, tmp_path):
    argv = ["--algo", "td3", "--env", "Pendulum-v1", "--pipeline", "hybrid", "-f", str(tmp_path), *QUIET]
    assert train.main(argv) == 2
    assert "--pipeline hybrid needs --algo photonic_snn_td3" in capsys.readouterr().err
    hw = ["--algo", "td3", "--env", "Pendulum-v1", "-conf", ZOO_TD3, "-params", "hardware.mode:live"]
    assert train.main([*hw, "-f", str(tmp_path), *QUIET]) == 2
    assert "the 'hardware' block is for --algo photonic_snn_td3" in capsys.readouterr().err
    stacked = [
        "--env",
        "Pendulum-v1",
        "--pipeline",
        "hybrid",
        "-params",
        "frame_stack:2",
        "-f",
        str(tmp_path),
    ]
    assert train.main([*stacked, *QUIET]) == 2
    assert "['frame_stack'] cannot be used with --pipeline hybrid" in capsys.readouterr().err
    assert not (tmp_path / "photonic_snn_td3").exists()  # refused before any run folder


def test_a_two_trial_optuna_study_samples_the_spiking_and_chip_settings(tmp_path):
    import optuna

    storage = f"sqlite:///{tmp_path / 'study.db'}"
    argv = ["--env", "Pendulum-v1", "-optimize", "--n-trials", "2", "-n", "400", "--sampler", "random"]
    argv += ["--pruner", "none", "--storage", storage, "--study-name", "s", "-f", str(tmp_path)]
    argv += ["--no-optim-plots", "-params", "learning_starts:100", "--eval-episodes", "1", "--verbose", "0"]
    assert train.main(argv) == 0
    study = optuna.load_study(study_name="s", storage=storage)
    trials = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(trials) == 2 and all(-2000 < t.value < 0 for t in trials)  # Pendulum's returns
    spiking = {"time_steps", "tau_mem", "v_threshold", "surrogate", "hardware_aware"}
    assert all(spiking <= set(t.params) for t in trials)
    from sb3_photonic_snn.cli.optimize import convert_photonic_params

    entry = convert_photonic_params(trials[0].params)
    assert entry["policy_kwargs"]["time_steps"] == trials[0].params["time_steps"]
    assert entry["batch_size"] == 2 ** trials[0].params["batch_size_pow"]
    assert entry["gamma"] == pytest.approx(1 - trials[0].params["one_minus_gamma"])
    algo = tmp_path / "photonic_snn_td3"  # the zoo's report; no run folder holding only a monitor file
    assert sorted(p.suffix for p in algo.iterdir()) == [".csv", ".pkl"]


def _cheetah_pixels(frame: np.ndarray) -> int:
    """Pixels of the cheetah's tan body (red well above blue); the floor is grey-green and black."""
    rgb = frame.astype(int)
    return int(((rgb[..., 0] - rgb[..., 2] > 60) & (rgb[..., 0] > 120)).sum())


def test_enjoy_records_two_seconds_that_follow_the_running_cheetah(tmp_path):
    agent = Path(__file__).parents[1] / "zoo/photonic_snn_td3/HalfCheetah-v4_paper/seed_0/HalfCheetah-v4.zip"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    argv = ["--env", "HalfCheetah-v4", "--model", str(agent), "--record", str(tmp_path / "v")]
    done = subprocess.run(
        [sys.executable, "-m", "sb3_photonic_snn.enjoy", *argv, "--video-length", "40"],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    (video,) = (tmp_path / "v").glob("*.mp4")
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(video))
    size = next(reader)["size"]  # the first item is metadata
    frames = [np.frombuffer(f, np.uint8).reshape(size[1], size[0], 3) for f in reader]
    assert len(frames) >= 40  # 40 steps at HalfCheetah's 20 frames per second: two seconds
    # The agent runs about 4 m/s: gymnasium's fixed free camera loses it after about 1.5 s (0 such
    # pixels from frame 40 on, measured); the model's tracking camera keeps it in the picture.
    assert _cheetah_pixels(frames[0]) > 1000
    assert _cheetah_pixels(frames[-1]) > 1000


def test_enjoy_keeps_a_named_camera_and_the_runs_env_kwargs(tmp_path):
    from sb3_photonic_snn.cli.enjoy import env_kwargs, parse_args

    run = tmp_path / "run"
    (run / "Pendulum-v1").mkdir(parents=True)
    (run / "Pendulum-v1" / "args.yml").write_text(yaml.safe_dump({"env_kwargs": {"g": 9.0}}))
    args = parse_args(["--env", "Pendulum-v1", "--no-render", "--env-kwargs", "g:5.0"])
    assert env_kwargs(args, run) == {"g": 5.0}
    args = parse_args(["--env", "Pendulum-v1", "--record", str(tmp_path)])
    assert env_kwargs(args, run) == {"g": 9.0, "render_mode": "rgb_array"}  # no MuJoCo model, no camera
    args = parse_args(["--env", "HalfCheetah-v4", "--record", str(tmp_path)])
    assert env_kwargs(args, run / "none")["camera_name"] == "track"
    args = parse_args(["--env", "HalfCheetah-v4", "--record", str(tmp_path), "--env-kwargs", "camera_id:-1"])
    assert env_kwargs(args, run / "none") == {"camera_id": -1, "render_mode": "rgb_array"}


def test_enjoy_finds_the_model_the_zoo_flags_name(tmp_path):
    from sb3_photonic_snn.cli.config import ConfigError
    from sb3_photonic_snn.cli.enjoy import find_model, parse_args

    for k in (1, 2):
        run = tmp_path / "photonic_snn_td3" / f"Pendulum-v1_{k}"
        run.mkdir(parents=True)
        for name in ("Pendulum-v1.zip", "best_model.zip", "rl_model_500_steps.zip"):
            (run / name).write_bytes(b"")
    base = ["--env", "Pendulum-v1", "-f", str(tmp_path)]
    found = {
        find_model(parse_args(base)).relative_to(tmp_path).as_posix(),  # the latest run
        find_model(parse_args([*base, "--exp-id", "1", "--load-best"])).relative_to(tmp_path).as_posix(),
        find_model(parse_args([*base, "--load-checkpoint", "500"])).name,
    }
    assert found == {"photonic_snn_td3/Pendulum-v1_2/Pendulum-v1.zip",
                     "photonic_snn_td3/Pendulum-v1_1/best_model.zip", "rl_model_500_steps.zip"}  # fmt: skip
    with pytest.raises(ConfigError, match="model not found"):
        find_model(parse_args([*base, "--load-checkpoint", "7"]))
    with pytest.raises(ConfigError, match="no run folder"):
        find_model(parse_args([*base, "--exp-id", "9"]))
