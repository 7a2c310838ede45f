"""Hardware in the loop: callbacks, frozen chip layer, live mode, persistence, evaluation; a failed
calibration is never installed and a backend is checked before any work."""

import dataclasses
import json
import re
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from fakes import BrokenReadingsChip, ClampingBackend, CountingChip, PhaseLawOnly
from stable_baselines3.common.logger import KVWriter, Logger
from test_evaluation import SMALL
from torch import nn
from zips import rewrite

from sb3_photonic_snn import PhotonicSNNTD3, persistence
from sb3_photonic_snn.calibration import CalibrationFailed, spgd_calibrate
from sb3_photonic_snn.callbacks import (
    HardwareEvalCallback,
    HardwareSwapCallback,
    HybridFineTuneCallback,
    MZIMappingCallback,
    RecalibrationCallback,
    _AtStep,
)
from sb3_photonic_snn.evaluation import (
    action_deviation,
    collect_states,
    compare_actions,
    compare_rewards,
    hardware_vs_twin,
    layer_output_error,
)
from sb3_photonic_snn.mzi_layers import LiveMZILayer, PhaseMZILayer, StaticMZILayer
from sb3_photonic_snn.photonics import BackendError, ChipConfig, SimulatedChip, cosine_similarity

KW = dict(time_steps=2, v_threshold=0.5, net_arch=dict(pi=[8, 8], qf=[16, 16]))
FAST = dict(iterations=30)


def sb3_data_with_chip_state(m: PhotonicSNNTD3, zip_path) -> list[str]:
    """The entries of SB3's ``data`` (cloudpickled where not JSON) whose model attribute is chip state (a
    chip, a calibration, the slots, or optimizers of the chip's phases): all belong in hardware/ entries."""
    from sb3_photonic_snn.calibration import CalibrationResult
    from sb3_photonic_snn.chip_slots import ChipSlots

    def chip_state(value) -> bool:
        if isinstance(value, list):
            return any(isinstance(v, th.optim.Optimizer) for v in value)
        return isinstance(value, SimulatedChip | CalibrationResult | ChipSlots)

    data = json.loads(zipfile.ZipFile(zip_path).read("data"))
    return [key for key in data if chip_state(getattr(m, key, None))]


def model(**kw) -> PhotonicSNNTD3:
    return PhotonicSNNTD3(
        "SpikingMlpPolicy", "Pendulum-v1", learning_starts=100, policy_kwargs=KW, seed=0, **kw
    )


def test_callbacks_fire_at_the_right_step():
    m = model()
    mapping = MZIMappingCallback(SimulatedChip("paper", 8, "ideal"), at_step=150, **FAST)
    swap = HardwareSwapCallback("static", at_step=200)
    m.learn(300, callback=[mapping, swap])
    assert mapping.fired_at == 150 and swap.fired_at == 200
    assert m.calibration is mapping.result and m.hardware_mode == "static"
    start = MZIMappingCallback(SimulatedChip("paper", 8, "ideal"), at_step=0, **FAST)
    m.learn(10, callback=start, reset_num_timesteps=False)
    assert start.fired_at == 300  # at training start of the second learn()
    with pytest.raises(ValueError, match="at_step"):
        MZIMappingCallback(SimulatedChip("paper", 8, "ideal"), at_step=-1)


def test_hybrid_fine_tune_freezes_the_chip_layer_and_the_rest_learns():
    m = model()
    m.learn(200)
    sw_weight, _ = m.policy.mzi_layer_weight()
    l1_before = m.policy.actor.linears[0].weight.detach().clone()
    critic_before = [p.detach().clone() for p in m.critic.parameters()]
    m.learn(
        300,
        callback=HybridFineTuneCallback(SimulatedChip("paper", 8, "typical"), at_step=0, **FAST),
        reset_num_timesteps=False,
    )
    layer = m.policy.actor.mzi_layer
    assert isinstance(layer, StaticMZILayer) and m.policy.actor_target.mzi_layer is layer
    assert not any(True for _ in layer.parameters())  # nothing to train: frozen by construction
    np.testing.assert_array_equal(layer.equivalent.numpy(), m.calibration.equivalent.astype(np.float32))
    assert not th.allclose(m.policy.actor.linears[0].weight, l1_before)
    assert any(not th.allclose(p, q) for p, q in zip(m.critic.parameters(), critic_before, strict=True))
    th.testing.assert_close(m.policy.mzi_layer_weight()[0], sw_weight)


def test_live_mode_calls_the_backend():
    m = model()
    chip = CountingChip("paper", 8, "typical", seed=1)
    m.learn(150, callback=MZIMappingCallback(chip, **FAST))
    m.install_hardware(m.hardware_layer("live"))
    assert isinstance(m.policy.actor.mzi_layer, LiveMZILayer)
    before = chip.measure_calls
    obs = np.stack([m.observation_space.sample() for _ in range(5)])
    m.predict(obs, deterministic=True)
    m.predict(obs, deterministic=True)
    assert chip.measure_calls == before + 2
    m.learn(110, reset_num_timesteps=False)  # training goes through the chip too (actor and target)
    assert chip.measure_calls > before + 2 + 100
    # and it computes what the chip computes: gain * M x + bias, within the read noise (std 0.002 of the
    # full scale sqrt(8) * max|x| = sqrt(8) for spikes) and the ADC step
    layer, cal = m.policy.actor.mzi_layer, m.calibration
    x = th.as_tensor(np.random.default_rng(0).integers(0, 2, (400, 8)), dtype=th.float32)
    truth = cal.gain * x.double() @ chip.field_matrix().real.T + layer.bias.double()
    with th.no_grad():
        diff = (layer(x).double() - truth).numpy()
    sigma = abs(cal.gain) * 0.002 * np.sqrt(8)
    assert diff.std() == pytest.approx(sigma, rel=0.15) and np.abs(diff).max() < 6 * sigma


