"""Whatever SB3's TD3 accepts trains with SB3's math: on the fast path where it applies, through SB3's
own ``train`` where it does not.  The references are SB3's own TD3 on the same weights and batches."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.logger import configure
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_photonic_snn import PhotonicSNNTD3, SpaceError, SpikingTD3Policy

SIZES = dict(net_arch=dict(pi=[16, 16], qf=[32, 32]))


class SpaceEnv(gym.Env):
    """Random observations from any space; reward -|a|^2; episodes of 20 steps."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space
        self.t = 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        reward = -float(np.sum(np.square(action)))
        return self.observation_space.sample(), reward, False, self.t >= 20, {}


def _train_both(ours, ref, batch, tmp_path, monkeypatch):
    from sb3_photonic_snn.fast import kernels

    ref.policy.load_state_dict(ours.policy.state_dict())
    # copies: load_state_dict may share the moment tensors, and both models step them in place
    ref.actor.optimizer.load_state_dict(copy.deepcopy(ours.actor.optimizer.state_dict()))
    ref.critic.optimizer.load_state_dict(copy.deepcopy(ours.critic.optimizer.state_dict()))
    ref._n_updates = ours._n_updates  # the same phase of the policy delay
    monkeypatch.setattr(kernels, "sample", lambda *a, **k: None)
    for model in (ours, ref):
        model.replay_buffer.sample = lambda *a, **k: batch
        model.set_logger(configure(str(tmp_path), []))
        th.manual_seed(5)
        model.train(gradient_steps=4, batch_size=len(batch.observations))
    for (name, p), (_, q) in zip(
        ours.policy.state_dict().items(), ref.policy.state_dict().items(), strict=True
    ):
        th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6, msg=name)


def _pendulum_batch(n: int, g: th.Generator, discounts: th.Tensor | None = None) -> ReplayBufferSamples:
    """A fixed batch of Pendulum-shaped transitions, 10 % of them terminal."""
    obs, actions = th.randn(n, 3, generator=g), th.rand(n, 1, generator=g) * 2 - 1
    next_obs, dones = th.randn(n, 3, generator=g), (th.rand(n, 1, generator=g) < 0.1).float()
    return ReplayBufferSamples(obs, actions, next_obs, dones, th.randn(n, 1, generator=g), discounts)


def test_n_step_returns_use_the_buffers_discounts(tmp_path, monkeypatch):
    kw = dict(policy_kwargs=SIZES, seed=0, learning_starts=0, n_steps=3)
    ours = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", **kw)
    ref = TD3(SpikingTD3Policy, "Pendulum-v1", **kw)
    assert ours._fast.ok  # the fast update runs, with the per-sample discounts
    g = th.Generator().manual_seed(0)
    discounts = 0.99 ** th.randint(1, 4, (64, 1), generator=g).float()  # 1 to 3 steps before the end
    _train_both(ours, ref, _pendulum_batch(64, g, discounts), tmp_path, monkeypatch)


OBSERVATIONS = {
    "discrete": spaces.Discrete(5),
    "multi-discrete": spaces.MultiDiscrete([3, 4]),
    "multi-binary": spaces.MultiBinary(4),
    "image": spaces.Box(0, 255, (36, 36, 1), np.uint8),
    "box-2d": spaces.Box(-1, 1, (2, 3), np.float32),
}


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.heavy) if n == "image" else n for n in OBSERVATIONS]
)
@pytest.mark.parametrize("policy", ["MlpPolicy", "SpikingMlpPolicy"])
def test_every_observation_space_trains_as_sb3_does(name, policy, tmp_path, monkeypatch):
    obs_space = OBSERVATIONS[name]
    env = SpaceEnv(obs_space, spaces.Box(-2, 2, (2,), np.float32))
    kw = dict(policy_kwargs=SIZES, seed=0, learning_starts=0, buffer_size=500)
    if name == "image":
        kw["policy_kwargs"] = dict(SIZES, normalize_images=True)
        if policy == "MlpPolicy":
            policy = "CnnPolicy"
            kw["policy_kwargs"] = dict(net_arch=SIZES["net_arch"])
    ours = PhotonicSNNTD3(policy, env, **kw)
    ours.learn(60)  # the rollout and the update both run on this space
    ref = TD3(type(ours.policy), env, **kw)
    assert ours._fast.ok == (name == "box-2d")  # preprocessed observations go through SB3's train
    replay = ours.replay_buffer
    replay.sample = type(replay).sample.__get__(replay)
    np.random.seed(3)
    batch = replay.sample(32)
    _train_both(ours, ref, batch, tmp_path, monkeypatch)


@pytest.mark.parametrize("policy", ["MlpPolicy", "SpikingMlpPolicy"])
def test_multi_dimensional_box_actions(policy):
    env = SpaceEnv(spaces.Box(-1, 1, (3,), np.float32), spaces.Box(-2, 2, (2, 2), np.float32))
    model = PhotonicSNNTD3(policy, env, policy_kwargs=SIZES, seed=0, learning_starts=10, buffer_size=500)
    model.learn(40)
    assert model.replay_buffer.actions.shape[1:] == (1, 4)
    model._last_obs = np.random.default_rng(0).uniform(-1, 1, (1, 3)).astype(np.float32)
    noise = NormalActionNoise(np.zeros((2, 2)), np.full((2, 2), 5.0))  # pushes actions past the bounds
    for action_noise in (None, noise):
        np.random.seed(4)
        ours = model._sample_action(0, action_noise)
        np.random.seed(4)
        reference = TD3._sample_action(model, 0, action_noise)  # SB3's own: predict, scale, clip, unscale
        for a, b in zip(ours, reference, strict=True):
            assert a.shape == b.shape == (1, 2, 2)
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert np.abs(ours[0]).max() == pytest.approx(2.0)  # clipped to the [-2, 2] box


