"""Values worked out by hand for the behaviours a one-line bug would change without making anything
crash: thresholds, resets, default constants, physics factors and metric normalizations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_photonic_snn.evaluation import deviation_stats
from sb3_photonic_snn.mzi_layers import LiveMZILayer, StaticMZILayer
from sb3_photonic_snn.photonics import ChipConfig, EnergySpec, SimulatedChip, estimate
from sb3_photonic_snn.snn import LIF, LIFConfig, PopulationEncoder, spike, surrogate_derivative


@pytest.mark.parametrize("v_reset", [0.0, None], ids=["hard-reset", "soft-reset"])
def test_an_input_exactly_at_threshold_spikes(v_reset):
    config = LIFConfig(v_threshold=1.0, v_reset=v_reset)
    assert LIF(config)(th.full((1, 1), 1.0), time_steps=1).item() == 1.0
    assert LIF(config)(th.full((1, 1), 0.999), time_steps=1).item() == 0.0


def test_soft_reset_subtracts_the_threshold_and_hard_reset_sets_v_reset():
    # beta = 1 - 1/2; soft reset, threshold 0.5, current 0.45 every step:
    # v1 = 0.45; v2 = 0.675 -> spike, 0.175; v3 = 0.5375 -> spike, 0.0375; v4 = 0.46875
    soft = LIFConfig(tau_mem=2.0, v_threshold=0.5, v_reset=None)
    assert LIF(soft)(th.full((1, 1), 0.45), time_steps=4).flatten().tolist() == [0, 1, 1, 0]
    # hard reset to 0.3 (also the resting potential), tau 4 (beta 0.75), threshold 1, current 0.5:
    # v1 = 0.725; v2 = 1.04375 -> spike, 0.3; v3 = 0.725; v4 = 1.04375 -> spike; v5 = 0.725
    hard = LIFConfig(tau_mem=4.0, v_threshold=1.0, v_reset=0.3)
    assert LIF(hard)(th.full((1, 1), 0.5), time_steps=5).flatten().tolist() == [0, 1, 0, 1, 0]


def test_the_default_surrogate_is_atan_with_alpha_2():
    config = LIFConfig()
    assert config.surrogate == "atan" and config.surrogate_alpha == 2.0
    got = surrogate_derivative(np.array([0.0, 0.5]), config)
    np.testing.assert_allclose(got, [1.0, 1.0 / (1.0 + (math.pi / 2) ** 2)], rtol=1e-12)
    x = th.tensor([0.0, 0.5], dtype=th.float64, requires_grad=True)  # spike's own default: the same
    spike(x).sum().backward()
    np.testing.assert_allclose(x.grad.numpy(), [1.0, 1.0 / (1.0 + (math.pi / 2) ** 2)], rtol=1e-12)


def test_population_encoder_fields_are_one_centre_spacing_wide():
    encoder = PopulationEncoder(obs_dim=1, pop_size=3, value_range=3.0)  # centres -3, 0, 3; sigma 3
    got = encoder(th.zeros(1, 1)).flatten().tolist()
    assert got == pytest.approx([math.exp(-0.5), 1.0, math.exp(-0.5)], rel=1e-6)
    # a range of 0 puts every centre at 0 with sigma 0: refused, as a population of one is
    with pytest.raises(ValueError, match=r"pop_range must be > 0, got 0.0"):
        PopulationEncoder(obs_dim=1, pop_size=3, value_range=0.0)
    with pytest.raises(ValueError, match=r"pop_size must be >= 2, got 1"):
        PopulationEncoder(obs_dim=1, pop_size=1)
    # the edges: two fields, the smallest range
    assert PopulationEncoder(obs_dim=1, pop_size=2, value_range=1e-6).sigma == pytest.approx(2e-6)


def test_insertion_loss_is_an_amplitude_factor_per_component():
    """svd topology at N=2: every path crosses one MZI of each mesh and one attenuator, so the loss
    scales the whole matrix by 10^(-3 L / 20)."""
    ideal = SimulatedChip("svd", 2, ChipConfig(), seed=0)
    lossy = SimulatedChip("svd", 2, ChipConfig(loss_db_per_mzi=0.1), seed=0)
    v = np.full(ideal.n_controls, 3.0)
    for chip in (ideal, lossy):
        chip.set_voltages(v)
    ratio = lossy.measure(np.eye(2)) / ideal.measure(np.eye(2))
    np.testing.assert_allclose(ratio, 10 ** (-3 * 0.1 / 20), rtol=1e-10)


def test_drift_is_a_random_walk_whose_step_grows_with_the_root_of_the_inputs():
    chip = SimulatedChip("paper", 16, ChipConfig(drift_std=0.01), seed=0)
    before = chip.offsets.copy()
    chip.measure(np.eye(16).repeat(25, 0))  # 400 input vectors in one call: std 0.01 * sqrt(400) = 0.2
    change = chip.offsets - before
    assert 0.2 * 0.85 < change.std() < 0.2 * 1.15  # 152 controls: about 6 % sampling error


def test_adc_readings_sit_on_the_quantization_grid():
    """Step = 2 * full scale / (2^bits - 1), full scale = sqrt(N) * max|x| (the auto-ranging amplifier)."""
    chip = SimulatedChip("paper", 4, ChipConfig(adc_bits=4), seed=0)
    chip.set_voltages(np.full(chip.n_controls, 2.0))
    x = np.random.default_rng(0).uniform(-0.5, 0.5, (64, 4))
    y = chip.measure(x)
    step = 2 * math.sqrt(4) * np.abs(x).max() / (2**4 - 1)
    levels = y / step
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-9)
    assert len(np.unique(np.round(levels))) > 4 and (np.abs(np.round(levels)) % 2 == 1).any()


def test_the_live_layer_applies_the_calibration_gain():
    chip = SimulatedChip("paper", 4, "ideal", seed=0)
    chip.set_voltages(np.full(chip.n_controls, 2.5))
    measured = chip.measure(np.eye(4)).T
    gain = 3.7  # the electronic gain that scales the passive chip up to the target
    equivalent, bias = gain * measured, np.array([0.1, -0.2, 0.3, 0.0])
    x = th.rand(5, 4)
    live = LiveMZILayer(chip, gain, equivalent, bias)(x)
    static = StaticMZILayer(equivalent, bias)(x)
    th.testing.assert_close(live, static, rtol=1e-5, atol=1e-5)
    th.testing.assert_close(
        static, x @ th.as_tensor(equivalent, dtype=th.float32).T + th.as_tensor(bias).float()
    )


def test_action_deviation_is_in_percent_of_the_action_range():
    space = spaces.Box(-2.0, 2.0, (1,), np.float32)
    stats = deviation_stats(np.array([[1.0], [0.0]]), np.array([[0.0], [0.0]]), space)
    assert stats == pytest.approx({"mean_pct": 12.5, "p95_pct": 23.75, "max_pct": 25.0})


def test_energy_per_op_is_total_power_over_ops_per_second():
    e = estimate(EnergySpec.preset("paper"))
    ops_per_s = 2 * 16**2 * EnergySpec.preset("paper").modulation_rate_hz
    assert e["throughput_tops"] == pytest.approx(ops_per_s / 1e12)
    assert e["energy_per_op_pj"] == pytest.approx(e["power_w"]["total_w"] / ops_per_s * 1e12)
    assert e["tops_per_w"] == pytest.approx(1.39, abs=0.01)  # the paper's chip
