"""Small contracts of each module, each against a value worked out by hand or a formula (the holes that
``tools/mutate.py`` found: a test per plausible one-line bug that nothing else caught)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from fakes import NoisyBackend, OneKnobBackend, RaisedFloorChip, RecordingBackend, RecordingChip
from torch import nn

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.calibration import CalibrationResult, spgd_calibrate
from sb3_photonic_snn.calibration.meter import PERIOD, Coordinates, Meter
from sb3_photonic_snn.calibration.settings import CalibrationSettings
from sb3_photonic_snn.callbacks import MZIMappingCallback, RecalibrationCallback
from sb3_photonic_snn.cli.checks import check_entry
from sb3_photonic_snn.cli.config import (
    DEFAULT_YAML,
    ConfigError,
    load_hyperparams,
    parse_dict_string,
    parse_kwargs,
    parse_value,
    read_yaml,
)
from sb3_photonic_snn.evaluation import collect_states, layer_output_error
from sb3_photonic_snn.mzi_layers import LiveMZILayer, PhaseMZILayer, StaticMZILayer
from sb3_photonic_snn.photonics import ChipConfig, SimulatedChip, Topology, cosine_similarity

SMALL = dict(net_arch=dict(pi=[8, 8], qf=[16, 16]))


def _result(cosine: float, equivalent: np.ndarray) -> CalibrationResult:
    return CalibrationResult(
        np.zeros(3), equivalent, 1.0, cosine, [cosine], [0.0], [3], 3, 0.0, 0, {"backend": "x"}
    )


# --- calibration -------------------------------------------------------------------------------------


def test_read_noise_is_measured_per_output():
    y, spread = Meter(NoisyBackend()).repeated(np.ones(3), reads=400)
    np.testing.assert_allclose(y, np.eye(3), atol=0.1)
    assert spread == pytest.approx([0.01, 0.1, 0.5], rel=0.1)  # std / sqrt(2 * 1200) ~ 2 %


def test_range_scaled_coordinates_start_at_the_lower_bound():
    coords = Coordinates(NoisyBackend(), None, 0.05)  # no phase law: [1, 6] V scaled to [0, 4 pi)
    np.testing.assert_allclose(coords.voltages(np.array([0.0, PERIOD / 2, PERIOD])), [1.0, 3.5, 6.0])
    np.testing.assert_allclose(coords.from_voltages(np.array([1.0, 3.5, 6.0])), [0.0, PERIOD / 2, PERIOD])
    # no period to fold by: points past an end are clipped to within the margin of it
    inside = coords.keep_inside(np.array([-1.0, 3.0, PERIOD + 1.0]), 0.1)
    np.testing.assert_allclose(inside, [0.1, 3.0, PERIOD - 0.1])


def test_a_perturbation_must_fit_inside_each_phase_range_from_its_lower_end():
    chip = RaisedFloorChip("paper", 3, "ideal")
    lo, hi = (chip.phase_law.phase(b) for b in chip.voltage_bounds)
    span = float(np.min(hi - lo))  # phase(V_max) - pi: the range's width, not where it lies
    assert Coordinates(chip, chip.phase_law, 0.49 * span).lo == pytest.approx(np.full(chip.n_controls, np.pi))
    with pytest.raises(ValueError, match=r"perturbation delta=.* does not fit inside the control range"):
        Coordinates(chip, chip.phase_law, 0.5 * span)


def test_a_plateau_compares_the_last_window_with_the_one_before_once_both_are_full():
    from sb3_photonic_snn.calibration.settings import plateaued

    assert plateaued([0.5, 0.5], 1, 1e-4)  # two full windows of 1, no rise: a plateau
    assert not plateaued([0.5], 1, 1e-4)  # one window: too early to tell
    assert not plateaued([0.5, 0.5], None, 1e-4)  # no window: never
    # means over windows of 2: (0.1 + 0.3) / 2 = 0.2 before, (0.3 + 0.5) / 2 = 0.4 last: a rise of 0.2
    assert not plateaued([0.9, 0.1, 0.3, 0.3, 0.5], 2, 0.19)
    assert plateaued([0.9, 0.1, 0.3, 0.3, 0.5], 2, 0.21)


def test_nmse_objective_keeps_the_sign_of_the_cosine():
    nmse = CalibrationSettings(objective="nmse")
    assert nmse.loss(0.5) == pytest.approx(0.75) and nmse.loss(-0.5) == pytest.approx(1.25)
    assert CalibrationSettings().loss(-0.5) == pytest.approx(1.5)


def test_characterize_needs_a_model_start():
    backend = SimulatedChip("paper", 3, "ideal")
    with pytest.raises(ValueError, match="init='model'"):
        spgd_calibrate(backend, np.eye(3), init=np.full(backend.n_controls, 1.0), offsets="characterize")


def test_a_result_must_beat_min_cosine_and_may_have_zeros():
    assert "not above" in _result(0.9, np.eye(3)).problem(0.9)  # equal is not above
    assert _result(0.9001, np.eye(3)).problem(0.9) is None
    assert _result(0.9, np.diag([1.0, 2.0, 0.0])).problem() is None  # some zeros: a matrix all the same
    assert _result(0.9, np.zeros((3, 3))).problem() == (
        "the calibration measured an all-zero matrix (is the chip's light on?)"
    )
    non_finite = "the calibration produced a non-finite matrix"
    assert _result(0.9, np.diag([1.0, np.nan, 1.0])).problem() == non_finite
    assert _result(np.nan, np.eye(3)).problem() == non_finite
    failed = _result(0.99, np.eye(3))
    failed.error = "driver lost the chip"
    assert failed.problem(0.5) == "the calibration failed: driver lost the chip"  # first: why it failed


# --- layers --------------------------------------------------------------------------------------------


def test_live_layer_gradient_is_that_of_the_equivalent():
    eq = np.array([[1.0, 2.0], [-1.0, 0.5]])
    layer = LiveMZILayer(SimulatedChip("paper", 2, "ideal"), 1.0, eq, np.zeros(2))
    x = th.tensor([[1.0, 0.0], [0.0, 1.0]], requires_grad=True)
    layer(x).sum().backward()  # d(sum)/dx = 1^T W_eq for every row (straight-through)
    np.testing.assert_allclose(x.grad.numpy(), np.tile(eq.sum(0), (2, 1)), rtol=1e-6)


def test_phase_layer_from_a_weight_is_that_weight():
    w = np.random.default_rng(1).normal(size=(4, 4))
    layer = PhaseMZILayer.from_weight(Topology.build("svd", 4), w, np.zeros(4))
    np.testing.assert_allclose(layer.weight().detach().numpy(), w, atol=1e-5)  # svd is exact


# --- policy --------------------------------------------------------------------------------------------


def test_population_encoder_takes_its_range_and_the_layer_shape_is_out_by_in():
    kw = dict(net_arch=dict(pi=[16, 8], qf=[16]), encoding="population", pop_size=5, pop_range=2.0)
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=kw, seed=0)
    actor = model.policy.actor
    np.testing.assert_allclose(actor.encoder.centres[0].numpy(), [-2, -1, 0, 1, 2])
    assert actor.encoder.sigma == pytest.approx(2 * 2.0 / 4)
    assert actor.mzi_shape == (8, 16)  # (out, in) of the 16 -> 8 hidden-to-hidden layer


# --- callbacks -------------------------------------------------------------------------------------------


def test_at_step_counts_from_the_start_of_each_learn():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL, seed=0, learning_starts=50)
    model.learn(120)
    mapping = MZIMappingCallback(SimulatedChip("paper", 8, "ideal"), at_step=40, iterations=2)
    model.learn(60, callback=mapping, reset_num_timesteps=False)
    assert mapping.fired_at == 160


def test_recalibration_reads_the_matrix_out_by_in():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL, seed=0, learning_starts=50)
    chip = SimulatedChip("paper", 8, "ideal")
    model.map_to_chip(chip, install="static", iterations=30, init="model")
    check = RecalibrationCallback(every=10, threshold=-1.0)  # never recalibrates: only measures
    model.learn(20, callback=check, reset_num_timesteps=False)
    chip.set_voltages(model.calibration.voltages)
    expected = cosine_similarity(chip.measure(np.eye(8)).T, model.mzi_target_weight())
    assert check.last_cosine == pytest.approx(expected, abs=1e-9) and check.recalibrations == 0
    assert not np.allclose(model.mzi_target_weight(), model.mzi_target_weight().T)  # the check can tell


# --- evaluation -----------------------------------------------------------------------------------------


def test_layer_error_is_normalized_per_channel():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL, seed=0)
    states = np.random.default_rng(0).uniform(-1, 1, (50, 3)).astype(np.float32)
    with th.no_grad():  # channel 1 of the software layer is constant (its bias): a span of 0
        model.policy.actor.mzi_layer.weight[1].zero_()
    weight, bias = (t.detach().double().numpy() for t in model.spiking_policy.mzi_layer_weight())
    shift = np.zeros_like(weight)
    shift[0, :] = 0.3  # channel 0 off by 0.3 per active input spike, the rest exact
    shift[1, :] = 0.2  # the constant channel: its error stays in the layer's units (span taken as 1)
    model.install_hardware(StaticMZILayer(weight + shift, bias))
    x = model.mzi_layer_inputs(states).astype(np.float64)
    y_sw = x @ weight.T + bias
    assert np.ptp(y_sw[:, 1]) == 0 and np.ptp(y_sw[:, 0]) > 0 and (x @ shift.T)[:, 1].any()
    expected = (x @ shift.T) / np.where(np.ptp(y_sw, 0) > 0, np.ptp(y_sw, 0), 1.0)
    error = layer_output_error(model, states)
    np.testing.assert_allclose(error["errors"], expected, atol=1e-5)
    assert len(error["per_channel_mean"]) == len(error["per_channel_std"]) == weight.shape[0] != len(states)
    np.testing.assert_allclose(error["per_channel_mean"], expected.mean(0), atol=1e-5)
    np.testing.assert_allclose(error["per_channel_std"], expected.std(0), atol=1e-5)
    assert error["mean"] == pytest.approx(expected.mean(), abs=1e-5)
    assert error["std"] == pytest.approx(expected.std(), abs=1e-5)


def test_deployed_states_follow_the_installed_chip():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL, seed=0)
    n = model.policy.actor.mzi_shape[0]
    model.install_hardware(StaticMZILayer(np.zeros((n, n)), np.full(n, 5.0)))  # every LIF2 spikes
    env, expected = gym.make("Pendulum-v1"), []
    obs, _ = env.reset(seed=3)
    for _ in range(30):  # a rollout written out with the installed layer
        expected.append(obs)
        obs, *_ = env.step(model.predict(obs, deterministic=True)[0])
    deployed = collect_states(model, "Pendulum-v1", 30, seed=3, deployed=True)
    np.testing.assert_allclose(deployed, np.asarray(expected, dtype=np.float32))
    assert not np.allclose(collect_states(model, "Pendulum-v1", 30, seed=3), deployed)


# --- the command line's config ---------------------------------------------------------------------------


def test_config_defaults_and_domains():
    assert parse_value("-3") == -3 and parse_value("-2.5e-3") == -2.5e-3
    for bad in ({"gamma": 0}, {"gamma": 1.5}, {"learning_rate": math.inf}, {"learning_rate": -1e-3}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            check_entry(bad, "test")
    check_entry({"gamma": 1.0, "learning_rate": 1e-3}, "test")  # the ends that are allowed


def test_the_yaml_reader_keeps_each_entry_and_names_each_problem(tmp_path):
    raw = yaml.safe_load(DEFAULT_YAML.read_text())["HalfCheetah-v4:best"]  # the file itself, no parser
    entry, note = load_hyperparams("HalfCheetah-v4", preset="best")
    assert entry["policy_kwargs"] == raw["policy_kwargs"] and "HalfCheetah-v4:best" in note
    assert parse_kwargs(["a:3", "b:dict(c=1.5, d=nn.Tanh)"], "--env-kwargs") == {
        "a": 3,
        "b": {"c": 1.5, "d": nn.Tanh},
    }
    with pytest.raises(ConfigError, match=r"unsupported expression 'os\.system'"):
        parse_value("dict(f=os.system)")
    with pytest.raises(ConfigError) as caught:
        load_hyperparams("HalfCheetah-v4", preset="fastest")
    assert "no preset 'fastest'" in str(caught.value) and "'best'" in str(caught.value)  # the known ones
    only_default = tmp_path / "d.yml"
    only_default.write_text("default:\n  learning_starts: 5\n")
    entry, note = load_hyperparams("Hopper-v4", only_default)
    assert entry["learning_starts"] == 5 and "'default' entry" in note
    listed = tmp_path / "l.yml"
    listed.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping of env ids"):
        load_hyperparams("Hopper-v4", listed)
    # a brace dict (as -params "policy_kwargs.net_arch:{...}" gives) and its errors, which quote the text
    assert parse_value("{'pi': [64, 64], 'qf': (8,)}") == {"pi": [64, 64], "qf": (8,)}
    with pytest.raises(ConfigError, match=r"unsupported expression 'f\(\)' in \"\{'pi': f\(\)\}\""):
        parse_value("{'pi': f()}")
    # normalize (VecNormalize) may be a bool, other dict keys may not
    assert parse_dict_string("normalize", True) is True and parse_dict_string("normalize", "False") is False
    with pytest.raises(ConfigError, match="policy_kwargs must be a mapping or a dict"):
        parse_dict_string("policy_kwargs", True)
    with pytest.raises(ConfigError, match=r"hyperparameters file not found: .*absent\.yml"):
        read_yaml(tmp_path / "absent.yml", "hyperparameters file")


def test_check_entry_accepts_what_the_pipeline_runs_and_names_what_it_refuses():
    three = {"net_arch": {"pi": [16, 16, 16], "qf": [64, 64]}}  # four affine layers: 0 .. 3
    for fine in (
        {"hardware": {"margin": 0.1, "mode": "static"}},  # the threshold margin in static fine-tuning
        {"hardware": {"margin": 0.1}},  # the same: static is the default mode
        {"train_freq": [1, "episode"]},  # SB3's (frequency, unit) forms
        {"train_freq": [2, "step"]},
        {"hardware": {"backend": "grpc://host:1"}},  # a lab's chip for the MZI layer alone
        {"hardware": {"live_reads": 4}},  # the live chip averages 4 readouts per forward
        {"policy_kwargs": three, "hardware": {"layers": [3, -4]}},  # the output layer and L1 of this actor
        # only the MZI layer on a chip: nothing is mapped after it, so no stagger can run past fine-tuning
        {"hardware": {"layers": [1], "layer_stagger": 5000, "finetune_steps": 1000}},
    ):
        check_entry(fine, "test")
    for bad, message in (
        ({"batch_size": 2.5}, "batch_size must be a whole number >= 1, got 2.5"),
        ({"train_freq": [1, "hour"]}, "train_freq must be"),
        ({"hardware": {"live_reads": 0}}, "hardware.live_reads must be a whole number >= 1"),
        ({"policy_kwargs": three, "hardware": {"layers": [4]}}, "layer 4 is not a layer of this actor"),
        ({"fast": False, "hardware": {"margin": 0.1}}, "got mode 'static', fast False"),
        ({"hardware": {"margin": 0.1, "mode": "live"}}, "got mode 'live', fast True"),
        ({"hardware": {"layers": [0], "layer_stagger": 1000, "finetune_steps": 1000}}, "past the 1000"),
        ({"policy_kwargs": 3}, "policy_kwargs must be a mapping"),  # the key the entry holds, as written
    ):
        with pytest.raises(ConfigError) as caught:
            check_entry(bad, "test")
        assert message in str(caught.value)


def _refusal(entry: dict) -> str | None:
    """``check_entry``'s message for ``entry``, None when it accepts it."""
    try:
        check_entry(entry, "test")
    except ConfigError as err:
        return str(err)
    return None


