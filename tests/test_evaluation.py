"""The evaluation's metrics against the same quantities by hand: episode endings (lengths and falls,
episodes ended before the time limit), the chip layer's output error per channel, the states of a deployed
rollout and the action deviation in percent of the action range."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.evaluation import (
    collect_states,
    compare_rewards,
    deviation_stats,
    episode_rewards,
    layer_output_error,
)
from sb3_photonic_snn.mzi_layers import StaticMZILayer
from sb3_photonic_snn.photonics import SimulatedChip

KW = dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16]))
SMALL = dict(net_arch=dict(pi=[8, 8], qf=[16, 16]))


def _by_hand(model: PhotonicSNNTD3, env_id: str, n: int, seed: int) -> tuple[list[int], int]:
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    lengths, falls, steps = [], 0, 0
    while len(lengths) < n:
        obs, _, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
        steps += 1
        if terminated or truncated:
            lengths.append(steps)
            falls += int(terminated)
            steps = 0
            obs, _ = env.reset()
    return lengths, falls


def test_a_falling_hopper_counts_its_falls_and_pendulum_never_falls():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Hopper-v4", policy_kwargs=KW, seed=0)  # untrained: it falls
    got = episode_rewards(model, "Hopper-v4", 3, seed=0)
    lengths, falls = _by_hand(model, "Hopper-v4", 3, seed=0)
    assert got["lengths"] == lengths and got["falls"] == falls == 3
    assert max(lengths) < 1000
    pendulum = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=KW, seed=0)
    got = episode_rewards(pendulum, "Pendulum-v1", 2, seed=0)
    assert got["lengths"] == [200, 200] and got["falls"] == 0
    assert np.isclose(got["mean"], np.mean(got["episodes"]))


def test_a_vec_env_counts_its_falls_and_states_come_back_float32():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Hopper-v4", policy_kwargs=KW, seed=0)  # untrained: it falls
    vec = DummyVecEnv([lambda: Monitor(gym.make("Hopper-v4"))])  # the time limit sits inside the VecEnv
    got = episode_rewards(model, vec, 3, seed=0)
    lengths, falls = _by_hand(model, "Hopper-v4", 3, seed=0)
    assert got["lengths"] == lengths and got["falls"] == falls == 3
    states = collect_states(model, "Hopper-v4", 5, seed=0)  # MuJoCo observes in float64
    env = gym.make("Hopper-v4")
    first, _ = env.reset(seed=0)
    assert first.dtype == np.float64 and states.dtype == np.float32
    np.testing.assert_array_equal(states[0], first.astype(np.float32))


@pytest.mark.heavy
def test_compare_rewards_runs_both_paths_on_the_same_seeded_episodes():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=KW, seed=0)
    model.map_to_chip(SimulatedChip("paper", 8, "typical", seed=1), install="static", iterations=3)
    got = compare_rewards(model, "Pendulum-v1", seed=3)
    assert len(got["software"]["episodes"]) == len(got["hardware"]["episodes"]) == 10  # the default count
    assert got["hardware"]["episodes"] == episode_rewards(model, "Pendulum-v1", 10, seed=3)["episodes"]
    with model.software_path():
        assert got["software"]["episodes"] == episode_rewards(model, "Pendulum-v1", 10, seed=3)["episodes"]
    assert got["hardware"]["episodes"] != episode_rewards(model, "Pendulum-v1", 10, seed=0)["episodes"]


def test_the_papers_metric_is_measured_on_the_states_the_live_chip_policy_visits():
    from sb3_photonic_snn.evaluation import chip_in_slot, deployed_states, hardware_vs_twin, paper_metric

    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=KW, learning_starts=20, seed=0)
    model.learn(40)
    chip = SimulatedChip("paper", 8, "ideal", seed=1)  # exact readings: two live walks are the same walk
    model.map_to_chip(chip, install="static", iterations=5, seed=0)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=4)
    visited = []
    with chip_in_slot(model, "live"):  # by hand: the deployed policy, its chip live
        for _ in range(60):
            visited.append(obs.astype(np.float32))
            obs, _, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
            if terminated or truncated:
                obs, _ = env.reset()
    backend = model.backend
    before = backend.n_measurements
    states = deployed_states(model, "Pendulum-v1", 60, seed=4)
    assert backend.n_measurements - before >= 60  # each step measured on the chip
    np.testing.assert_array_equal(states, np.stack(visited))
    before = backend.n_measurements
    collect_states(model, "Pendulum-v1", 60, seed=4)  # the software path: the chip is not read
    assert backend.n_measurements == before
    got = paper_metric(model, "Pendulum-v1", n=60, seed=4)
    label = "visited by the deployed policy (its chip live)"
    assert got == {**hardware_vs_twin(model, states), "states": label, "seed": 4}
    assert model.hardware_mode == "static"  # put back as it was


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


def test_action_deviation_is_in_percent_of_the_action_range():
    space = spaces.Box(-2.0, 2.0, (1,), np.float32)
    stats = deviation_stats(np.array([[1.0], [0.0]]), np.array([[0.0], [0.0]]), space)
    assert stats == pytest.approx({"mean_pct": 12.5, "p95_pct": 23.75, "max_pct": 25.0})