def test_a_live_layer_that_averages_readouts_cuts_the_read_noise_as_one_over_their_root(tmp_path):
    # read noise only (std 0.01 of the full scale sqrt(8) * 1 for spikes): R readouts averaged leave
    # 0.01 sqrt(8) / sqrt(R) on every output, in chip units, times the gain in the layer's
    chip = CountingChip("paper", 8, ChipConfig(detector_noise=0.01), seed=0)
    chip.set_voltages(np.full(chip.n_controls, 2.0))
    gain, bias = 2.5, np.zeros(8)
    equivalent = gain * chip.field_matrix().real.numpy()
    x = th.as_tensor(np.random.default_rng(0).integers(0, 2, (2000, 8)), dtype=th.float32)
    truth = x.double() @ th.as_tensor(equivalent).T
    for reads in (1, 16):
        layer = LiveMZILayer(chip, gain, equivalent, bias, reads=reads)
        before = chip.measure_calls
        with th.no_grad():
            spread = (layer(x).double() - truth).std().item()
        assert chip.measure_calls - before == reads and layer.calls == 1  # one forward, R readouts
        assert spread == pytest.approx(gain * 0.01 * np.sqrt(8) / np.sqrt(reads), rel=0.05)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="reads must be an int >= 1"):
            LiveMZILayer(chip, gain, equivalent, bias, reads=bad)
    # the model's flag builds its live layers with it, and a saved model keeps it (both loaders)
    m = model(live_reads=4)
    m.map_to_chip(SimulatedChip("paper", 8, "typical", seed=1), iterations=5)
    assert m.hardware_layer("live").reads == 4
    m.save(tmp_path / "m")
    for safe in (True, False):
        assert PhotonicSNNTD3.load(tmp_path / "m.zip", safe=safe).hardware_layer("live").reads == 4
    with pytest.raises(ValueError, match="live_reads must be an int >= 1"):
        model(live_reads=0)


def test_the_hybrid_callback_passes_its_mode_and_verbosity_to_both_steps(capsys):
    m = model()
    cb = HybridFineTuneCallback(
        SimulatedChip("paper", 8, "ideal"), at_step=20, mode="live", verbose=1, **FAST
    )
    m.learn(40, callback=cb)
    assert isinstance(m.policy.actor.mzi_layer, LiveMZILayer) and m.hardware_mode == "live"
    printed = capsys.readouterr().out  # the mapping's line and the swap's
    assert f"cosine {cb.result.cosine:.4f}" in printed and "(live)" in printed
    assert cb.mapping.fired_at == cb.swap.fired_at == 20


def test_the_callbacks_are_silent_by_default(capsys):
    # SB3's convention: verbose=0 unless asked; every step here would print at verbose=1
    m = model()
    recal = RecalibrationCallback(every=30, threshold=1.01, iterations=2)  # every check recalibrates
    m.learn(90, callback=[MZIMappingCallback(SimulatedChip("paper", 8, "ideal"), at_step=10, **FAST),
                          HardwareSwapCallback("static", at_step=10), recal])  # fmt: skip
    assert m.hardware_mode == "static" and recal.recalibrations >= 2
    assert capsys.readouterr().out == ""


def test_static_save_load_round_trip(tmp_path):
    m = model()
    m.save(tmp_path / "software")
    assert not persistence.is_mapped(tmp_path / "software.zip")  # a checkpoint of the software stage
    m.learn(150, callback=HybridFineTuneCallback(SimulatedChip("svd", 8, "typical", seed=2), **FAST))
    path = tmp_path / "hw"
    m.save(path)
    names = zipfile.ZipFile(tmp_path / "hw.zip").namelist()
    assert {"hardware/state.json", "hardware/voltages.npy", "hardware/equivalent.npy"} <= set(names)
    assert sb3_data_with_chip_state(m, tmp_path / "hw.zip") == []  # none pickled into SB3's data
    assert persistence.is_mapped(tmp_path / "hw.zip")  # one of the fine-tuning stage: resumed on the chip
    loaded = PhotonicSNNTD3.load(path)
    assert loaded.hardware_mode == "static"
    assert isinstance(loaded.policy.actor.mzi_layer, StaticMZILayer)
    np.testing.assert_array_equal(loaded.calibration.voltages, m.calibration.voltages)
    assert loaded.calibration.cosine_history == m.calibration.cosine_history
    assert loaded.backend.describe() == m.backend.describe()
    np.testing.assert_array_equal(loaded.backend.get_voltages(), m.calibration.voltages)
    obs = np.stack([m.observation_space.sample() for _ in range(64)])
    np.testing.assert_array_equal(
        m.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )
    th.testing.assert_close(loaded.policy.mzi_layer_weight()[0], m.policy.mzi_layer_weight()[0])
    # a zip renamed without its suffix loads with its chip, as SB3 loads such a file (both loaders)
    (tmp_path / "hw.zip").rename(tmp_path / "renamed")
    for safe in (True, False):
        renamed = PhotonicSNNTD3.load(tmp_path / "renamed", safe=safe)
        assert renamed.hardware_mode == "static", safe
        np.testing.assert_array_equal(renamed.calibration.voltages, m.calibration.voltages)
    # live mode comes back on a rebuilt SimulatedChip
    m.install_hardware(m.hardware_layer("live"))
    m.save(tmp_path / "live.zip")
    live = PhotonicSNNTD3.load(tmp_path / "live.zip")
    assert persistence.is_mapped(tmp_path / "live.zip")
    assert isinstance(live.policy.actor.mzi_layer, LiveMZILayer) and isinstance(live.backend, SimulatedChip)