def test_params_values_parse_as_rl_zoos_store_dict_evaluates_them():
    """The reference: rl_zoo3's own ``-params`` action (``StoreDict``, which ``eval``s each value in a
    namespace holding ``nn``), on every Python-literal form both accept; ``repr`` tells 1 from 1.0 and True,
    and a tuple from a list."""
    import argparse

    from rl_zoo3.utils import StoreDict

    items = [
        "a:3",
        "b:-2.5e-3",
        "c:+4",
        "d:True",
        "e:False",
        "f:None",
        "g:[1, 2.5, 'x']",
        "h:(1, 'episode')",
        "i:dict(net_arch=dict(pi=[64, 64], qf=[400, 300]), activation_fn=nn.ReLU)",
        "j:{'pi': [8], 'qf': (8,)}",
        "k:nn.Tanh",
        "l:nn.ELU",
        "m:nn.LeakyReLU",
        "n:1e6",
        "o:-1",
        "p:[]",
        "q:dict()",
        "r:dict(x='a:b')",  # a colon in the value: only the first one splits
        "s: 7",  # the space the shell keeps after the colon
        "t:'lin_0.5'",
        "u:-(-3)",
        "v:[True, None, 0.0]",
    ]
    parser = argparse.ArgumentParser()
    parser.add_argument("-params", nargs="+", action=StoreDict)
    zoo = parser.parse_args(["-params", *items]).params
    ours = parse_kwargs(items, "-params")
    assert list(ours) == list(zoo)
    for key in zoo:
        assert repr(ours[key]) == repr(zoo[key]), key