def test_dict_observations_need_the_multi_input_policy():
    env = SpaceEnv(
        spaces.Dict({"a": spaces.Box(-1, 1, (3,), np.float32), "b": spaces.Discrete(3)}),
        spaces.Box(-1, 1, (1,), np.float32),
    )
    with pytest.raises(ValueError, match="SpikingMultiInputPolicy"):
        PhotonicSNNTD3("SpikingMlpPolicy", env)
    model = PhotonicSNNTD3("SpikingMultiInputPolicy", env, policy_kwargs=SIZES, learning_starts=10, seed=0)
    model.learn(40)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1,) and -1 <= action[0] <= 1


@pytest.mark.parametrize("policy", ["MlpPolicy", "SpikingMlpPolicy"])
def test_an_unsupported_action_space_raises_what_sb3_raises(policy):
    env = SpaceEnv(spaces.Box(-1, 1, (3,), np.float32), spaces.Discrete(3))
    with pytest.raises(AssertionError) as sb3:
        TD3("MlpPolicy", env)
    with pytest.raises(AssertionError) as ours:
        PhotonicSNNTD3(policy, env)
    assert isinstance(ours.value, ValueError) and isinstance(ours.value, SpaceError)
    assert "action space" in str(sb3.value) and "action space" in str(ours.value).lower()


class GoalEnv(gym.Env):
    """A goal-conditioned point: reach a random goal in [-1, 1]^2 (the interface HER needs)."""

    def __init__(self) -> None:
        box = spaces.Box(-1, 1, (2,), np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-0.1, 0.1, (2,), np.float32)

    def _obs(self):
        return {
            "observation": self.x.copy(),
            "achieved_goal": self.x.copy(),
            "desired_goal": self.goal.copy(),
        }

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.zeros(2, np.float32)
        self.goal = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.t = 0
        return self._obs(), {}

    def compute_reward(self, achieved_goal, desired_goal, info):
        return -(np.linalg.norm(achieved_goal - desired_goal, axis=-1) > 0.1).astype(np.float32)

    def step(self, action):
        self.x = np.clip(self.x + action, -1, 1).astype(np.float32)
        self.t += 1
        reward = float(self.compute_reward(self.x, self.goal, {}))
        return self._obs(), reward, False, self.t >= 10, {}


@pytest.mark.parametrize("policy", ["MultiInputPolicy", "SpikingMultiInputPolicy"])
def test_her_replay_buffer_trains_as_sb3_does(policy, tmp_path, monkeypatch):
    from stable_baselines3 import HerReplayBuffer

    kw = dict(
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future"),
        policy_kwargs=SIZES,
        learning_starts=30,
        buffer_size=1000,
        seed=0,
    )
    ours = PhotonicSNNTD3(policy, GoalEnv(), **kw)
    ours.learn(60)
    ref = TD3(type(ours.policy), GoalEnv(), **kw)
    assert not ours._fast.ok  # dict observations: SB3's own train, on SB3's HER samples
    np.random.seed(0)
    batch = ours.replay_buffer.sample(32)
    _train_both(ours, ref, batch, tmp_path, monkeypatch)


@pytest.mark.heavy
def test_episode_train_freq_and_all_gradient_steps_count_as_in_sb3():
    kw = dict(train_freq=(1, "episode"), gradient_steps=-1, learning_starts=100, seed=0, policy_kwargs=SIZES)
    ours = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", **kw)
    ref = TD3(SpikingTD3Policy, "Pendulum-v1", **kw)
    for model in (ours, ref):
        model.learn(600)
    assert ours._n_updates == ref._n_updates == 600  # each episode's 200 steps, as gradient steps


@pytest.mark.parametrize("policy", ["MlpPolicy", "SpikingMlpPolicy"])
def test_policy_delay_and_target_noise_follow_their_settings(policy, tmp_path, monkeypatch):
    kw = dict(policy_kwargs=SIZES, seed=0, learning_starts=0, policy_delay=3)
    kw.update(target_policy_noise=0.4, target_noise_clip=0.3)
    ours = PhotonicSNNTD3(policy, "Pendulum-v1", **kw)
    ref = TD3(type(ours.policy), "Pendulum-v1", **kw)
    assert ours._fast.ok
    _train_both(ours, ref, _pendulum_batch(48, th.Generator().manual_seed(1)), tmp_path, monkeypatch)


@pytest.mark.parametrize("policy", ["SpikingMlpPolicy", "MlpPolicy"])
def test_a_compiled_policy_saves_and_loads_as_in_sb3s_test_save_load(policy, tmp_path):
    """SB3's ``test_save_load`` ends by compiling a loaded model's policy with ``th.compile``, saving it
    and loading it again (its GH#2137); with our class the file must hold the same network."""
    kwargs = {"net_arch": [16]} if policy == "MlpPolicy" else {"time_steps": 2}
    model = PhotonicSNNTD3(policy, "Pendulum-v1", policy_kwargs=kwargs, learning_starts=50, seed=0)
    model.learn(100)
    model.save(tmp_path / "test_save.zip")
    model = PhotonicSNNTD3.load(tmp_path / "test_save.zip")
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 3)).astype(np.float32)
    before = model.predict(obs, deterministic=True)[0]
    model.policy = th.compile(model.policy)
    model.save(tmp_path / "test_save.zip")
    loaded = PhotonicSNNTD3.load(tmp_path / "test_save.zip")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], before)
    assert type(loaded.policy).__name__ == ("TD3Policy" if policy == "MlpPolicy" else "SpikingTD3Policy")
