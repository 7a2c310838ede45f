"""PhotonicSNNTD3 end to end: learn without NaN, save/load round trip, learn after load."""

import numpy as np
import pytest
import torch as th

from sb3_photonic_snn import PhotonicSNNTD3, SpikingTD3Policy

SPIKING = dict(time_steps=4, tau_mem=3.0, v_threshold=0.8, v_reset=None, surrogate="sigmoid")


def params_finite(model) -> bool:
    return all(th.isfinite(p).all() for p in model.policy.parameters())


@pytest.mark.parametrize(("env_id", "T"), [("Pendulum-v1", 1), ("HalfCheetah-v4", 4)])
def test_learn_2000_steps_no_nan(env_id, T):
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy", env_id, learning_starts=500, policy_kwargs=dict(time_steps=T), seed=0
    )
    model.learn(2000)
    assert model.num_timesteps == 2000
    assert params_finite(model)
    obs = model.env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert np.isfinite(action).all()


def test_mlp_policy_alias_is_sb3_ann():
    from stable_baselines3.td3.policies import TD3Policy

    model = PhotonicSNNTD3("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[16, 16]))
    assert type(model.policy) is TD3Policy


def test_save_load_round_trip(tmp_path):
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy", "Pendulum-v1", learning_starts=100, policy_kwargs=SPIKING, seed=1
    )
    model.learn(300)
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = PhotonicSNNTD3.load(path, env=model.get_env())
    assert isinstance(loaded, PhotonicSNNTD3)
    assert isinstance(loaded.policy, SpikingTD3Policy)
    actor = loaded.policy.actor
    assert actor.time_steps == 4
    assert actor.lif_config == model.policy.actor.lif_config
    assert actor.lif_config.v_reset is None and actor.lif_config.surrogate == "sigmoid"
    for (name, p), (name2, q) in zip(
        model.policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True
    ):
        assert name == name2
        th.testing.assert_close(p, q, rtol=0, atol=0)
    obs = np.stack([model.observation_space.sample() for _ in range(64)])
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(a1, a2, atol=1e-6)
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.num_timesteps == 500
    assert params_finite(loaded)


def test_firing_rates_are_logged(tmp_path):
    from stable_baselines3.common.logger import configure

    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, seed=0)
    logger = configure(str(tmp_path), ["csv"])
    model.set_logger(logger)
    model.learn(400, log_interval=1)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0]
    assert "snn/firing_rate_lif1" in header and "snn/firing_rate_lif2" in header
