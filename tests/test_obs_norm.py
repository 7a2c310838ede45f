"""Observation normalization inside the actor (policy_kwargs obs_norm; snn.RunningNormalizer): its
statistics against SB3's RunningMeanStd, its output against VecNormalize's formula, the statistics a
training run gathers against SB3's own bookkeeping of the same observations, and the paths that must
apply it alike (SB3's update, the fast path, the array rollout, the chip slots, save/load)."""

import numpy as np
import pytest
import torch as th
from batches import fixed_batch, trained_and_reloaded
from stable_baselines3.common.logger import configure
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.snn import RunningNormalizer

ARCH = dict(net_arch=dict(pi=[8, 8], qf=[16, 16]), time_steps=2, obs_norm=True)


def test_the_running_statistics_are_sb3s_obs_mean_std():
    rng = np.random.default_rng(0)
    ours, sb3 = RunningNormalizer(3), RunningMeanStd(shape=(3,))
    for n in (1, 5, 64, 2):
        batch = rng.normal(loc=[1.0, -20.0, 300.0], scale=[0.1, 5.0, 50.0], size=(n, 3))
        ours.update(batch)
        sb3.update(batch)
    np.testing.assert_allclose(ours.obs_mean.numpy(), sb3.mean, rtol=1e-12)
    np.testing.assert_allclose(ours.obs_var.numpy(), sb3.var, rtol=1e-12)
    assert float(ours.count) == pytest.approx(sb3.count, rel=1e-12)


def test_the_output_is_vec_normalizes_formula_clipped_at_its_bound():
    norm = RunningNormalizer(2, clip=10.0)
    norm.update(np.array([[0.0, 100.0], [2.0, 300.0]]))
    mean, var = norm.obs_mean.numpy(), norm.obs_var.numpy()
    obs = np.array([[1.0, 200.0], [5.0, 1e6], [-3.0, -1e6]], dtype=np.float32)
    expected = np.clip((obs - mean) / np.sqrt(var + 1e-8), -10.0, 10.0)  # VecNormalize.normalize_obs
    np.testing.assert_allclose(norm(th.as_tensor(obs)).numpy(), expected, rtol=1e-6, atol=1e-6)  # float32
    np.testing.assert_allclose(norm.forward_numpy(obs), expected, rtol=1e-6, atol=1e-6)
    assert expected[1, 1] == 10.0 and expected[2, 1] == -10.0  # the bound reached


@pytest.mark.parametrize("bad", [0, -1.0, float("inf"), True, "10"])
def test_a_clip_out_of_its_domain_is_refused(bad):
    with pytest.raises(ValueError, match="obs_clip must be a finite number > 0"):
        PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs={**ARCH, "obs_clip": bad})
    with pytest.raises(ValueError, match="obs_norm must be True or False"):
        PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs={**ARCH, "obs_norm": 1})


class _Recorder(VecEnvWrapper):
    """SB3's RunningMeanStd over every observation the env's steps return (what the model stores)."""

    def __init__(self, venv):
        super().__init__(venv)
        self.rms = RunningMeanStd(shape=venv.observation_space.shape)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self.rms.update(obs)
        return obs, rewards, dones, infos


def test_training_gathers_the_statistics_of_every_step_and_evaluation_leaves_them(tmp_path):
    import gymnasium as gym

    env = _Recorder(DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2))
    model = PhotonicSNNTD3("SpikingMlpPolicy", env, policy_kwargs=ARCH, learning_starts=30, seed=0)
    model.learn(120)
    norm = model.actor.normalizer
    np.testing.assert_allclose(norm.obs_mean.numpy(), env.rms.mean, rtol=1e-6)  # SB3 averages float32 rows
    np.testing.assert_allclose(norm.obs_var.numpy(), env.rms.var, rtol=1e-6)
    assert model.actor_target.normalizer is norm  # one set of statistics for actor and target
    before = norm.obs_mean.clone()
    model.predict(np.zeros((4, 3), dtype=np.float32))
    assert th.equal(norm.obs_mean, before)