def test_phase_mode_trains_phases_and_round_trips(tmp_path):
    m = model()
    layer = m.enable_hardware_aware("paper")
    assert isinstance(layer, PhaseMZILayer)
    phases = layer.phases.detach().clone()
    m.learn(400)
    assert not th.allclose(layer.phases, phases)
    m.save(tmp_path / "phase.zip")
    assert m.hardware.phase_optimizers() and sb3_data_with_chip_state(m, tmp_path / "phase.zip") == []
    loaded = PhotonicSNNTD3.load(tmp_path / "phase.zip", env=m.get_env())
    assert loaded.hardware_mode == "phase"
    obs = np.stack([m.observation_space.sample() for _ in range(32)])
    np.testing.assert_array_equal(
        m.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0]
    )
    loaded.learn(150, reset_num_timesteps=False)
    # mapping the phase-trained layer: its weight becomes the software reference, and the chip gets it
    trained = loaded.policy.actor.mzi_layer.weight().detach()
    loaded.learn(
        10,
        callback=HybridFineTuneCallback(SimulatedChip("paper", 8, "ideal"), **FAST),
        reset_num_timesteps=False,
    )
    assert loaded.hardware_mode == "static"
    th.testing.assert_close(loaded.policy.mzi_layer_weight()[0], trained)
    assert loaded.calibration.cosine > 0.99  # representable on the topology by construction


def test_hardware_aware_mapping_programs_the_trained_phases_with_a_characterized_table():
    m = model()
    m.enable_hardware_aware("paper")
    blind = MZIMappingCallback(SimulatedChip("paper", 8, "typical", seed=3), iterations=5, seed=0)
    m.learn(0, callback=blind, reset_num_timesteps=False)
    known = MZIMappingCallback(
        SimulatedChip("paper", 8, "typical", seed=3), iterations=5, offsets="characterize", seed=0
    )
    m.learn(0, callback=known, reset_num_timesteps=False)
    spent = known.result.settings["characterization_measurements"]
    # the attenuators in 2 groups (3 settings each), the base twice, one setting per mesh column (9)
    assert spent == (2 * 3 + 2 + 9) * 8 and known.result.n_measurements > spent
    assert known.result.cosine > 0.99 and known.result.cosine > blind.result.cosine + 0.3
    history, steps = known.result.cosine_history, known.result.settings["newton"]
    assert steps == 8 and history[steps] > history[0] + 0.02  # the Newton steps use the measured table


def test_corrupt_or_missing_hardware_entry_names_it(tmp_path):
    m = model()
    m.learn(120, callback=HybridFineTuneCallback(SimulatedChip("paper", 8, "ideal"), **FAST))
    m.save(tmp_path / "ok.zip")
    cases = [
        ("hardware/equivalent.npy", {"replace": {"hardware/equivalent.npy": b"garbage"}}),
        ("hardware/voltages.npy", {"drop": ("hardware/voltages.npy",)}),
        ("hardware/state.json", {"replace": {"hardware/state.json": b"{not json"}}),
        ("hardware/state.json", {"drop": ("hardware/state.json",)}),
    ]
    for i, (entry, damage) in enumerate(cases):
        broken = tmp_path / f"broken{i}.zip"
        rewrite(tmp_path / "ok.zip", broken, **damage)
        with pytest.raises(ValueError, match=re.escape(entry)):
            PhotonicSNNTD3.load(broken)


def test_evaluation_metrics(tmp_path):
    m = model()
    m.learn(200, callback=HybridFineTuneCallback(SimulatedChip("paper", 8, "typical"), **FAST))
    states = collect_states(m, "Pendulum-v1", n=50)
    assert states.shape == (50, 3)
    deployed = collect_states(m, "Pendulum-v1", n=50, deployed=True)
    assert deployed.shape == (50, 3) and np.array_equal(deployed[0], states[0])  # same seed, same start
    dev = action_deviation(m, states)
    hw = m.predict(states, deterministic=True)[0]  # the chip path, against the software path by hand
    with m.software_path():
        sw = m.predict(states, deterministic=True)[0]
    by_hand = 100 * np.abs(hw - sw) / 4.0  # Pendulum's torque range: [-2, 2]
    assert dev["mean_pct"] == pytest.approx(by_hand.mean()) and dev["max_pct"] == pytest.approx(by_hand.max())
    assert dev["n_states"] == 50 and dev["per_dimension_mean_pct"] == pytest.approx([by_hand.mean()])
    err = layer_output_error(m, states)
    assert err["errors"].shape == (50 * KW["time_steps"], 8) and np.isfinite(err["std"])
    rewards = compare_rewards(m, "Pendulum-v1", n_episodes=2)
    assert set(rewards) == {"software", "hardware"} and len(rewards["hardware"]["episodes"]) == 2
    assert compare_actions(m, m, states)["max_pct"] == 0.0
    m.remove_hardware()
    with pytest.raises(ValueError, match="no hardware layer"):
        action_deviation(m, states)


def test_recalibration_on_drift(capsys):
    chip = SimulatedChip("paper", 8, ChipConfig(drift_std=0.05), seed=0)
    m = model()
    writer = _Recorded()
    m.set_logger(Logger(None, [writer]))
    recal = RecalibrationCallback(every=50, threshold=0.999, iterations=5, verbose=1)
    m.learn(200, callback=[HybridFineTuneCallback(chip, **FAST), recal])
    m.logger.dump(m.num_timesteps)
    assert recal.recalibrations >= 1 and recal.last_cosine is not None
    # the last check's cosine is in the log, and verbose=1 printed each recalibration
    assert writer.dumps[-1]["hardware/measured_cosine"] == recal.last_cosine
    assert capsys.readouterr().out.count("recalibrated at step") == recal.recalibrations


def test_recalibration_counts_environment_steps_and_reinstalls_the_new_matrix():
    from stable_baselines3.common.env_util import make_vec_env

    checked_at = []

    class Spy(RecalibrationCallback):
        def _check(self, model):
            checked_at.append(self.num_timesteps)
            super()._check(model)

    chip = SimulatedChip("paper", 8, ChipConfig(drift_std=0.05), seed=0)
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    m = PhotonicSNNTD3("SpikingMlpPolicy", env, learning_starts=100, policy_kwargs=KW, seed=0)
    recal = Spy(every=50, threshold=1.01, iterations=3)  # every check recalibrates
    m.learn(200, callback=[HybridFineTuneCallback(chip, **FAST), recal])
    assert checked_at == [50, 100, 150, 200]  # environment steps: 25 calls of 2 envs each
    assert recal.recalibrations == 4 and m.hardware_mode == "static"
    installed = m.policy.actor.mzi_layer.equivalent
    th.testing.assert_close(
        installed, th.as_tensor(m.calibration.equivalent, dtype=th.float32), rtol=0, atol=0
    )
    assert m.policy.actor_target.mzi_layer is m.policy.actor.mzi_layer