def test_params_values_the_zoo_would_not_evaluate_are_read_as_yaml_or_kept_as_words():
    # yaml's words, in any case (the zoo's eval fails on them), and Python's None
    for text, value in (("true", True), ("TRUE", True), ("False", False), ("null", None), ("Null", None)):
        assert parse_value(text) is value, text
    assert parse_value("None") is None
    # a bare word, a schedule (the zoo's lin_<value>), a driver's import path and a chip server stay strings
    for word in (
        "ideal",
        "yes",
        "lin_1e-3",
        "lin_0.001",
        "LIN_7.3E-4",
        "my_lab.chips:make_chip",
        "grpc://localhost:50051",
        "grpcs://lab.example.org:443",
        "grpc://[::1]:50051",
    ):
        assert parse_value(f" {word} ") == word, word
    for bad in (
        "b'x'",
        "1j",
        "...",
        "1 + 2",
        "f(1)",
        "dict([(1, 2)])",
        "torch.nn.ReLU",
        "-'a'",
        "(1, os)",
        "os.dict(a=1)",
    ):
        with pytest.raises(ConfigError, match="unsupported expression"):
            parse_value(bad)
    with pytest.raises(ConfigError, match=r"cannot parse '\[1,'"):
        parse_value("[1,")


def test_unpacked_dicts_are_refused_not_dropped():
    """The zoo's eval would merge ``**{...}``; the literal parser cannot, so it must say so (it used to drop
    the unpacked keys in ``dict(...)`` without a word, and to fail with an AttributeError in ``{...}``)."""
    for text in ("dict(a=1, **{'b': 2})", "dict(**{'b': 2})", "{'a': 1, **{'b': 2}}"):
        with pytest.raises(ConfigError, match="unsupported expression"):
            parse_value(text)


