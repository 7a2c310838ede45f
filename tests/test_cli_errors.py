"""The command line's promise for everything a user can get wrong: one line ``error: ...`` on stderr,
exit code 2, before any work is spent where the mistake can be seen up front, and nothing lost where it
cannot.  In-process (``main(argv)``), so each case costs milliseconds, not an interpreter start."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from zips import rewrite

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.cli import calibrate, evaluate, train

QUIET = ["--eval-freq", "-1", "--verbose", "0"]
ZOO_MODEL = Path(__file__).resolve().parents[1] / "zoo/photonic_snn_td3/Pendulum-v1_hybrid/Pendulum-v1.zip"


def _error(capsys, main, argv: list[str]) -> str:
    assert main(argv) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, lines
    return lines[0]


@pytest.mark.parametrize(
    "override, message",
    [
        (
            "learning_rate:abc",
            "learning_rate must be a finite number > 0 or a schedule lin_<value>, got 'abc'",
        ),
        (
            "learning_rate:1e999",
            "learning_rate must be a finite number > 0 or a schedule lin_<value>, got inf",
        ),
        ("gamma:abc", "gamma must be a number in (0, 1], got 'abc'"),
        ("batch_size:0", "batch_size must be a whole number >= 1, got 0"),
        ("buffer_size:-5", "buffer_size must be a whole number >= 1, got -5"),
        ("buffer_size:0", "buffer_size must be a whole number >= 1, got 0"),
        ("train_freq:[1, 'hour']", "train_freq must be"),
        ("hardware.calibration:dict(bogus=1)", "unknown calibration setting(s) ['bogus']"),
        ("hardware.calibration:dict(iteration=5)", "unknown calibration setting(s) ['iteration']"),
        ("hardware.calibration:dict(iterations=0)", "iterations must be an int >= 1, got 0"),
        (
            "hardware.calibration:dict(init='model', offsets='table')",
            "offsets must be an array or 'characterize'",
        ),
        ("hardware.mode:lve", "hardware.mode must be 'static' or 'live', got 'lve'"),
        ("hardware.topology:mesh", "hardware.topology must be one of"),
        ("hardware.mapping:fast", "hardware.mapping must be one of ['best', 'paper']"),
        ("hardware.margin:-1", "hardware.margin must be a finite number >= 0, got -1"),
        ("hardware:dict(mode='live', margin=2)", "hardware.margin works in static fine-tuning"),
        ("hardware.tile_size:0", "hardware.tile_size must be a whole number >= 1"),
        ("hardware:dict(tile_size=4, reprogram=True, mode='live')", "runs in static mode only"),
        ("hardware:dict(tile_size=4, backend='a:b')", "does not go with hardware.backend"),
        ("hardware.backend:nocolon", "hardware.backend must be a driver's import path 'module:factory'"),
        ("hardware.layers:L1", "hardware.layers must be 'mzi' (the MZI layer only), 'all', or a list"),
        ("hardware:dict(layers='all', backend='a:b')", "hardware.layers puts more layers on simulated chips"),
        ("hardware.layers:[7]", "hardware.layers: layer 7 is not a layer of this actor"),
        ("hardware:dict(layers='all', layer_stagger=600, finetune_steps=1000)", "past the 1000 steps"),
    ],
)
def test_bad_settings_fail_before_any_run_folder(capsys, tmp_path, override, message):
    argv = ["--env", "Pendulum-v1", "--pipeline", "hybrid", "-f", str(tmp_path), "-params", override, *QUIET]
    line = _error(capsys, train.main, argv)
    assert message in line, line
    assert not (tmp_path / "photonic_snn_td3").exists() or not any((tmp_path / "photonic_snn_td3").iterdir())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ("dict(tau_mem=1e999)", "tau_mem must be finite"),
        ("dict(v_threshold=1e999)", "v_threshold must be finite"),
        ("dict(v_reset='x')", "v_reset must be a finite number"),
        ("dict(net_arch=dict(pi=[0, 0], qf=[8]))", "net_arch must list layer sizes >= 1"),
        ("dict(bogus=1)", "bad policy_kwargs"),
    ],
)
def test_bad_policy_settings_fail_before_training(capsys, tmp_path, kwargs, message):
    argv = ["--env", "Pendulum-v1", "-n", "100000", "-f", str(tmp_path), "-params", f"policy_kwargs:{kwargs}"]
    line = _error(capsys, train.main, [*argv, *QUIET])
    assert message in line, line
    (run,) = (tmp_path / "photonic_snn_td3").iterdir()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "failed" and message.split()[0] in summary["error"]
    assert not (run / "Pendulum-v1.zip").exists()  # it failed before the first step


def test_a_failed_mapping_keeps_the_pretrained_model(capsys, tmp_path):
    argv = ["--env", "Pendulum-v1", "--pipeline", "hybrid", "-n", "200", "-f", str(tmp_path), *QUIET]
    calibration = "hardware.calibration:dict(iterations=2, min_cosine=0.9999)"
    params = [
        "-params",
        "learning_starts:100",
        "hardware.mapping:paper",
        calibration,
        "hardware.finetune_steps:50",
    ]
    line = _error(capsys, train.main, [*argv, *params])
    assert "the calibration reached cosine" in line and "not above the required 0.9999" in line
    run = tmp_path / "photonic_snn_td3" / "Pendulum-v1_1"
    pretrained = PhotonicSNNTD3.load(run / "Pendulum-v1_pretrained.zip")
    assert pretrained.num_timesteps == 150 and pretrained.hardware_mode is None
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "failed" and "Pendulum-v1_pretrained.zip" in summary["files"]


def test_run_folders_are_taken_one_at_a_time(tmp_path, monkeypatch):
    base = tmp_path / "photonic_snn_td3"
    (base / "Pendulum-v1_1").mkdir(parents=True)
    (base / "Pendulum-v1_2").mkdir()
    monkeypatch.setattr(Path, "iterdir", lambda self: iter([]))  # a listing taken before the others started
    assert train.next_run_dir(str(tmp_path), "photonic_snn_td3", "Pendulum-v1") == base / "Pendulum-v1_3"


def test_resume_loads_only_the_checkpoints_own_buffer(capsys, tmp_path):
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, seed=0)
    model.learn(120)
    model.save(tmp_path / "rl_model_500_steps.zip")
    model.learn(30, reset_num_timesteps=False)
    model.save_replay_buffer(tmp_path / "rl_model_replay_buffer_1500_steps.pkl")  # another checkpoint's
    (tmp_path / "stray_replay_buffer.pkl").write_bytes(b"not a pickle")
    argv = [
        "--env",
        "Pendulum-v1",
        "-i",
        str(tmp_path / "rl_model_500_steps.zip"),
        "-n",
        "10",
        "-f",
        str(tmp_path),
    ]
    assert train.main([*argv, *QUIET]) == 0
    assert "empty replay buffer (rl_model_replay_buffer_500_steps.pkl not found)" in capsys.readouterr().out
    own = tmp_path / "rl_model_replay_buffer_500_steps.pkl"
    own.write_bytes(b"\x80\x04\x95 truncated")
    assert "cannot read the replay buffer" in _error(capsys, train.main, [*argv, *QUIET])
    assert "trained agent not found" in _error(
        capsys, train.main, ["--env", "Pendulum-v1", "-i", "no.zip", *QUIET]
    )


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


BROKEN = {  # file name: (entry dropped or replaced, its new bytes, what the message must say)
    "nodata.zip": ("data", None, "not a readable model zip"),
    "pth.zip": ("policy.pth", b"garbage" * 9, "not a readable model zip (UnpicklingError"),
    "state.zip": (
        "hardware/state.json",
        b"[1, 2, 3]",
        "'hardware/state.json' is corrupt: expected a JSON object",
    ),
    "eq.zip": (
        "hardware/equivalent.npy",
        np.zeros((3, 3)),
        "'hardware/equivalent.npy' has shape (3, 3), but the model's MZI layer is (16, 16) (out, in)",
    ),
    "nan.zip": ("hardware/equivalent.npy", np.full((16, 16), np.nan), "must hold finite real numbers"),
    "v.zip": ("hardware/voltages.npy", np.full(152, 1e9), "'hardware/voltages.npy' does not fit the chip"),
}


def test_broken_model_files_are_named(capsys, tmp_path):
    data = ZOO_MODEL.read_bytes()
    (tmp_path / "truncated.zip").write_bytes(data[: len(data) // 2])
    cases = {"truncated.zip": "not a readable model zip"}
    for name, (entry, value, message) in BROKEN.items():
        new = value if value is None or isinstance(value, bytes) else _npy(value)
        rewrite(
            ZOO_MODEL, tmp_path / name, **({"drop": (entry,)} if new is None else {"replace": {entry: new}})
        )
        cases[name] = message
    for name, message in cases.items():
        # SB3's pickled 'data' entry is read only by its own loader: that case needs --trust-pickle
        trust = ["--trust-pickle"] if name == "nodata.zip" else []
        argv = ["--model", str(tmp_path / name), "--out", str(tmp_path / "r"), *trust]
        line = _error(capsys, evaluate.main, argv)
        assert message in line and name in line, (name, line)


def test_outputs_that_cannot_be_written_fail_first(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    weights = tmp_path / "w.npy"
    np.save(weights, np.eye(4))
    out = str(blocker / "below")
    assert "cannot write to" in _error(capsys, calibrate.main, ["--weights", str(weights), "--out", out])
    assert "cannot write to" in _error(capsys, evaluate.main, ["--model", str(ZOO_MODEL), "--out", out])
    assert "cannot create the log folder" in _error(capsys, train.main, ["--env", "Pendulum-v1", "-f", out])


def test_calibrate_refuses_complex_and_npz_weights(capsys, tmp_path):
    np.save(tmp_path / "c.npy", np.eye(4) * (1 + 1j))
    np.savez(tmp_path / "w.npz", w=np.eye(4))
    out = ["--out", str(tmp_path / "o")]
    assert "complex" in _error(capsys, calibrate.main, ["--weights", str(tmp_path / "c.npy"), *out])
    assert ".npz archive" in _error(capsys, calibrate.main, ["--weights", str(tmp_path / "w.npz"), *out])


def test_an_atomic_save_leaves_no_broken_zip(tmp_path, monkeypatch):
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", seed=0)
    model.save(tmp_path / "m.zip")
    before = (tmp_path / "m.zip").read_bytes()
    from sb3_photonic_snn import persistence

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(persistence, "hardware_state", full_disk)  # fails after SB3 wrote its part
    with pytest.raises(OSError, match="No space left"):
        model.save(tmp_path / "m.zip")
    assert (tmp_path / "m.zip").read_bytes() == before and list(tmp_path.iterdir()) == [tmp_path / "m.zip"]


def test_overrides_read_yaml_booleans_and_null():
    from sb3_photonic_snn.cli.config import apply_overrides, parse_value

    assert [parse_value(w) for w in ("true", "False", "null", "ideal")] == [True, False, None, "ideal"]
    entry = apply_overrides({"hardware": {}}, ["hardware.read_noise:false", "hardware.hardware_aware:true"])
    assert entry["hardware"] == {"read_noise": False, "hardware_aware": True}


def test_command_txt_records_the_given_arguments_not_the_callers():
    from sb3_photonic_snn.cli.train import parse_args

    argv = ["--env", "Pendulum-v1", "-params", "hardware.calibration:dict(iterations=5)"]
    assert parse_args(argv).command_line == argv  # an in-process call (a benchmark) records its own


def test_evaluate_loads_without_pickle_unless_trusted(capsys, tmp_path):
    """A zip without its JSON description (as from before safe loading) is refused by default, with the
    flag to name; ``--trust-pickle`` loads it with SB3's loader."""
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", seed=0)
    model.save(tmp_path / "full.zip")
    stripped = rewrite(tmp_path / "full.zip", tmp_path / "old.zip", drop=("sb3_photonic_snn/model.json",))
    argv = ["--model", str(stripped), "--episodes", "1", "--states", "10", "--hardware", "static"]
    line = _error(capsys, evaluate.main, [*argv, "--iterations", "5", "--out", str(tmp_path / "r")])
    assert "cannot be loaded without pickle" in line and "--trust-pickle" in line
    assert not (tmp_path / "r").exists()  # a failed load leaves no report folder
    assert evaluate.main([*argv, "--iterations", "5", "--trust-pickle", "--out", str(tmp_path / "r")]) == 0


