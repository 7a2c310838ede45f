"""PhotonicSNNTD3 end to end: learn without NaN, save/load round trip, learn after load."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from batches import fixed_batch
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_photonic_snn import PhotonicSNNTD3, SpikingTD3Policy

SPIKING = dict(time_steps=4, tau_mem=3.0, v_threshold=0.8, v_reset=None, surrogate="sigmoid")


class _SpeclessWrapper(gym.Wrapper):
    spec = None  # a wrapper whose spec could not be copied (gymnasium then gives None)


@pytest.mark.parametrize(
    "make",
    [
        lambda: gym.make("Pendulum-v1"),
        lambda: DummyVecEnv([lambda: gym.make("Pendulum-v1")]),
        lambda: _SpeclessWrapper(gym.make("Pendulum-v1")),
    ],
    ids=["env", "vec-env", "wrapper-without-spec"],
)
def test_a_model_built_on_an_env_object_records_its_gymnasium_id(make, tmp_path):
    # evaluate checks a zip's env against --env with this id: it survives a save as well
    model = PhotonicSNNTD3("SpikingMlpPolicy", make(), learning_starts=10)
    assert model.env_id == "Pendulum-v1"
    model.save(tmp_path / "m.zip")
    assert PhotonicSNNTD3.load(tmp_path / "m.zip").env_id == "Pendulum-v1"
    unregistered = gym.wrappers.TimeLimit(type(gym.make("Pendulum-v1").unwrapped)(), 50)
    assert PhotonicSNNTD3("SpikingMlpPolicy", unregistered).env_id is None


def params_finite(model) -> bool:
    return all(th.isfinite(p).all() for p in model.policy.parameters())


@pytest.mark.heavy
@pytest.mark.parametrize(("env_id", "T"), [("Pendulum-v1", 1), ("HalfCheetah-v4", 4)])
def test_learn_2000_steps_no_nan(env_id, T):
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy", env_id, learning_starts=500, policy_kwargs=dict(time_steps=T), seed=0
    )
    model.learn(2000)
    # one gradient step per env step after learning_starts (the first at step 501), 2000 transitions
    assert model.num_timesteps == 2000 and model._n_updates == 1500
    assert model.replay_buffer.pos == 2000 and params_finite(model)
    obs = model.env.reset()
    action, _ = model.predict(obs, deterministic=True)
    space = model.action_space
    assert np.all((action >= space.low) & (action <= space.high))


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


def test_the_logged_firing_rates_are_the_actors_at_each_dump():
    """Each dump writes the mean spike of every LIF layer in the actor's last forward (its
    ``firing_rates()`` at that moment: nothing runs between the record and the write)."""
    from stable_baselines3.common.logger import KVWriter, Logger

    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", learning_starts=50, seed=0)
    seen = []

    class Writer(KVWriter):
        def write(self, values, key_excluded, step=0):
            if "snn/firing_rate_lif1" in values:
                logged = [values[f"snn/firing_rate_lif{i}"] for i in (1, 2)]
                seen.append((logged, model.policy.firing_rates()))

    model.set_logger(Logger(None, [Writer()]))
    model.learn(400, log_interval=1)
    assert len(seen) >= 2
    for logged, rates in seen:
        assert logged == rates and all(isinstance(r, float) for r in logged)


@pytest.mark.parametrize("policy", ["MlpPolicy", "SpikingMlpPolicy"])
def test_fast_gradient_steps_match_sb3_td3(policy, monkeypatch, tmp_path):
    from stable_baselines3 import TD3
    from stable_baselines3.common.logger import configure

    from sb3_photonic_snn.fast import kernels

    kwargs = dict(net_arch=dict(pi=[16, 16], qf=[32, 32]))
    # large target-policy noise: many noisy target actions leave [-1, 1], so the clamp matters
    td3 = dict(seed=0, learning_starts=0, target_policy_noise=1.0, target_noise_clip=1.0)
    ours = PhotonicSNNTD3(policy, "HalfCheetah-v4", policy_kwargs=kwargs, **td3)
    ref_policy = SpikingTD3Policy if policy == "SpikingMlpPolicy" else "MlpPolicy"
    ref = TD3(ref_policy, "HalfCheetah-v4", policy_kwargs=kwargs, **td3)
    ref.policy.load_state_dict(ours.policy.state_dict())
    assert ours._fast.ok
    batch = fixed_batch(ours)
    monkeypatch.setattr(kernels, "sample", lambda *a, **k: None)  # both read the same fixed batch

    def fixed_sample(batch_size, env=None):  # SB3's ReplayBuffer.sample signature, the batch asked for
        assert batch_size == 64
        return batch

    for model in (ours, ref):
        model.replay_buffer.sample = fixed_sample
        model.set_logger(configure(str(tmp_path), []))
        th.manual_seed(123)  # the target-policy noise
        model.train(gradient_steps=4, batch_size=64)  # two critic-only steps, two with actor + Polyak
    for key in ("train/actor_loss", "train/critic_loss"):  # the logged losses are SB3's, sign included
        assert ours.logger.name_to_value[key] == pytest.approx(ref.logger.name_to_value[key], rel=1e-5)
    assert ours.logger.name_to_value["train/n_updates"] == ref.logger.name_to_value["train/n_updates"]
    assert ours.logger.name_to_excluded == ref.logger.name_to_excluded  # n_updates kept out of tensorboard
    for (name, p), (_, q) in zip(
        ours.policy.state_dict().items(), ref.policy.state_dict().items(), strict=True
    ):
        th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6, msg=name)
    assert ours._n_updates == ref._n_updates == 4


@pytest.mark.heavy
@pytest.mark.parametrize(
    "n_envs, memory",
    [(1, False), (2, False), (1, True), (2, True)],
    ids=["one-env", "two-envs", "optimize-memory", "two-envs-optimize-memory"],
)
def test_fast_sampler_draws_what_sb3_draws(n_envs, memory):
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_photonic_snn.fast import kernels

    env = make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0)
    extra = dict(optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False))
    model = PhotonicSNNTD3(
        "MlpPolicy", env, learning_starts=300, seed=0, buffer_size=500, **(extra if memory else {})
    )
    model.learn(400 * n_envs)  # a full (wrapped) buffer with optimize_memory_usage
    buffer = model.replay_buffer
    np.random.seed(7)
    ref = buffer.sample(4096)  # enough draws to meet the few timeout rows (episodes of 200 steps)
    np.random.seed(7)
    got = kernels.sample(buffer, 4096)
    assert memory or buffer.timeouts.any()  # timeouts are not kept with optimize_memory_usage
    for field in ("observations", "actions", "next_observations", "dones", "rewards"):
        th.testing.assert_close(getattr(got, field), getattr(ref, field).float(), rtol=0, atol=0)


@pytest.mark.heavy
def test_hardware_aware_training_on_the_fast_path_matches_sb3s_train(tmp_path, monkeypatch):
    """The phase layer trains on the hand-written passes (no autograd through the actor) with the same
    updates as SB3's own train, which runs autograd through the mesh model at every forward."""
    from stable_baselines3.common.logger import configure

    from sb3_photonic_snn.fast import kernels

    arch = dict(time_steps=4, net_arch=dict(pi=[16, 16], qf=[32, 32]))
    fast, slow = (
        PhotonicSNNTD3(
            "SpikingMlpPolicy", "Pendulum-v1", fast=f, policy_kwargs=arch, seed=0, learning_starts=0
        )
        for f in (True, False)
    )
    for model in (fast, slow):
        model.enable_hardware_aware("paper")
    slow.policy.load_state_dict(fast.policy.state_dict())
    assert fast._fast.ok and fast._fast.actor_passes()[0] is not None and not slow._fast.ok
    batch = fixed_batch(fast)
    start = fast.policy.actor.mzi_layer.phases.detach().clone()
    monkeypatch.setattr(kernels, "sample", lambda *a, **k: None)
    for model in (fast, slow):
        model.replay_buffer.sample = lambda *a, **k: batch
        model.set_logger(configure(str(tmp_path), []))
        th.manual_seed(11)
        # the phase optimizer steps after each call, on the gradients of its actor updates summed (policy
        # delay 2: one actor update in the first call, two in the second)
        for steps in (2, 4):
            model.train(gradient_steps=steps, batch_size=64)
    assert (fast.policy.actor.mzi_layer.phases - start).abs().max() > 1e-4  # the phases did train
    pairs = zip(fast.policy.state_dict().items(), slow.policy.state_dict().items(), strict=True)
    for (name, p), (_, q) in pairs:
        th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6, msg=name)


