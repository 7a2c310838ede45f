"""Small contracts of each module, each against a value worked out by hand or a formula (the holes that
``tools/mutate.py`` found: a test per plausible one-line bug that nothing else caught)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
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
    resolve_hardware,
)
from sb3_photonic_snn.evaluation import collect_states, layer_output_error
from sb3_photonic_snn.mzi_layers import LiveMZILayer, PhaseMZILayer, StaticMZILayer
from sb3_photonic_snn.photonics import ChipConfig, SimulatedChip, Topology, cosine_similarity

SMALL = dict(net_arch=dict(pi=[8, 8], qf=[16, 16]))


class NoisyBackend:
    """Identity 3x3 'chip' with a different read-noise std on each output; bounds [1, 6] V."""

    n_inputs = n_outputs = n_controls = 3
    voltage_bounds = (np.ones(3), np.full(3, 6.0))

    def __init__(self, noise=(0.01, 0.1, 0.5)) -> None:
        self.noise, self.rng, self.v = np.asarray(noise), np.random.default_rng(0), np.ones(3)

    def set_voltages(self, v):
        self.v = np.asarray(v, dtype=float)

    def get_voltages(self):
        return self.v.copy()

    def measure(self, x):
        x = np.asarray(x, dtype=float)
        return x + self.rng.normal(size=x.shape) * self.noise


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
    assert "all-zero" in _result(0.9, np.zeros((3, 3))).problem()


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
    weight, bias = (t.detach().double().numpy() for t in model.spiking_policy.mzi_layer_weight())
    shift = np.zeros_like(weight)
    shift[0, :] = 0.3  # channel 0 off by 0.3 per active input spike, the rest exact
    model.install_hardware(StaticMZILayer(weight + shift, bias))
    x = model.mzi_layer_inputs(states).astype(np.float64)
    y_sw = x @ weight.T + bias
    expected = (x @ shift.T) / np.where(np.ptp(y_sw, 0) > 0, np.ptp(y_sw, 0), 1.0)
    np.testing.assert_allclose(layer_output_error(model, states)["errors"], expected, atol=1e-5)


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
    assert resolve_hardware({})["mapping"] == "best" and resolve_hardware({})["hardware_aware"] is True
    # best fine-tunes against the chip's read noise (measured better); the paper's procedure stays exact,
    # and so do the HalfCheetah-v4 presets (their zoo agents were measured with exact fine-tuning)
    assert resolve_hardware({})["read_noise"] is True
    assert resolve_hardware({"mapping": "paper"})["read_noise"] is False
    from sb3_photonic_snn.cli.config import read_yaml

    entries = read_yaml(DEFAULT_YAML, "test")
    assert resolve_hardware(entries["Pendulum-v1"]["hardware"])["read_noise"] is True
    for name in ("HalfCheetah-v4:paper", "HalfCheetah-v4:best", "HalfCheetah-v4"):
        assert resolve_hardware(entries[name]["hardware"])["read_noise"] is False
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
    with pytest.raises(ConfigError, match=r"hardware\.calibration must be a mapping"):
        resolve_hardware({"calibration": 5})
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
    ):
        with pytest.raises(ConfigError) as caught:
            check_entry(bad, "test")
        assert message in str(caught.value)


class RecordingBackend(NoisyBackend):
    """A noiseless 3x3 'chip' W(v) = diag(cos v) (bounds [1, 6] V, no phase law) that records every
    setting it is given."""

    def __init__(self) -> None:
        super().__init__(noise=(0.0, 0.0, 0.0))
        self.settings: list[np.ndarray] = []

    def set_voltages(self, v):
        lo, hi = self.voltage_bounds
        if np.any(np.asarray(v) < lo) or np.any(np.asarray(v) > hi):
            raise ValueError("outside the bounds")
        super().set_voltages(v)
        self.settings.append(self.v.copy())

    def measure(self, x):
        return np.asarray(x, dtype=float) * np.cos(self.v)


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


class OneKnobBackend(RecordingBackend):
    """One control, one input, two outputs: y = x [cos t + 0.4 sin t, 0.5 + 0.3 sin t], t = 2 pi (V - 1) / 5
    (half the range-scaled coordinate u, as an MZI's half-phase); |y|^2 has both second harmonics."""

    n_inputs, n_outputs, n_controls = 1, 2, 1
    voltage_bounds = (np.ones(1), np.full(1, 6.0))

    def measure(self, x):
        t = 2 * np.pi * (self.v[0] - 1.0) / 5.0
        return np.asarray(x, dtype=float) @ np.array([[np.cos(t) + 0.4 * np.sin(t), 0.5 + 0.3 * np.sin(t)]])


def test_a_coordinate_sweep_lands_on_the_analytic_best_of_its_control():
    from sb3_photonic_snn.calibration.spgd import _sweep_control

    backend, target = OneKnobBackend(), np.array([[0.3], [-0.8]])
    t = np.linspace(0, 2 * np.pi, 200_001)  # the cosine of y(t) with the target, on a fine grid
    y = np.stack([np.cos(t) + 0.4 * np.sin(t), 0.5 + 0.3 * np.sin(t)])
    best = t[np.argmax((target[:, 0] @ y) / np.linalg.norm(y, axis=0))]
    new, seen = _sweep_control(Meter(backend, target), Coordinates(backend, None, 0.05), np.zeros(1), 0, 5)
    assert len(seen) == 5  # five settings spread over one period
    assert np.mod(new[0] / 2, 2 * np.pi) == pytest.approx(best, abs=0.01)  # grid step 2 pi / 720


def test_characterization_keeps_the_table_that_best_explains_the_base_matrix():
    from sb3_photonic_snn.calibration import characterize_offsets

    class Recording(SimulatedChip):
        def set_voltages(self, v):
            super().set_voltages(v)
            self.settings = [*getattr(self, "settings", []), np.array(v, dtype=float)]

    config = ChipConfig(phase_offsets=True, split_error_std=0.05)  # noiseless reads, an imperfect model
    chip = Recording("paper", 3, config, seed=2)
    found = characterize_offsets(chip, seed=5)
    # the base setting is the one after the 3 readings per attenuator: read it again (no noise)
    volts = chip.settings[3 * 3]
    chip.set_voltages(volts)
    base = chip.measure(np.eye(3)).T
    drive = chip.phase_law.phase(volts)
    residuals = []
    for table in found.candidates:
        model = chip.topology.ideal_matrix(th.as_tensor(table + drive)).numpy()
        residuals.append(1 - abs(cosine_similarity(model, base)))
    assert found.residual == pytest.approx(residuals[0], rel=1e-6)
    assert residuals == sorted(residuals) and residuals[-1] > residuals[0]  # best first, and they differ


def test_the_hardware_metrics_states_are_the_same_in_every_process(tmp_path):
    import subprocess
    import sys

    import gymnasium as gym

    from sb3_photonic_snn.cli.hybrid import probe_states

    here = probe_states("Pendulum-v1", 3, 30)
    code = "import numpy as np, sys; from sb3_photonic_snn.cli.hybrid import probe_states; "
    code += "np.save(sys.argv[1], probe_states('Pendulum-v1', 3, 30))"
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "s.npy")], check=True, timeout=120)
    np.testing.assert_array_equal(np.load(tmp_path / "s.npy"), here)  # a summary's probe_seed re-makes them
    first, _ = gym.make("Pendulum-v1").reset(seed=2003)
    np.testing.assert_array_equal(here[0], first)  # the walk starts where the env's seed puts it
    assert len({tuple(s) for s in here}) == 30  # and moves: a random action each step
    assert not np.array_equal(probe_states("Pendulum-v1", 4, 30), here)