def test_params_and_env_kwargs_name_a_malformed_item():
    """``-params``/``--env-kwargs`` items are ``key:value``: an item without its colon or its key is
    refused with the flag named; none given is None (the flag left out), an empty list no settings."""
    from sb3_photonic_snn.cli.config import ConfigError, apply_overrides, parse_kwargs

    assert parse_kwargs(None, "--env-kwargs") is None and parse_kwargs([], "--env-kwargs") == {}
    for item in ("g9.81", ":9.81"):
        with pytest.raises(ConfigError, match=rf"--env-kwargs: expected key:value, got '{item}'"):
            parse_kwargs([item], "--env-kwargs")
        with pytest.raises(ConfigError, match=rf"bad override '{item}'"):
            apply_overrides({}, [item])


def test_overrides_reach_into_the_hardware_and_policy_blocks_only():
    from sb3_photonic_snn.cli.config import ConfigError, apply_overrides

    entry = {"gamma": 0.9, "hardware": {"mode": "static", "chip_seed": 1}, "policy_kwargs": {"time_steps": 1}}
    new = apply_overrides(
        entry, ["hardware.mode:live", "policy_kwargs.time_steps:4", "gamma:0.95", "callback:"]
    )
    assert new == {
        "gamma": 0.95,
        "hardware": {"mode": "live", "chip_seed": 1},
        "policy_kwargs": {"time_steps": 4},
        "callback": "",  # an empty value stays empty, not a parse error
    }
    assert entry["hardware"]["mode"] == "static" and entry["policy_kwargs"]["time_steps"] == 1  # a copy
    # an absent or empty block is made; a whole block replaces the entry's
    assert apply_overrides({"hardware": None}, ["hardware.mode:live"])["hardware"] == {"mode": "live"}
    assert apply_overrides({}, ["policy_kwargs.time_steps:2"])["policy_kwargs"] == {"time_steps": 2}
    assert apply_overrides(entry, ["hardware:dict(mode='live')"])["hardware"] == {"mode": "live"}
    # the dict keys take a dict(...) string (normalize a bool as well), and nothing else
    both = apply_overrides({}, ["policy_kwargs:dict(time_steps=4)", "normalize:true", "env_kwargs:None"])
    assert both == {"policy_kwargs": {"time_steps": 4}, "normalize": True, "env_kwargs": None}
    with pytest.raises(ConfigError, match="policy_kwargs must be a mapping or a dict"):
        apply_overrides({}, ["policy_kwargs:3"])
    # other dotted keys are no blocks: an unknown key, as is an unknown hardware setting
    with pytest.raises(
        ConfigError, match=r"unknown hyperparameter\(s\) \['env_kwargs\.g'\] in the overrides"
    ):
        apply_overrides({}, ["env_kwargs.g:9.81"])
    with pytest.raises(ConfigError, match=r"unknown hardware setting\(s\) \['bogus'\] in the overrides"):
        apply_overrides({}, ["hardware.bogus:1"])