SMALL = dict(time_steps=2, net_arch=dict(pi=[8, 8], qf=[8, 8]))


def test_the_model_flags_default_as_documented_and_live_reads_takes_counts_only():
    # the docstring: the fast path on, no read noise in training, no margin (0), one readout per forward
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL)
    assert model.fast is True and model._fast.ok
    assert model.train_with_read_noise is False and model.live_reads == 1
    assert model.threshold_margin == 0.0 and type(model.threshold_margin) is float
    assert model.env_id == "Pendulum-v1"  # an id string is its own id
    # the fast path trains with the fused Adam kernel; fast=False keeps SB3's optimizers and update
    assert all(o.param_groups[0]["fused"] for o in (model.actor.optimizer, model.critic.optimizer))
    other = PhotonicSNNTD3(
        "SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL, fast=False, live_reads=2, threshold_margin=1
    )
    assert not other._fast.ok and other.live_reads == 2
    assert not any(o.param_groups[0]["fused"] for o in (other.actor.optimizer, other.critic.optimizer))
    assert other.threshold_margin == 1.0 and type(other.threshold_margin) is float
    for bad in (0, -1, True, 1.5, 2.0, "2", None):
        with pytest.raises(ValueError, match="live_reads must be an int >= 1"):
            PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL, live_reads=bad)


