"""The proxy target actor (sb3_photonic_snn.proxy): its imitation step by hand, the TD3 update with the
proxy against SB3's own TD3.train reading the same proxy, the learning-rate schedule, save/load and the
refusals."""

import copy

import numpy as np
import pytest
import torch as th
from batches import fixed_batch, trained_and_reloaded
from stable_baselines3.common.logger import configure

from sb3_photonic_snn import PhotonicSNNTD3
from sb3_photonic_snn.proxy import ProxyActor, check_net_arch

ARCH = dict(net_arch=dict(pi=[16, 16], qf=[32, 32]), time_steps=2, proxy_target=[24, 24])


def test_one_imitation_step_is_the_mean_squared_errors_gradient_step_by_hand():
    proxy = ProxyActor(3, 2, [])  # one affine layer and tanh: the gradient in closed form
    lr = 0.1
    proxy.optimizer = th.optim.SGD(proxy.parameters(), lr=lr)
    g = th.Generator().manual_seed(1)
    obs, target = th.randn(5, 3, generator=g), th.rand(5, 2, generator=g) * 2 - 1
    w, b = proxy.net[0].weight.detach().clone(), proxy.net[0].bias.detach().clone()
    y = th.tanh(obs @ w.T + b)
    loss = proxy.imitate(obs, target)
    assert loss.item() == pytest.approx(float(((y - target) ** 2).mean()), rel=1e-6)  # before the step
    delta = 2 * (y - target) * (1 - y**2) / y.numel()  # d mean((y - a)^2) / d (w x + b)
    th.testing.assert_close(proxy.net[0].weight.detach(), w - lr * delta.T @ obs)
    th.testing.assert_close(proxy.net[0].bias.detach(), b - lr * delta.sum(0))


def test_the_proxy_has_the_layers_asked_relu_between_and_tanh_last():
    proxy = ProxyActor(17, 6, [512, 512])
    linears = [m for m in proxy.net if isinstance(m, th.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(17, 512), (512, 512), (512, 6)]
    kinds = [type(m).__name__ for m in proxy.net]
    assert kinds == ["Linear", "ReLU", "Linear", "ReLU", "Linear", "Tanh"]


@pytest.mark.parametrize("bad", [5, [16, 0], [16, 2.0], [True], "256"])
def test_a_proxy_net_arch_that_lists_no_sizes_is_refused_naming_the_key(bad):
    with pytest.raises(ValueError, match=r"^proxy_target must be None or a list of hidden sizes >= 1"):
        check_net_arch(bad)
    with pytest.raises(ValueError, match="proxy_target"):
        PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs={**ARCH, "proxy_target": bad})


def test_no_proxy_by_default_and_an_empty_list_is_one_affine_layer():
    assert check_net_arch(None) is None and check_net_arch((8,)) == [8]
    assert PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1").proxy is None
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs={**ARCH, "proxy_target": []})
    assert [type(m).__name__ for m in model.proxy.net] == ["Linear", "Tanh"]


def test_sb3s_update_has_no_proxy_so_fast_false_is_refused_up_front():
    with pytest.raises(ValueError, match=r"^proxy_target is trained by the fast path"):
        PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=ARCH, fast=False)


def test_the_update_is_sb3s_td3_with_the_proxy_as_target_policy_and_the_proxy_imitates(monkeypatch, tmp_path):
    from stable_baselines3 import TD3

    from sb3_photonic_snn.fast import kernels

    td3 = dict(seed=0, learning_starts=0, target_policy_noise=0.5, target_noise_clip=0.5)
    ours = PhotonicSNNTD3("SpikingMlpPolicy", "HalfCheetah-v4", policy_kwargs=ARCH, **td3)
    no_proxy = {k: v for k, v in ARCH.items() if k != "proxy_target"}
    ref = TD3(type(ours.policy), "HalfCheetah-v4", policy_kwargs=no_proxy, **td3)
    state = {k: v for k, v in ours.policy.state_dict().items() if not k.startswith("proxy.")}
    ref.policy.load_state_dict(state)
    fixed_proxy = copy.deepcopy(ours.proxy)  # SB3's target actor reads the proxy as it starts
    ref.actor_target.forward = fixed_proxy.forward
    batch = fixed_batch(ours, seed=7)
    actions_before = ours.actor(batch.observations).detach()
    monkeypatch.setattr(kernels, "sample", lambda *a, **k: None)
    for model in (ours, ref):
        model.replay_buffer.sample = lambda batch_size, env=None: batch
        model.set_logger(configure(str(tmp_path), []))
        th.manual_seed(123)  # the target-policy noise
        # a critic-only step, then critic + actor: the proxy imitates after the second step's target
        model.train(gradient_steps=2, batch_size=64)
    assert ours.logger.name_to_value["train/critic_loss"] == pytest.approx(
        ref.logger.name_to_value["train/critic_loss"], rel=1e-5
    )
    for name, q in ref.policy.state_dict().items():
        if not name.startswith("actor_target."):  # SB3 Polyak-averages it; neither target reads it
            th.testing.assert_close(ours.policy.state_dict()[name], q, rtol=1e-5, atol=1e-6, msg=name)
    expected = copy.deepcopy(fixed_proxy)
    expected.optimizer = th.optim.Adam(expected.parameters(), lr=1e-3)
    loss = expected.imitate(batch.observations, actions_before)  # on the actor before its step
    assert ours.logger.name_to_value["train/proxy_loss"] == pytest.approx(loss.item(), rel=1e-5)
    for p, q in zip(ours.proxy.parameters(), expected.parameters(), strict=True):
        th.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_the_learning_rate_schedule_reaches_the_proxys_optimizer():
    model = PhotonicSNNTD3(
        "SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=ARCH, learning_rate=lambda p: 1e-3 * (1 + p) / 2,
        learning_starts=50, seed=0,
    )  # fmt: skip
    model.learn(100)
    expected = 1e-3 * (1 + model._current_progress_remaining) / 2  # at the last train() call
    assert expected < 0.9e-3  # the schedule has moved from its start
    for group in model.proxy.optimizer.param_groups:
        assert group["lr"] == pytest.approx(expected)


@pytest.mark.parametrize("safe", [False, True], ids=["sb3-load", "safe-load"])
def test_save_and_load_keep_the_proxy_and_its_adam_state(tmp_path, safe):
    model, loaded = trained_and_reloaded(ARCH, tmp_path, safe)
    assert loaded.policy.spiking.proxy_target == [24, 24]
    for p, q in zip(model.proxy.parameters(), loaded.proxy.parameters(), strict=True):
        assert th.equal(p, q)
    saved, back = model.proxy.optimizer.state_dict(), loaded.proxy.optimizer.state_dict()
    assert saved["param_groups"] == back["param_groups"]
    for k, v in saved["state"].items():
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert th.equal(v[name], back["state"][k][name]), name
    obs = np.random.default_rng(0).normal(size=(4, 3)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, True)[0])