def test_nothing_to_map_without_hidden_to_hidden_layer():
    m = PhotonicSNNTD3(
        "SpikingMlpPolicy",
        "Pendulum-v1",
        learning_starts=50,
        policy_kwargs=dict(net_arch=dict(pi=[8], qf=[8])),
    )
    cb = MZIMappingCallback(SimulatedChip("paper", 8, "ideal"))
    with pytest.warns(UserWarning, match="no hidden-to-hidden layer"):
        m.learn(60, callback=cb)
    assert m.calibration is None and cb.fired_at == 0


def test_get_and_set_parameters_round_trip_on_the_chip(tmp_path):
    m = model()
    m.learn(150, callback=HybridFineTuneCallback(SimulatedChip("paper", 8, "typical", seed=1), **FAST))
    assert m.hardware_mode == "static"
    params = m.get_parameters()
    software = model()  # the same network, never on a chip: SB3's keys
    assert {k: set(v) for k, v in params.items()} == {k: set(v) for k, v in software.get_parameters().items()}
    states = collect_states(m, "Pendulum-v1", 20)
    with m.software_path():
        expected_software = m.predict(states, deterministic=True)[0]
    expected_chip = m.predict(states, deterministic=True)[0]
    other = model()
    other.map_to_chip(SimulatedChip("paper", 8, "typical", seed=1), install="static", iterations=2)
    other.calibration = m.calibration  # the same chip state, so the chip path must agree too
    other.set_parameters(params)
    assert other.hardware_mode == "static"
    np.testing.assert_array_equal(other.predict(states, deterministic=True)[0], expected_chip)
    with other.software_path():
        np.testing.assert_array_equal(other.predict(states, deterministic=True)[0], expected_software)
    m.save(tmp_path / "m.zip")
    third = model()
    third.map_to_chip(SimulatedChip("paper", 8, "typical", seed=1), install="static", iterations=2)
    third.calibration = m.calibration
    third.set_parameters(str(tmp_path / "m.zip"))
    np.testing.assert_array_equal(third.predict(states, deterministic=True)[0], expected_chip)


@pytest.mark.parametrize("on_chip", [False, True], ids=["software", "on-the-chip"])
def test_set_parameters_keeps_sb3s_exact_match_and_device(on_chip, tmp_path):
    # SB3: a dict that leaves out some of the saved objects is refused unless exact_match=False
    m = model()
    if on_chip:
        m.map_to_chip(SimulatedChip("paper", 8, "typical", seed=1), install="static", iterations=2)
    partial = {"policy": {k: v + 0.5 for k, v in model().get_parameters()["policy"].items()}}
    with pytest.raises(ValueError, match="do not match"):
        m.set_parameters(partial)
    m.set_parameters(partial, exact_match=False)
    assert m.hardware_mode == ("static" if on_chip else None)
    for name, value in m.get_parameters()["policy"].items():
        th.testing.assert_close(value, partial["policy"][name])
    # the device is SB3's too: a zip read onto the meta device has no data to copy into the network
    model().save(tmp_path / "other.zip")
    with pytest.raises(RuntimeError, match="meta"):
        m.set_parameters(str(tmp_path / "other.zip"), device="meta")


class _Recorded(KVWriter):
    def __init__(self) -> None:
        self.dumps: list[dict] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.dumps.append(dict(key_values))


@pytest.mark.parametrize("states_given", [True, False])
def test_the_hardware_eval_callback_logs_the_papers_metric_of_the_chip(states_given):
    # an ideal chip whose programmed voltages drift from the calibrated ones: the live chip and its twin
    # differ, deterministically; no gradient step within learning_starts, so the metric stays put
    m, chip = model(), CountingChip("paper", 8, "ideal", seed=0)
    m.map_to_chip(chip, install="static", iterations=5)
    m.calibration.voltages[:] += 0.5
    states = collect_states(m, "Pendulum-v1", 30)
    writer = _Recorded()
    m.set_logger(Logger(None, [writer]))
    cb = HardwareEvalCallback(gym.make("Pendulum-v1"), eval_freq=30, n_eval_episodes=1,
                              states=states if states_given else None)  # fmt: skip
    chip.measure_calls = 0
    m.learn(60, callback=cb)  # the static chip layer reads no chip: only the metric does
    during, chip.measure_calls = chip.measure_calls, 0
    m.logger.dump(m.num_timesteps)
    expected = hardware_vs_twin(m, states)
    assert during == (2 * chip.measure_calls if states_given else 0)  # computed at each evaluation only
    logged = [d for d in writer.dumps if "eval/hw_vs_twin_pct" in d]
    assert m._n_updates == 0 and expected["mean_pct"] > 0.1 and 0 < expected["spike_flip_fraction"]
    assert sum("eval/mean_reward" in d for d in writer.dumps) == 2  # SB3's evaluations at 30 and 60
    if not states_given:
        assert logged == []
        return
    assert len(logged) == 2
    for d in logged:
        assert d["eval/hw_vs_twin_pct"] == expected["mean_pct"]
        assert d["eval/spike_flip_fraction"] == expected["spike_flip_fraction"]


def test_the_papers_metric_compares_the_live_chip_with_its_software_twin():
    m = model()
    m.learn(120)
    ideal = SimulatedChip("paper", 8, "ideal", seed=0)
    m.map_to_chip(ideal, install="static", iterations=5)
    installed = m.policy.actor.mzi_layer
    states = collect_states(m, "Pendulum-v1", 40)
    exact = hardware_vs_twin(m, states)  # a noiseless chip is its own twin
    assert exact["mean_pct"] == exact["max_pct"] == 0.0 and exact["spike_flip_fraction"] == 0.0
    assert m.policy.actor.mzi_layer is installed and m.hardware_mode == "static"
    m.backend = SimulatedChip("paper", 8, ChipConfig(detector_noise=0.2), seed=0)  # a loud detector
    noisy = hardware_vs_twin(m, states)
    assert noisy["spike_flip_fraction"] > 0 and noisy["max_pct"] > 0