def test_an_error_the_policy_raises_reaches_the_caller_as_raised():
    # only SB3's action-space assertion becomes a SpaceError; any other assertion, or a SpaceError
    # already, is raised as it is
    from stable_baselines3.td3.policies import TD3Policy

    from sb3_photonic_snn import SpaceError

    for error in (AssertionError("the policy's own check"), SpaceError("an action space the policy refuses")):

        class Refusing(TD3Policy):
            def __init__(self, *args, **kwargs) -> None:
                raise error  # noqa: B023 (bound at each pass, used in it)

        with pytest.raises(AssertionError) as raised:
            PhotonicSNNTD3(Refusing, "Pendulum-v1")
        assert raised.value is error


@pytest.mark.parametrize("policy", ["MlpPolicy", "SpikingMlpPolicy", "population"])
def test_rollouts_draw_sb3s_actions_in_warm_up_and_after(policy):
    # SB3's TD3 on the same seed: uniform actions until learning_starts, then the policy's, both plus the
    # exploration noise; two envs (one action each per step); no gradient step, so the weights stay equal
    from stable_baselines3 import TD3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise

    arch = SMALL if policy == "SpikingMlpPolicy" else dict(net_arch=SMALL["net_arch"])
    if policy == "population":  # the encoder runs in the rollout too (the array forward has none)
        policy, arch = "SpikingMlpPolicy", dict(SMALL, encoding="population", pop_size=4)
    kwargs = dict(learning_starts=20, gradient_steps=0, seed=0, policy_kwargs=arch)
    actions = []
    for cls, name in ((PhotonicSNNTD3, policy), (TD3, SpikingTD3Policy if policy != "MlpPolicy" else policy)):
        noise = NormalActionNoise(np.zeros(1), np.full(1, 0.3))
        model = cls(name, make_vec_env("Pendulum-v1", n_envs=2, seed=0), action_noise=noise, **kwargs)
        model.learn(40)
        actions.append(model.replay_buffer.actions[:20].copy())
    ours, sb3 = actions
    assert ours.shape == (20, 2, 1) and np.abs(ours - sb3).max() < 1e-5
    assert not np.allclose(ours[:10], ours[10:])  # the policy's actions, after the uniform ones