def test_an_entry_holds_td3s_arguments_the_zoos_keys_and_the_hardware_block():
    from sb3_photonic_snn.cli.config import validate

    td3 = [  # TD3.__init__'s arguments that a yaml entry sets (SB3's docs)
        "policy", "learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma",
        "train_freq", "gradient_steps", "action_noise", "replay_buffer_class", "replay_buffer_kwargs",
        "optimize_memory_usage", "policy_delay", "target_policy_noise", "target_noise_clip",
        "stats_window_size", "policy_kwargs",
    ]  # fmt: skip
    zoo = ["n_timesteps", "noise_type", "noise_std", "n_envs", "normalize", "env_wrapper", "vec_env_wrapper"]
    zoo += ["frame_stack", "callback", "monitor_kwargs", "env_kwargs"]
    ours = ["hardware", "fast", "train_with_read_noise"]  # the model's flags
    hardware = ["topology", "preset", "chip_seed", "map_step", "finetune_steps", "mode", "hardware_aware"]
    hardware += ["read_noise", "margin", "live_reads", "tile_size", "reprogram", "reprogram_s", "layers"]
    hardware += ["layer_stagger", "layers_topology", "backend", "mapping", "calibration"]
    validate({key: None for key in td3 + zoo + ours} | {"hardware": dict.fromkeys(hardware)}, "test")
    validate({"hardware": None}, "test")  # an empty block
    # what the command line's flags set, and the model flags that live in the hardware block, are refused
    for key in ("env", "verbose", "seed", "device", "_init_setup_model", "tensorboard_log", "self"):
        with pytest.raises(ConfigError, match=rf"unknown hyperparameter\(s\) \['{key}'\] in test"):
            validate({key: 1, "gamma": 0.9}, "test")
    for key in ("threshold_margin", "live_reads"):
        with pytest.raises(ConfigError, match=rf"\['{key}'\]"):
            validate({key: 1}, "test")
    with pytest.raises(ConfigError, match=r"unknown hardware setting\(s\) \['bogus'\] in test"):
        validate({"hardware": {"mode": "live", "bogus": 1}}, "test")
    with pytest.raises(ConfigError, match="'hardware' must be a mapping in test"):
        validate({"hardware": "live"}, "test")