def test_static_layer_adds_the_measured_read_noise_only_in_training():
    n, noise = 16, np.linspace(0.01, 0.1, 16)
    layer = StaticMZILayer(np.eye(n), np.zeros(n), noise)
    x = th.zeros(20_000, n)
    layer.eval()
    assert th.equal(layer(x), th.zeros(20_000, n))  # exact: rollouts, evaluation and the twin
    layer.train()
    spread = layer(x).std(0).numpy()
    assert spread == pytest.approx(noise, rel=0.05)  # std/sqrt(2 * 20000) ~ 0.5 %: 10 sigma
    assert StaticMZILayer(np.eye(n), np.zeros(n), np.zeros(n)).read_noise is None  # a noiseless chip
    # with a digital side the noise is the reading's, before the electronics' gain: spread = gain * noise
    from sb3_photonic_snn.mzi_layers import DigitalSide

    side = DigitalSide(np.full(n, 3.0), np.zeros(n))
    digital = StaticMZILayer(np.eye(n), side.bias, noise, side.gain).train()
    with th.no_grad():
        assert digital(x).std(0).numpy() == pytest.approx(3.0 * noise, rel=0.05)


def test_fast_path_adds_read_noise_to_the_actor_update_not_the_target():
    from sb3_photonic_snn.fast.layers import LinearStep

    m = model(train_with_read_noise=True)  # a typical chip: 16 reads give a nonzero std per output
    m.map_to_chip(SimulatedChip("paper", 8, "typical", seed=0), iterations=5)
    cal = m.calibration
    assert cal.read_noise_std is not None and min(cal.read_noise_std) > 0
    m.install_hardware(m.hardware_layer("static"))
    actor_pass, target_pass = m._fast.actor_passes()
    layer = m.spiking_policy.actor.mzi_layer
    (noisy,) = [s for s in actor_pass.steps if s.weight is layer.equivalent]
    (exact,) = [s for s in target_pass.steps if s.weight is layer.equivalent]
    x = th.zeros(20_000, layer.equivalent.shape[1])
    assert th.equal(exact.forward(x), layer.bias.expand_as(exact.forward(x)))
    spread = (noisy.forward(x) - layer.bias).std(0).numpy()
    assert spread == pytest.approx(np.asarray(cal.read_noise_std), rel=0.05)
    m.train_with_read_noise = False  # the opt-out: an exact static layer
    assert m.hardware_layer("static").read_noise is None
    assert LinearStep(m.hardware_layer("static"), read_noise=True).noise is None


def test_a_run_that_continues_with_read_noise_trains_its_installed_static_layer_with_it():
    from sb3_photonic_snn.pipeline import HardwareConfig
    from sb3_photonic_snn.pipeline.hybrid import chip_settings

    m = model()  # exact fine-tuning, as a checkpoint of such a run loads
    m.map_to_chip(SimulatedChip("paper", 8, "typical", seed=0), iterations=5)
    m.install_hardware(m.hardware_layer("static"))
    assert m.spiking_policy.actor.mzi_layer.read_noise is None
    chip_settings(m, HardwareConfig.parse({"finetune_steps": 10, "read_noise": True}))  # -i with it on
    noise = m.spiking_policy.actor.mzi_layer.read_noise
    assert noise is not None and noise.numpy() == pytest.approx(m.calibration.read_noise_std, rel=1e-6)
    chip_settings(m, HardwareConfig.parse({"finetune_steps": 10, "read_noise": False}))
    assert m.spiking_policy.actor.mzi_layer.read_noise is None


def test_threshold_margin_hinges_the_chip_fed_membranes_on_the_measured_noise(tmp_path):
    m = model(threshold_margin=0.5)
    m.learn(300)  # software: no chip layer, no hinge
    assert m._fast.actor_passes()[0].margins == ()
    m.map_to_chip(SimulatedChip("paper", 8, "typical", seed=0), iterations=5)
    m.install_hardware(m.hardware_layer("static"))
    (margin,) = m._fast.actor_passes()[0].margins
    actor = m.spiking_policy.actor
    beta, T = actor.neurons[actor.mzi_index].config.beta, actor.time_steps
    growth = np.sqrt(np.cumsum([beta ** (2 * k) for k in range(T)]))  # noise summed in the membrane
    expected = 3 * growth[:, None] * np.asarray(m.calibration.read_noise_std)[None, :]
    assert margin.layer == actor.mzi_index and margin.weight == 0.5
    np.testing.assert_allclose(margin.width[:, 0, :], expected, rtol=1e-6)
    m.learn(200, reset_num_timesteps=False)
    assert 0 <= m.logger.name_to_value.get("train/margin_band_fraction", -1) <= 1
    m.save(tmp_path / "m.zip")
    assert PhotonicSNNTD3.load(tmp_path / "m.zip").threshold_margin == 0.5
    m.threshold_margin = 2.0  # a new weight: the pass is rebuilt with it
    assert [g.weight for g in m._fast.actor_passes()[0].margins] == [2.0]
    m.threshold_margin = 0.0  # switched off: the pass is rebuilt without it
    assert m._fast.actor_passes()[0].margins == ()
    m.threshold_margin = 0.5
    m.calibration = dataclasses.replace(m.calibration, read_noise_std=None)  # one reading: no std
    with pytest.raises(ValueError, match="calibration reads > 1"):
        m.train(1, 8)
    slow = model(threshold_margin=0.5, fast=False)
    slow.calibration, slow.hardware_mode = m.calibration, "static"
    with pytest.raises(ValueError, match="threshold_margin is computed by the fast path"):
        slow.train(1, 8)