def test_save_needs_a_file_path_and_pickles_only_what_sb3s_td3_does(tmp_path):
    import io
    import json
    import zipfile

    from stable_baselines3 import TD3

    def pickled(path) -> set[str]:  # the entries of SB3's data that are cloudpickled, not plain JSON
        data = json.loads(zipfile.ZipFile(path).read("data"))
        return {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}

    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL, seed=0)
    with pytest.raises(ValueError, match="needs a file path"):
        model.save(io.BytesIO())
    model.save(tmp_path / "ours.zip")
    TD3(SpikingTD3Policy, "Pendulum-v1", policy_kwargs=SMALL, seed=0).save(tmp_path / "sb3.zip")
    assert pickled(tmp_path / "ours.zip") == pickled(tmp_path / "sb3.zip")  # no fast path, no chip state


def test_a_phase_layer_model_gives_and_takes_sb3s_parameters():
    # get_parameters: SB3's keys of the software network; set_parameters loads them under the phase layer,
    # which stays (it is the trained layer, not a chip module)
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL, seed=0)
    software = {k: set(v) for k, v in model.get_parameters().items()}
    layer = model.enable_hardware_aware("paper")
    params = model.get_parameters()
    assert {k: set(v) for k, v in params.items()} == software
    params["policy"] = {k: v + 0.25 for k, v in params["policy"].items()}
    model.set_parameters(params)
    assert model.hardware_mode == "phase" and model.policy.actor.mzi_layer is layer
    for name, value in model.get_parameters()["policy"].items():
        th.testing.assert_close(value, params["policy"][name])


def test_sb3s_update_trains_a_margin_model_while_no_static_chip_layer_is_in():
    # the margin is the fast path's: SB3's own train refuses it only with a static chip layer in the slot
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy",
        "Pendulum-v1",
        policy_kwargs=SMALL,
        fast=False,
        threshold_margin=0.5,
        learning_starts=10,
    )
    model.learn(15)
    assert model._n_updates == 5


@pytest.mark.parametrize("fast", [False, True])
def test_each_update_samples_the_models_batch_size_as_sb3s_learn_asks(fast, monkeypatch):
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=SMALL, fast=fast, learning_starts=10, batch_size=24
    )
    model.learn(12)
    drawn = []
    sample = model.replay_buffer.sample
    monkeypatch.setattr(model.replay_buffer, "sample", lambda n, env=None: drawn.append(n) or sample(n, env))
    fast_sample = getattr(model._fast, "sample_batch", None)
    if fast:  # the fast path draws its own batches, as SB3's sampler does
        monkeypatch.setattr(model._fast, "sample_batch", lambda n: drawn.append(n) or fast_sample(n))
    model.learn(3, reset_num_timesteps=False)
    assert drawn and set(drawn) == {24}


def test_sb3s_positional_arguments_reach_td3_as_they_do_for_sb3():
    """``PhotonicSNNTD3(policy, env, learning_rate, buffer_size, learning_starts, batch_size, tau,
    gamma)`` positionally, as SB3's own TD3 takes them (the reference)."""
    from stable_baselines3 import TD3

    args = ("MlpPolicy", "Pendulum-v1", 5e-4, 2_000, 7, 33, 0.01, 0.9)
    ours, sb3 = PhotonicSNNTD3(*args), TD3(*args)
    names = ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma")
    assert [getattr(ours, n) for n in names] == [getattr(sb3, n) for n in names] == list(args[2:])