def test_the_yaml_reader_finds_each_entry_and_preset(tmp_path):
    path = tmp_path / "h.yaml"  # .yaml as well as .yml
    path.write_text(
        "A: {gamma: 0.1}\n'A:x': {gamma: 0.2}\n'A:y': {gamma: 0.3}\n'B:z': {gamma: 0.4}\n"
        "default: {gamma: 0.5}\n"
    )
    for env, preset, gamma, key in (("A", None, 0.1, "A"), ("A", "x", 0.2, "A:x"), ("B", "z", 0.4, "B:z")):
        entry, note = load_hyperparams(env, path, preset)
        assert entry == {"gamma": gamma, "policy_kwargs": {}} and f"h.yaml[{key}]" in note
    entry, note = load_hyperparams("C", str(path))  # a str path too
    assert entry["gamma"] == 0.5 and "C is not in h.yaml" in note
    with pytest.raises(ConfigError, match=r"no preset 'w' for A.*\['x', 'y'\]$"):
        load_hyperparams("A", path, "w")  # A's own presets only (not B's z)
    with pytest.raises(ConfigError, match=r"no preset 'x' for C.*: none"):
        load_hyperparams("C", path, "x")  # a named preset never falls back to the default entry
    path.write_text("A: {gamma: 0.1}\nB: 3\n")
    with pytest.raises(ConfigError, match=r"C is not in .*no 'default' entry"):
        load_hyperparams("C", path)
    with pytest.raises(ConfigError, match="the entry for B is not a mapping"):
        load_hyperparams("B", path)
    path.write_text("A: {gamma: 0.1, verbose: 1}\n")
    with pytest.raises(ConfigError, match=r"unknown hyperparameter\(s\) \['verbose'\] in .*h\.yaml"):
        load_hyperparams("A", path)
    path.write_text("A: {gamma: [0.1\n")
    with pytest.raises(yaml.YAMLError) as raw:
        yaml.safe_load(path.read_text())
    with pytest.raises(ConfigError, match=r"malformed yaml in .*h\.yaml") as caught:
        load_hyperparams("A", path)
    first = str(raw.value).splitlines()[0]  # one line: the first of yaml's own message
    assert str(caught.value).endswith(f": {first}") and "\n" not in str(caught.value)
    (tmp_path / "h.py").write_text("A = {}\n")
    with pytest.raises(ConfigError, match=r"h\.py: hyperparameters come from a \.yml file"):
        load_hyperparams("A", tmp_path / "h.py")
    with pytest.raises(ConfigError, match="not found"):
        read_yaml(tmp_path, "a folder")  # a folder is not a file
    # no path: the shipped file
    entry, note = load_hyperparams("Pendulum-v1")
    assert note == f"hyperparameters: {DEFAULT_YAML.name}[Pendulum-v1]" and entry["gamma"] == 0.98