@pytest.mark.parametrize(
    "encoding, critics",
    [("direct", False), ("population", False), ("direct", True)],
    ids=["direct", "population", "critics-normalized-too"],
)
def test_the_fast_update_with_normalized_observations_is_sb3s(encoding, critics, monkeypatch, tmp_path):
    from stable_baselines3 import TD3

    from sb3_photonic_snn.fast import kernels

    arch = {**ARCH, "encoding": encoding, "pop_size": 4, "critic_obs_norm": critics}
    td3 = dict(seed=0, learning_starts=0, target_policy_noise=0.5, target_noise_clip=0.5)
    ours = PhotonicSNNTD3("SpikingMlpPolicy", "HalfCheetah-v4", policy_kwargs=arch, **td3)
    ref = TD3(type(ours.policy), "HalfCheetah-v4", policy_kwargs=arch, **td3)
    rng = np.random.default_rng(1)
    ours.actor.normalizer.update(rng.normal(2.0, 7.0, size=(50, 17)))  # statistics far from 0 and 1
    ref.policy.load_state_dict(ours.policy.state_dict())
    obs_dim = ours.observation_space.shape[0]
    scale = th.tensor([1.0, 30.0, 0.01] * (obs_dim // 3) + [5.0] * (obs_dim % 3))  # scales far apart
    batch = fixed_batch(ours, seed=7, scale=scale)
    monkeypatch.setattr(kernels, "sample", lambda *a, **k: None)
    assert ours._fast.ok and ours._fast.actor_passes()[0] is not None  # the hand-written pass runs
    for model in (ours, ref):
        model.replay_buffer.sample = lambda batch_size, env=None: batch
        model.set_logger(configure(str(tmp_path), []))
        th.manual_seed(123)
        model.train(gradient_steps=4, batch_size=64)
    for key in ("train/actor_loss", "train/critic_loss"):
        assert ours.logger.name_to_value[key] == pytest.approx(ref.logger.name_to_value[key], rel=1e-5)
    for (name, p), (_, q) in zip(
        ours.policy.state_dict().items(), ref.policy.state_dict().items(), strict=True
    ):
        th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6, msg=name)


def test_the_array_rollout_and_the_chip_slots_see_the_normalized_observations():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=ARCH, learning_starts=10, seed=0)
    model.learn(30)
    norm, obs = model.actor.normalizer, np.array([[0.5, -0.5, 6.0]], dtype=np.float32)
    norm.update(np.array([[1.0, 1.0, 1.0], [0.0, -1.0, 3.0]]))
    actor_pass = model._fast.actor_passes()[0]
    with th.no_grad():
        expected = model.actor(th.as_tensor(obs)).numpy()
    np.testing.assert_allclose(actor_pass.forward_numpy(obs), expected, atol=1e-6)
    normalized = norm.forward_numpy(obs)
    np.testing.assert_allclose(model.hardware.slot(0).inputs(obs), normalized, atol=1e-6)  # L1 sees them


@pytest.mark.parametrize("safe", [False, True], ids=["sb3-load", "safe-load"])
def test_save_and_load_keep_the_statistics_shared_by_actor_and_target(tmp_path, safe):
    arch = {**ARCH, "critic_obs_norm": True}
    model, loaded = trained_and_reloaded(arch, tmp_path, safe, steps=40, learning_starts=10)
    assert loaded.critic.features_extractor.normalizer is loaded.actor.normalizer
    obs, act = th.randn(4, 3) * 5, th.rand(4, 1)
    th.testing.assert_close(loaded.critic.q1_forward(obs, act), model.critic.q1_forward(obs, act))
    for name in ("obs_mean", "obs_var", "count"):
        assert th.equal(getattr(loaded.actor.normalizer, name), getattr(model.actor.normalizer, name))
    assert loaded.actor_target.normalizer is loaded.actor.normalizer
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32) * 4
    np.testing.assert_array_equal(model.predict(obs, True)[0], loaded.predict(obs, True)[0])


def test_obs_norm_is_for_flat_box_observations():
    from gymnasium import spaces

    from sb3_photonic_snn.policies import SpaceError, SpikingMultiInputPolicy, SpikingTD3Policy

    box = spaces.Box(-1, 1, (2,))
    with pytest.raises(SpaceError, match="obs_norm normalizes flat Box observations"):
        SpikingMultiInputPolicy(spaces.Dict({"a": box}), box, lambda _: 1e-3, **ARCH)
    SpikingTD3Policy(box, box, lambda _: 1e-3, **ARCH)  # a flat Box is fine


def test_with_critic_obs_norm_the_critics_read_the_actors_normalized_observations():
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs={**ARCH, "critic_obs_norm": True})
    norm = model.actor.normalizer
    norm.update(np.array([[1.0, -1.0, 8.0], [3.0, 1.0, -2.0]]))
    for critic in (model.critic, model.critic_target):
        assert critic.features_extractor.normalizer is norm  # the same statistics everywhere
    obs, act = th.tensor([[0.5, 0.2, 5.0]]), th.tensor([[0.3]])
    q_net = model.critic.q_networks[0]
    by_hand = q_net(th.cat([norm(obs), act], 1))  # the Q network on normalized observations
    th.testing.assert_close(model.critic.q1_forward(obs, act), by_hand)
    bad = {**ARCH, "obs_norm": False, "critic_obs_norm": True}
    with pytest.raises(ValueError, match=r"critic_obs_norm .* True needs obs_norm=True"):
        PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=bad)
