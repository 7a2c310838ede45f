"""Episode endings in the evaluation: lengths and falls (episodes ended before the time limit) against
the same episodes stepped by hand."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.evaluation import collect_states, compare_rewards, episode_rewards
from sb3_photonic_snn.photonics import SimulatedChip

KW = dict(time_steps=1, net_arch=dict(pi=[8, 8], qf=[16, 16]))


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