def test_the_forms_rl_zoo_yaml_files_write_are_read_and_accepted(tmp_path):
    """rl-zoo's td3.yml writes counts as ``!!float 1e6`` (a plain ``1e6`` is a string to yaml 1.1), SB3's
    (n, unit) train_freq as a list, and the kwargs blocks as "dict(...)" strings or mappings."""
    path = tmp_path / "zoo.yml"
    path.write_text(
        "Env-v0:\n"
        "  n_timesteps: !!float 1e6\n"
        "  buffer_size: !!float 1e6\n"
        "  learning_rate: !!float 7.3e-4\n"
        "  train_freq: [1, 'episode']\n"
        "  gradient_steps: -1\n"
        "  noise_type: ornstein-uhlenbeck\n"
        "  noise_std: 0.5\n"
        '  policy_kwargs: "dict(net_arch=[400, 300], activation_fn=nn.ReLU)"\n'
        '  replay_buffer_kwargs: "dict(handle_timeout_termination=True)"\n'
        '  env_kwargs: "dict(g=9.81)"\n'
        "  monitor_kwargs: \"dict(info_keywords=('is_success',))\"\n"
        '  normalize: "dict(norm_obs=True, norm_reward=False)"\n'
        "Other-v0:\n"
        "  n_timesteps: 1e6\n"
        "  normalize: true\n"
        "  policy_kwargs: {net_arch: [8, 8, 8]}\n"
    )
    entry, _ = load_hyperparams("Env-v0", path)
    assert entry["n_timesteps"] == 1e6 and entry["train_freq"] == [1, "episode"]
    assert entry["policy_kwargs"] == {"net_arch": [400, 300], "activation_fn": nn.ReLU}
    assert entry["replay_buffer_kwargs"] == {"handle_timeout_termination": True}
    assert entry["env_kwargs"] == {"g": 9.81} and entry["monitor_kwargs"] == {
        "info_keywords": ("is_success",)
    }
    assert entry["normalize"] == {"norm_obs": True, "norm_reward": False}
    check_entry(entry, "test")
    other, _ = load_hyperparams("Other-v0", path)
    assert other["normalize"] is True and other["policy_kwargs"] == {"net_arch": [8, 8, 8]}
    assert "n_timesteps must be a whole number >= 1, got '1e6'" in _refusal(other)


def test_td3s_values_are_checked_at_their_bounds():
    """Each domain at its edge: the value on the boundary accepted, the one just past it refused; a bool
    is not a number, and a float with an integral value is a whole number (the zoo writes 1e6)."""
    fine = {
        "n_timesteps": [1, 1e6],
        "learning_rate": [1e-12, "lin_7.3e-4", "lin_1"],
        "gamma": [1, 1e-9],
        "tau": [1, 1e-9],
        "buffer_size": [1, 2.0],
        "learning_starts": [0],
        "batch_size": [1],
        "train_freq": [1, (1, "step"), [4, "episode"], (2.0, "step")],
        "gradient_steps": [1, -1],
        "policy_delay": [1],
        "target_policy_noise": [0, 0.2],
        "target_noise_clip": [0],
        "noise_std": [0, 0.5],
        "noise_type": [None, "none", "normal", "ornstein-uhlenbeck"],
        "policy": [
            "SpikingMlpPolicy",
            "SpikingMultiInputPolicy",
            "MlpPolicy",
            "MultiInputPolicy",
            "CnnPolicy",
        ],
    }
    bad = {
        "n_timesteps": [0, 2.5, True, "100", math.inf, math.nan],
        "learning_rate": [0, True, "lin_", "cos_1e-3", math.nan],
        "gamma": [0, 1.0001, True, -0.5],
        "tau": [0, 1.0001],
        "buffer_size": [0, False],
        "learning_starts": [-1, 0.5],
        "batch_size": [0],
        "train_freq": [
            0,
            True,
            1.5,
            (0, "step"),
            (1, "hour"),
            (1, "step", 1),
            [1],
            ("1", "step"),
            (True, "step"),
        ],
        "gradient_steps": [0, -2, 1.5, True],
        "policy_delay": [0],
        "target_policy_noise": [-0.01, math.inf],
        "target_noise_clip": [-1e-9],
        "noise_std": [-0.1, True],
        "noise_type": ["gaussian", "Normal"],
        "policy": ["TD3Policy"],
    }
    for key, values in fine.items():
        for value in values:
            assert _refusal({key: value}) is None, (key, value)
    for key, values in bad.items():
        for value in values:
            message = _refusal({key: value})
            assert message is not None and message.startswith(f"{key} must be "), (key, value)
            assert message.endswith(f"got {value!r} (in test)"), message