def test_mapping_a_trained_phase_layer_keeps_its_bias_and_the_file_acts_the_same(tmp_path):
    # after hardware-aware training the software layer's bias is the one from before training: the chip
    # layer must take the trained phase layer's, so that the model on the chip is the trained network and
    # the saved file (whose software layer gets the phase layer's values) acts the same
    m = model()
    m.enable_hardware_aware("paper")
    m.learn(300)
    trained_bias = m.policy.actor.mzi_layer.bias.detach().clone()
    stale = m.spiking_policy.mzi_layer_weight()[1]
    assert (trained_bias - stale).abs().max() > 1e-3  # training moved it
    m.map_to_chip(SimulatedChip("paper", 8, "typical", seed=0), install="static", **FAST)
    np.testing.assert_allclose(m.policy.actor.mzi_layer.bias.numpy(), trained_bias.numpy(), rtol=1e-6)
    m.save(tmp_path / "m.zip")
    states = np.random.default_rng(0).uniform(-1, 1, (64, 3)).astype(np.float32)
    loaded = PhotonicSNNTD3.load(tmp_path / "m.zip")
    np.testing.assert_array_equal(loaded.predict(states, True)[0], m.predict(states, True)[0])


def test_a_phase_layer_starts_the_mapping_from_its_phases_unless_the_settings_name_a_start():
    from sb3_photonic_snn.mzi_layers import phase_start

    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    phases = np.random.default_rng(0).uniform(0, 2 * np.pi, chip.n_controls)
    layer = PhaseMZILayer(chip.topology, phases, 1.0, np.zeros(4))
    programmed = phase_start(layer, chip, {"iterations": 5})  # the cheapest equivalent heater setting
    ideal = chip.topology.ideal_matrix
    started = ideal(th.as_tensor(chip.phase_law.phase(programmed["init"])))
    np.testing.assert_allclose(started.numpy(), ideal(th.as_tensor(phases)).numpy(), atol=1e-9)
    named = {"iterations": 5, "init": "random"}
    assert phase_start(layer, chip, named) == named

    # a backend with a phase law and no topology (a lab driver's): the trained phases programmed as they are
    np.testing.assert_array_equal(
        phase_start(layer, PhaseLawOnly(chip.phase_law), {})["init"], chip.phase_law.voltage_for(phases, 0.0)
    )
    # with the lab's own offset table: the start voltages through it, and the table kept for the calibration
    table = np.random.default_rng(1).uniform(-0.5, 0.5, chip.n_controls)
    with_table = phase_start(layer, PhaseLawOnly(chip.phase_law), {"offsets": table})
    np.testing.assert_array_equal(with_table["init"], chip.phase_law.voltage_for(phases, table))
    assert with_table["offsets"] is table
    # the layer keeps its gain in double precision, as its phases
    assert layer.log_gain.dtype == layer.phases.dtype == th.float64
    assert float(PhaseMZILayer(chip.topology, phases, 1.7, np.zeros(4)).log_gain.exp()) == pytest.approx(
        1.7, rel=1e-14
    )


# --- the callbacks' defaults, boundaries and refusals ------------------------------------------------------


class _Acts(_AtStep):
    """An ``_AtStep`` that records the step of each of its actions."""

    def __init__(self, at_step: int) -> None:
        super().__init__(at_step)
        self.acts: list[int] = []

    def _act(self) -> None:
        self.acts.append(self.num_timesteps)


def test_at_step_acts_once_on_the_first_step_that_reaches_it():
    # the module's docstring: at_step counts environment steps of this learn(), 0 acts at training start;
    # with two envs the count moves by 2, so an odd at_step is first reached one step past it
    from stable_baselines3.common.env_util import make_vec_env

    m = model()
    for at_step, expected in ((0, [0]), (1, [1]), (3, [3])):
        cb = _Acts(at_step)
        m.learn(5, callback=cb)
        assert cb.acts == expected and cb.fired_at == expected[0]
    two = PhotonicSNNTD3("SpikingMlpPolicy", make_vec_env("Pendulum-v1", n_envs=2, seed=0), policy_kwargs=KW)
    for at_step, expected in ((3, [4]), (2, [2])):
        cb = _Acts(at_step)
        two.learn(10, callback=cb)
        assert cb.acts == expected


def test_a_hardware_callback_on_another_algorithm_names_what_it_needs():
    from stable_baselines3 import TD3

    sb3 = TD3("MlpPolicy", "Pendulum-v1", learning_starts=100, policy_kwargs=dict(net_arch=[8, 8]))
    for cb in (MZIMappingCallback(SimulatedChip("paper", 8, "ideal"), **FAST), HardwareSwapCallback()):
        with pytest.raises(ValueError, match="needs a PhotonicSNNTD3 model, got TD3"):
            sb3.learn(2, callback=cb)


def test_the_mapping_callback_probes_256_replay_states_by_default_or_as_many_as_asked():
    # probe='data' sends each probe state's T spike vectors (time_steps=2): the start's measurement
    # count is 2 * probe_states (the docstring's default: 256), for the callback as for map_to_chip
    m = model()
    chip = SimulatedChip("paper", 8, "ideal")
    default = MZIMappingCallback(chip, at_step=2, probe="data", iterations=1)
    m.learn(3, callback=default)
    assert default.result.measurements_history[0] == 2 * 256
    few = MZIMappingCallback(chip, at_step=2, probe="data", iterations=1, probe_states=5)
    m.learn(3, callback=few)
    assert few.result.measurements_history[0] == 2 * 5
    # the hybrid callback hands its settings, probe_states among them, to its mapping
    hybrid = HybridFineTuneCallback(chip, at_step=2, probe="data", iterations=1, probe_states=3)
    m.learn(3, callback=hybrid)
    assert hybrid.result.measurements_history[0] == 2 * 3 and hybrid.result.settings["iterations"] == 1


def test_the_mapping_callback_checks_its_settings_and_chip_at_learn_start_without_measuring():
    m = model()
    bad = [
        (dict(bogus=1), "unknown calibration setting"),
        (dict(probe_states=0), "probe_states must be an int >= 1"),
        (dict(iterations=0), "iterations must be an int >= 1"),
        (dict(min_cosine=1.0), r"min_cosine must be None or a number in \[-1, 1\)"),
    ]
    for kwargs, message in bad:
        with pytest.raises(ValueError, match=message):
            m.learn(60, callback=MZIMappingCallback(SimulatedChip("paper", 8, "ideal"), at_step=50, **kwargs))
        assert m.num_timesteps == 0  # refused before the first step
    from sb3_photonic_snn.photonics import BackendError

    with pytest.raises(BackendError, match="lacks protocol member"):
        m.learn(60, callback=MZIMappingCallback(object(), at_step=50))
    chip = CountingChip("paper", 8, "ideal")
    m.learn(5, callback=MZIMappingCallback(chip, at_step=1000))  # the check reads no chip
    assert chip.measure_calls == 0