def test_the_hardware_blocks_values_are_checked_at_their_bounds():
    """As for TD3's: each hardware key at its edge, on the paper mapping (no hardware-aware training, so
    that tiles are allowed too)."""
    fine = {
        "topology": ["paper", "svd"],
        "preset": ["ideal", "typical", "paper"],
        "chip_seed": [0, 3.0],
        "map_step": [0],
        "finetune_steps": [0],
        "mode": ["static", "live"],
        "hardware_aware": [True, False],
        "read_noise": [True, False],
        "margin": [0, 0.25],
        "live_reads": [1],
        "tile_size": [1],
        "reprogram": [True, False],
        "reprogram_s": [0, 0.5],
        "layers": ["mzi", "all", [0], [-1, 2]],
        "layer_stagger": [0],
        "layers_topology": ["paper", "svd"],
        "backend": ["my_lab.chips:make_chip", "grpc://localhost:50051", "grpcs://lab.example.org:443"],
    }
    bad = {
        "topology": ["mesh"],
        "preset": ["Typical"],
        "chip_seed": [-1, True, 1.5],
        "map_step": [-1],
        "finetune_steps": [-1, 0.5],
        "mode": ["LIVE"],
        "hardware_aware": [1, "true"],
        "read_noise": [0],
        "margin": [-0.1, math.inf, True],
        "live_reads": [0, True, 1.5],
        "tile_size": [0, True],
        "reprogram": [1],
        "reprogram_s": [-1],
        "layers": [[], "ALL", [1.5], [True], (1,)],
        "layer_stagger": [-1, 0.5],
        "layers_topology": ["mesh"],
        "backend": [3, "nocolon", "http://host:1"],
    }
    for key, values in fine.items():
        for value in values:
            assert _refusal({"hardware": {"mapping": "paper", key: value}}) is None, (key, value)
    for key, values in bad.items():
        for value in values:
            message = _refusal({"hardware": {"mapping": "paper", key: value}})
            assert message is not None and message.startswith(f"hardware.{key} must be "), (key, value)
            assert message.endswith(f"got {value!r} (in test)"), message


def test_hardware_settings_that_do_not_go_together_are_refused_and_the_rest_accepted():
    for fine in (
        {"fast": True, "margin": 0.1},  # fast explicitly on
        {"margin": 0, "mode": "live"},  # a zero margin is no margin
        {"reprogram": True, "mode": "static"},
        {"reprogram": False, "mode": "live"},
        {"tile_size": 4, "mapping": "paper"},  # tiles without hardware-aware training
        {"tile_size": 4, "hardware_aware": False, "calibration": {"init": "model"}},
        {"layers": "mzi", "backend": "a:b"},
        # a phase start needs no init='model' for the characterized offset table
        {"mapping": "paper", "hardware_aware": True, "calibration": {"offsets": "characterize"}},
    ):
        top = {"fast": fine.pop("fast")} if "fast" in fine else {}
        assert _refusal({**top, "hardware": fine}) is None, fine
    for bad, words in (
        ({"reprogram": True, "mode": "live"}, "static mode only"),
        ({"tile_size": 4}, "hardware_aware: false"),  # best trains hardware-aware
        ({"layers": [1], "backend": "a:b"}, "does not go with hardware.backend"),
        ({"hardware_aware": False}, "needs init='model'"),  # best's characterized table, no phase start
    ):
        message = _refusal({"hardware": bad})
        assert message is not None and words in message and "test" in message, (bad, message)


def test_hardware_layers_index_the_actor_the_entry_builds():
    """An actor with h hidden layers has h + 1 affine layers: indices -(h + 1) .. h; its net_arch from
    policy_kwargs as a mapping or a string, a list (shared) or pi's; the spiking default 16x16 otherwise."""
    for kwargs, n in (
        (None, 3),
        ({"time_steps": 2}, 3),
        ("dict(net_arch=[8, 8, 8])", 4),
        ({"net_arch": {"pi": [8], "qf": [64, 64, 64]}}, 2),
        ("dict(net_arch=dict(pi=[8, 8, 8, 8], qf=[8]))", 5),
    ):
        for layer, fine in ((n - 1, True), (-n, True), (n, False), (-n - 1, False)):
            message = _refusal({"policy_kwargs": kwargs, "hardware": {"layers": [layer]}})
            assert (message is None) == fine, (kwargs, layer, message)
            assert fine or f"choose 0 (L1) .. {n - 1}" in message