def test_the_swap_and_hybrid_callbacks_default_to_static_at_training_start_and_refuse_other_modes():
    m = model()
    m.map_to_chip(SimulatedChip("paper", 8, "ideal"), iterations=2)
    swap = HardwareSwapCallback()  # the docstring: mode 'static', at_step 0 (training start)
    m.learn(1, callback=swap)
    assert swap.fired_at == 0 and m.hardware_mode == "static"
    assert isinstance(m.policy.actor.mzi_layer, StaticMZILayer)
    hybrid = HybridFineTuneCallback(SimulatedChip("paper", 8, "ideal"), iterations=2)
    m.learn(3, callback=hybrid)
    assert hybrid.mapping.fired_at == hybrid.swap.fired_at == 0  # training start
    assert m.hardware_mode == "static" and m.calibration is hybrid.result
    assert HardwareSwapCallback("live").mode == "live"
    for bad in ("phase", "Static", None):
        with pytest.raises(ValueError, match="mode must be 'static' or 'live'"):
            HardwareSwapCallback(bad)
        with pytest.raises(ValueError, match="mode must be 'static' or 'live'"):
            HybridFineTuneCallback(SimulatedChip("paper", 8, "ideal"), mode=bad)


def _on_svd_chip(shift: float = 0.0) -> tuple[PhotonicSNNTD3, SimulatedChip]:
    """A model whose MZI layer is on an ideal SVD chip (cosine 1), its calibrated voltages moved by
    ``shift`` times a fixed normal draw (0.1: a cosine of 0.973, 0.2: 0.899)."""
    m, chip = model(), SimulatedChip("svd", 8, "ideal", seed=0)
    m.map_to_chip(chip, install="static", iterations=2, init="model")
    moved = m.calibration.voltages + shift * np.random.default_rng(1).standard_normal(chip.n_controls)
    m.calibration = dataclasses.replace(m.calibration, voltages=moved)
    return m, chip


def test_recalibration_keeps_a_cosine_at_its_threshold_of_0_95_by_default():
    # the docstring: it re-calibrates when the cosine drops *below* threshold (default 0.95)
    m, _ = _on_svd_chip(0.1)
    before = m.calibration
    default = RecalibrationCallback(every=5, iterations=2)
    m.learn(5, callback=default, reset_num_timesteps=False)
    cosine = default.last_cosine
    assert 0.95 < cosine < 0.99 and default.recalibrations == 0 and m.calibration is before
    at = RecalibrationCallback(every=5, threshold=cosine, iterations=2)  # equal: kept
    m.learn(5, callback=at, reset_num_timesteps=False)
    assert at.last_cosine == cosine and at.recalibrations == 0
    above = RecalibrationCallback(every=5, threshold=np.nextafter(cosine, 2.0), iterations=2)
    m.learn(5, callback=above, reset_num_timesteps=False)
    assert above.recalibrations == 1 and m.calibration is not before
    m, _ = _on_svd_chip(0.2)
    default = RecalibrationCallback(every=5, iterations=2)
    m.learn(5, callback=default, reset_num_timesteps=False)
    assert default.last_cosine < 0.95 and default.recalibrations == 1


@pytest.mark.heavy
def test_recalibration_runs_200_spgd_iterations_from_the_present_voltages_unless_told():
    # the docstring: default 200 SPGD iterations; cosine_history holds the start and one per iteration,
    # and the start is the present voltages (the cosine the check just measured, not a fresh random start)
    for kwargs, iterations in ((dict(), 200), (dict(iterations=3), 3)):
        m, _ = _on_svd_chip(0.2)
        recal = RecalibrationCallback(every=5, threshold=1.01, **kwargs)
        m.learn(5, callback=recal, reset_num_timesteps=False)
        assert recal.recalibrations == 1 and m.calibration.settings["iterations"] == iterations
        assert len(m.calibration.cosine_history) == iterations + 1
        assert m.calibration.cosine_history[0] == pytest.approx(recal.last_cosine, abs=1e-9)


def test_recalibration_refuses_a_period_under_one_and_bad_settings_at_construction():
    for bad in (0, -1):
        with pytest.raises(ValueError, match="every must be >= 1"):
            RecalibrationCallback(every=bad)
    with pytest.raises(ValueError, match="unknown calibration setting"):
        RecalibrationCallback(every=5, bogus=1)
    with pytest.raises(ValueError, match="iterations must be an int >= 1"):
        RecalibrationCallback(every=5, iterations=0)
    RecalibrationCallback(every=5, newton=2)  # Newton steps need a programmed start: the present voltages
    checked_at = []

    class Spy(RecalibrationCallback):
        def _check(self, model):
            checked_at.append(self.num_timesteps)
            super()._check(model)

    m, _ = _on_svd_chip()
    m.learn(3, callback=Spy(every=1, threshold=-1.0), reset_num_timesteps=False)  # every=1: each step
    assert checked_at == [1, 2, 3]


def test_recalibration_leaves_a_model_without_both_a_chip_and_a_calibration_alone():
    from stable_baselines3 import TD3

    sb3 = TD3("MlpPolicy", "Pendulum-v1", learning_starts=100, policy_kwargs=dict(net_arch=[8, 8]))
    unmapped = model()
    chip_only = model()
    chip_only.backend = SimulatedChip("paper", 8, "ideal")
    calibration_only, _ = _on_svd_chip()
    calibration_only.backend = None
    for m in (sb3, unmapped, chip_only, calibration_only):
        recal = RecalibrationCallback(every=1, threshold=1.01, iterations=2)
        m.learn(3, callback=recal)
        assert recal.last_cosine is None and recal.recalibrations == 0


@pytest.mark.heavy
def test_recalibration_puts_back_what_the_slot_held():
    # a mapped layer left in software stays in software, a live layer comes back live on the new setting,
    # a phase layer (hardware-aware training) stays
    m, _ = _on_svd_chip(0.2)
    m.remove_hardware()
    recal = RecalibrationCallback(every=5, threshold=1.01, iterations=2)
    m.learn(5, callback=recal, reset_num_timesteps=False)
    assert recal.recalibrations == 1 and m.hardware_mode is None
    assert isinstance(m.policy.actor.mzi_layer, th.nn.Linear)
    m.install_hardware(m.hardware_layer("live"))
    before = m.calibration
    m.learn(
        5, callback=RecalibrationCallback(every=5, threshold=1.01, iterations=2), reset_num_timesteps=False
    )
    layer = m.policy.actor.mzi_layer
    assert m.calibration is not before and m.hardware_mode == "live" and isinstance(layer, LiveMZILayer)
    th.testing.assert_close(
        layer.equivalent, th.as_tensor(m.calibration.equivalent, dtype=layer.equivalent.dtype)
    )
    phase = model()
    trained = phase.enable_hardware_aware("paper")
    phase.map_to_chip(SimulatedChip("paper", 8, "ideal"), iterations=2)
    recal = RecalibrationCallback(every=5, threshold=1.01, iterations=2)
    phase.learn(5, callback=recal, reset_num_timesteps=False)
    assert recal.recalibrations == 1 and phase.hardware_mode == "phase"
    assert phase.policy.actor.mzi_layer is trained


def test_the_hardware_eval_metric_is_written_with_sb3s_evaluations_on_a_chip_layer_only():
    # SB3's rule: an evaluation every eval_freq calls, none for eval_freq 0, each dumped at its step; the
    # paper's metric goes into that dump, and needs a static or live layer on a backend (a mapped layer
    # left in software has no chip path to compare)
    from stable_baselines3 import TD3

    class Stepped(KVWriter):
        def __init__(self) -> None:
            self.rows: list[tuple[int, dict]] = []

        def write(self, key_values, key_excluded, step=0) -> None:
            self.rows.append((step, dict(key_values)))

    m, chip = model(), CountingChip("paper", 8, "ideal", seed=0)
    m.map_to_chip(chip, iterations=2)
    states = np.random.default_rng(0).uniform(-1, 1, (8, 3)).astype(np.float32)

    def run(algo, eval_freq: int) -> tuple[list[int], list[int]]:
        """The steps of SB3's evaluations in two steps, and of the dumps with the paper's metric."""
        writer = Stepped()
        algo.set_logger(Logger(None, [writer]))
        cb = HardwareEvalCallback(
            gym.make("Pendulum-v1"), eval_freq=eval_freq, n_eval_episodes=1, states=states
        )
        algo.learn(2, callback=cb, reset_num_timesteps=False)
        algo.logger.dump(algo.num_timesteps)  # whatever is left
        evaluations = [step for step, d in writer.rows if "eval/mean_reward" in d]
        return evaluations, [step for step, d in writer.rows if "eval/hw_vs_twin_pct" in d]

    chip.measure_calls = 0
    assert run(m, 1) == ([1, 2], []) and chip.measure_calls == 0  # mapped, not on the chip
    m.install_hardware(m.hardware_layer("static"))
    assert run(m, 1) == ([3, 4], [3, 4]) and chip.measure_calls > 0
    chip.measure_calls = 0
    assert run(m, 0) == ([], []) and chip.measure_calls == 0
    sb3 = TD3("MlpPolicy", "Pendulum-v1", learning_starts=100, policy_kwargs=dict(net_arch=[8, 8]))
    assert run(sb3, 1) == ([1, 2], [])  # SB3's own model: SB3's evaluation alone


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


def test_a_failed_calibration_is_never_installed():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, policy_kwargs=KW, seed=0)
    with pytest.raises(CalibrationFailed, match="non-finite readings") as info:
        model.map_to_chip(BrokenReadingsChip("nan", "paper", 8, "ideal"), install="static", iterations=3)
    assert np.isnan(info.value.result.cosine)
    assert model.calibration is None and model.backend is None and model.hardware_mode is None
    with pytest.raises(CalibrationFailed, match="non-finite readings"):
        model.learn(
            60, callback=HybridFineTuneCallback(BrokenReadingsChip("nan", "paper", 8, "ideal"), iterations=3)
        )
    assert isinstance(model.policy.actor.mzi_layer, nn.Linear) and model.hardware_mode is None


def test_an_all_zero_chip_is_never_installed():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, policy_kwargs=KW, seed=0)
    with pytest.raises(CalibrationFailed, match="all-zero matrix"):
        model.map_to_chip(BrokenReadingsChip("zero", "paper", 8, "ideal"), install="static", iterations=3)
    assert model.hardware_mode is None and model.calibration is None


def test_a_calibration_below_the_threshold_is_refused():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, policy_kwargs=KW, seed=0)
    chip = SimulatedChip("paper", 8, "typical", seed=0)
    with pytest.raises(CalibrationFailed, match=r"reached cosine 0\.\d+, not above the required 0\.999"):
        model.map_to_chip(chip, install="static", iterations=2, min_cosine=0.999)
    assert model.calibration is None and model.hardware_mode is None
    result = model.map_to_chip(chip, install="static", iterations=2)  # no threshold by default
    assert model.calibration is result and model.hardware_mode == "static"


def test_calibration_and_callbacks_check_the_backend_first():
    with pytest.raises(BackendError, match="set_voltages accepted"):
        spgd_calibrate(ClampingBackend(), np.eye(4), iterations=2)
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, policy_kwargs=KW, seed=0)
    with pytest.raises(BackendError, match="set_voltages accepted"):
        model.learn(10, callback=HybridFineTuneCallback(ClampingBackend(8), at_step=5, iterations=2))
    assert model.num_timesteps == 0  # refused before the first step