def test_the_layer_stagger_must_map_the_last_layer_within_the_fine_tuning():
    """The k layers mapped after the MZI layer are done k * layer_stagger steps after it: refused from
    that many steps equal to finetune_steps on. The default actor has 3 layers; its MZI layer is 1."""

    def staggered(stagger, layers="all", **kwargs):
        hardware = {"layers": layers, "layer_stagger": stagger, "finetune_steps": 1000}
        return _refusal({"policy_kwargs": kwargs, "hardware": hardware})

    assert staggered(499) is None  # two layers after L2: 998 < 1000
    assert "maps the last layer 1000 steps after the MZI layer" in staggered(500)
    assert staggered(999, [0]) is None and staggered(1000, [0]) is not None  # one layer after it
    assert staggered(10**6, [1, -2]) is None  # both name the MZI layer itself: nothing after it
    assert staggered(999, [1], mzi_layer=0) is None and staggered(1000, [1], mzi_layer=0) is not None
    assert staggered(10**6, [0], mzi_layer=0) is None  # the chosen MZI layer alone
    unlimited = {"layers": "all", "layer_stagger": 10**6}  # no finetune_steps: nothing to run past
    assert _refusal({"hardware": unlimited}) is None
    assert _refusal({"hardware": {"layers": "all", "finetune_steps": 1}}) is None  # no stagger: all at once


def test_the_first_adam_step_of_spgd_moves_every_control_by_the_gain():
    # Adam's bias-corrected first step is lr * g / |g|: exactly `gain` per control (the anneal starts at
    # 100 %), in range-scaled units: gain * 5 V / (4 pi) in volts
    backend, start = RecordingBackend(), np.array([2.0, 3.0, 4.0])
    target = np.diag([0.2, -0.5, 0.9])
    spgd_calibrate(backend, target, iterations=3, init=start, delta=0.05, gain=0.1, reads=1)
    # after the protocol check: the start, then two settings per iteration, u +- delta * sign; those of
    # iteration 2 are centred on u1 = u0 - step
    i = next(k for k, v in enumerate(backend.settings) if np.array_equal(v, start))
    u1 = 0.5 * (backend.settings[i + 3] + backend.settings[i + 4])
    np.testing.assert_allclose(np.abs(u1 - start), 0.1 * 5.0 / PERIOD, rtol=1e-5)


def test_a_coordinate_sweep_lands_on_the_analytic_best_of_its_control():
    from sb3_photonic_snn.calibration.phases import sweep_control

    backend, target = OneKnobBackend(), np.array([[0.3], [-0.8]])
    t = np.linspace(0, 2 * np.pi, 200_001)  # the cosine of y(t) with the target, on a fine grid
    y = np.stack([np.cos(t) + 0.4 * np.sin(t), 0.5 + 0.3 * np.sin(t)])
    best = t[np.argmax((target[:, 0] @ y) / np.linalg.norm(y, axis=0))]
    new, seen = sweep_control(Meter(backend, target), Coordinates(backend, None, 0.05), np.zeros(1), 0, 5)
    assert len(seen) == 5  # five settings spread over one period
    assert np.mod(new[0] / 2, 2 * np.pi) == pytest.approx(best, abs=0.01)  # grid step 2 pi / 720


def test_characterization_keeps_the_table_that_best_explains_the_base_matrix():
    from sb3_photonic_snn.calibration import characterize_offsets

    config = ChipConfig(phase_offsets=True, split_error_std=0.05)  # noiseless reads, an imperfect model
    chip = RecordingChip("paper", 3, config, seed=2)
    found = characterize_offsets(chip, seed=5)
    # the base setting is the one after the attenuators' readings (3 steps of each of the 2 groups of
    # non-neighbours): read it again (no noise)
    volts = chip.settings[2 * 3]
    chip.set_voltages(volts)
    base = chip.measure(np.eye(3)).T
    drive = chip.phase_law.phase(volts)
    residuals = []
    for table in found.candidates:
        model = chip.topology.ideal_matrix(th.as_tensor(table + drive)).numpy()
        residuals.append(1 - abs(cosine_similarity(model, base)))
    assert found.residual == pytest.approx(residuals[0], rel=1e-6)
    assert residuals == sorted(residuals) and residuals[-1] > residuals[0]  # best first, and they differ


@pytest.mark.heavy
def test_the_hardware_metrics_states_are_the_same_in_every_process(tmp_path):
    import subprocess
    import sys

    import gymnasium as gym

    from sb3_photonic_snn.pipeline.hybrid import probe_states

    here = probe_states("Pendulum-v1", 3, 30)
    code = "import numpy as np, sys; from sb3_photonic_snn.pipeline.hybrid import probe_states; "
    code += "np.save(sys.argv[1], probe_states('Pendulum-v1', 3, 30))"
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "s.npy")], check=True, timeout=120)
    np.testing.assert_array_equal(np.load(tmp_path / "s.npy"), here)  # a summary's probe_seed re-makes them
    first, _ = gym.make("Pendulum-v1").reset(seed=2003)
    np.testing.assert_array_equal(here[0], first)  # the walk starts where the env's seed puts it
    assert len({tuple(s) for s in here}) == 30  # and moves: a random action each step
    assert not np.array_equal(probe_states("Pendulum-v1", 4, 30), here)
