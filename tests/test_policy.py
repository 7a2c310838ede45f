"""The spiking actor and SpikingTD3Policy: shapes, ranges, gradients, the MZI hook and bad input."""

import re

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule
from torch import nn

from sb3_photonic_snn import PhotonicSNNTD3, SpikingTD3Policy

OBS = spaces.Box(-5.0, 5.0, (6,), np.float32)
ACT = spaces.Box(np.array([-3.0, 0.5, -0.1], np.float32), np.array([1.0, 2.5, 0.1], np.float32))


def make_policy(**kwargs) -> SpikingTD3Policy:
    return SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), **kwargs)


@pytest.mark.parametrize("T", [1, 2, 4])
@pytest.mark.parametrize("batch", [1, 256])
def test_actor_shape_and_range(T, batch):
    policy = make_policy(time_steps=T, v_threshold=0.2)
    obs = th.as_tensor(np.stack([OBS.sample() for _ in range(batch)]))
    with th.no_grad():
        squashed = policy.actor(obs)
    assert squashed.shape == (batch, 3)
    assert squashed.abs().max() <= 1.0
    actions, _ = policy.predict(obs.numpy(), deterministic=True)
    assert actions.shape == (batch, 3)
    assert np.all(actions >= ACT.low - 1e-6) and np.all(actions <= ACT.high + 1e-6)
    # SB3's rescaling maps tanh outputs onto the non-unit bounds
    expected = ACT.low + 0.5 * (squashed.numpy() + 1.0) * (ACT.high - ACT.low)
    np.testing.assert_allclose(actions, expected, atol=1e-5)


@pytest.mark.parametrize("T", [1, 4])
def test_surrogate_gradient_reaches_first_layer(T):
    policy = make_policy(time_steps=T)
    obs = th.randn(64, 6) * 3
    policy.actor(obs).sum().backward()
    grad = policy.actor.linears[0].weight.grad
    assert grad is not None and grad.abs().sum() > 0


@pytest.mark.parametrize("surrogate", ["atan", "sigmoid"])
def test_surrogates_and_soft_reset_build(surrogate):
    policy = make_policy(time_steps=3, surrogate=surrogate, surrogate_alpha=3.0, v_reset=None)
    out = policy.actor(th.randn(8, 6))
    out.sum().backward()
    assert policy.actor.linears[0].weight.grad.abs().sum() > 0


def test_population_encoding():
    policy = make_policy(time_steps=2, encoding="population", pop_size=5)
    assert policy.actor.linears[0].in_features == 6 * 5
    assert policy.actor(th.randn(4, 6)).shape == (4, 3)


def test_firing_rates_exposed():
    policy = make_policy(time_steps=4)
    assert policy.firing_rates() == []
    policy.actor(th.randn(32, 6) * 4)
    rates = policy.firing_rates()
    assert len(rates) == 2 and all(0.0 <= r <= 1.0 for r in rates)
    assert rates[0] > 0


class FixedMatrix(nn.Module):
    def __init__(self, weight: th.Tensor, bias: th.Tensor) -> None:
        super().__init__()
        self.register_buffer("weight", weight.clone())
        self.register_buffer("bias", bias.clone())

    def forward(self, x: th.Tensor) -> th.Tensor:
        return x @ self.weight.T + self.bias


def test_set_mzi_layer_with_fixed_matrix():
    policy = make_policy(time_steps=2, net_arch=dict(pi=[16, 16], qf=[8]))
    obs = th.randn(32, 6) * 4
    weight, bias = policy.mzi_layer_weight()
    assert weight.shape == (16, 16) and bias.shape == (16,)
    before = policy.actor(obs).detach()
    # the same matrix as a fixed module gives the same actions
    policy.set_mzi_layer(FixedMatrix(weight, bias))
    np.testing.assert_allclose(policy.actor(obs).detach(), before, atol=1e-6)
    # the target got the same module (which="both") and started as a copy of the actor
    assert policy.actor_target.mzi_layer is policy.actor.mzi_layer
    np.testing.assert_allclose(policy.actor_target(obs).detach(), before, atol=1e-6)
    # an L2 that drives every neuron above threshold: L2 spikes all the time, the action is tanh(head(1))
    policy.set_mzi_layer(FixedMatrix(th.zeros(16, 16), th.full((16,), 5.0)), which="actor")
    head = policy.actor.head
    expected = th.tanh(head.weight.sum(1) + head.bias).expand(32, 3)
    np.testing.assert_allclose(policy.actor(obs).detach(), expected.detach(), atol=1e-6)
    assert policy.actor.firing_rates()[1] == 1.0
    # the software weight is still what mzi_layer_weight reports, and the target was left alone
    np.testing.assert_array_equal(policy.mzi_layer_weight()[0], weight)
    assert isinstance(policy.actor_target.mzi_layer, FixedMatrix)
    assert not th.allclose(policy.actor_target(obs), policy.actor(obs))
    policy.restore_software_mzi_layer()
    np.testing.assert_allclose(policy.actor(obs).detach(), before, atol=1e-6)
    # a misspelt target is refused, naming the choices and what was given, and nothing is swapped
    with pytest.raises(
        ValueError, match=r"which must be one of \('both', 'actor', 'target'\), got 'targets'"
    ):
        policy.set_mzi_layer(FixedMatrix(weight, bias), which="targets")
    assert not isinstance(policy.actor.mzi_layer, FixedMatrix)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(time_steps=0), "time_steps"),
        (dict(surrogate="relu"), "surrogate"),
        (dict(mzi_layer=2), "mzi_layer"),
        (dict(mzi_layer=0), "mzi_layer"),
        (dict(encoding="morse"), "encoding"),
        (dict(tau_mem=0.5), "tau_mem"),
    ],
)
def test_bad_input_raises_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_policy(**kwargs)


def test_non_box_action_space_raises_value_error():
    with pytest.raises(ValueError, match="Box"):
        SpikingTD3Policy(OBS, spaces.Discrete(3), ConstantSchedule(1e-3))
    with pytest.raises(ValueError, match="action space"):
        PhotonicSNNTD3("SpikingMlpPolicy", gym.make("CartPole-v1"))


@pytest.mark.parametrize("encoding", [dict(), dict(encoding="population", pop_size=4, pop_range=2.0)])
def test_the_actor_alone_predicts_and_saves_as_sb3_actors_do(tmp_path, encoding):
    # SB3's BasePolicy API on the actor itself: predict unscales its tanh output into the action space's
    # bounds (squash_output), and save / load rebuild it from its constructor parameters
    th.manual_seed(0)
    policy = make_policy(
        time_steps=2, v_threshold=0.2, net_arch=dict(pi=[12, 10], qf=[8]), tau_mem=3.0, **encoding
    )
    actor = policy.actor
    obs = np.stack([OBS.sample() for _ in range(16)])
    actions, _ = actor.predict(obs, deterministic=True)
    with th.no_grad():
        squashed = actor(th.as_tensor(obs)).numpy()
    low, high = ACT.low, ACT.high
    np.testing.assert_allclose(actions, low + (squashed + 1) / 2 * (high - low), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(actions, policy.predict(obs, deterministic=True)[0])
    actor.save(tmp_path / "actor.pt")
    loaded = type(actor).load(tmp_path / "actor.pt")
    assert (loaded.net_arch, loaded.time_steps, loaded.lif_config) == ([12, 10], 2, actor.lif_config)
    assert (loaded.encoding, loaded.pop_size, loaded.pop_range) == (
        actor.encoding,
        actor.pop_size,
        actor.pop_range,
    )
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)


@pytest.mark.parametrize(("arch", "index"), [([16, 16], 1), ([8, 12, 10], 1), ([8, 12, 10], 2)])
def test_an_explicit_mzi_layer_names_that_hidden_to_hidden_linear(arch, index):
    policy = make_policy(net_arch=dict(pi=arch, qf=[8]), mzi_layer=index)
    assert policy.actor.mzi_index == index
    weight, _ = policy.mzi_layer_weight()
    assert tuple(weight.shape) == (arch[index], arch[index - 1])  # Linear(arch[i-1] -> arch[i])
    with pytest.raises(ValueError, match="an int, 'auto' or None"):
        make_policy(net_arch=dict(pi=arch, qf=[8]), mzi_layer="first")
    # an index past the hidden-to-hidden Linears names the valid ones
    valid = f"valid indices for net_arch with {len(arch)} hidden layers: 1..{len(arch) - 1}"
    with pytest.raises(ValueError, match=re.escape(valid)):
        make_policy(net_arch=dict(pi=arch, qf=[8]), mzi_layer=len(arch))


@pytest.mark.parametrize("arch", [[64], [400, 300], [], [8, 8, 8]])
def test_any_net_arch_works(arch):
    policy = make_policy(net_arch=dict(pi=arch, qf=[8]), time_steps=2)
    assert policy.actor(th.randn(5, 6)).shape == (5, 3)
    assert policy.has_mzi_layer == (len(arch) >= 2)
    if len(arch) < 2:
        with pytest.raises(ValueError, match="nothing to map"):
            policy.mzi_layer_weight()
        with pytest.raises(ValueError, match=r"valid indices .* none \(fewer than 2 hidden layers\)"):
            make_policy(net_arch=dict(pi=arch, qf=[8]), mzi_layer=1)


def test_the_spiking_defaults_are_the_neurons_and_encoders_own():
    """With no spiking kwargs the policy builds what ``SpikingSettings()`` names, whose neuron is
    ``LIFConfig()`` and whose population is ``PopulationEncoder``'s default; an actor built directly
    (as ``SpikingActor.load`` does from its saved parameters) takes the same defaults; and ``net_arch``
    left out is the paper's actor 16x16 with a 32x32 critic (the README's example)."""
    import inspect

    from sb3_photonic_snn.policies import SpikingActor, SpikingSettings
    from sb3_photonic_snn.snn import LIFConfig, PopulationEncoder

    settings = SpikingSettings()
    assert settings.lif() == LIFConfig() and settings.time_steps == 1 and settings.mzi_layer == "auto"
    encoder = inspect.signature(PopulationEncoder).parameters
    assert (settings.encoding, settings.pop_size, settings.pop_range) == (
        "direct",
        encoder["pop_size"].default,
        encoder["value_range"].default,
    )
    policy = make_policy()
    actor = policy.actor
    assert actor.lif_config == LIFConfig() and actor.time_steps == 1 and actor.mzi_index == 1
    assert actor.net_arch == [16, 16] and [m.out_features for m in policy.critic.q_networks[0][:-1:2]] == [
        32,
        32,
    ]
    direct = SpikingActor(OBS, ACT, [16, 16], nn.Flatten(), 6)
    for name in (
        "time_steps",
        "lif_config",
        "encoding",
        "pop_size",
        "pop_range",
        "mzi_index",
        "normalize_images",
    ):
        assert getattr(direct, name) == getattr(actor, name), name
    population = make_policy(encoding="population").actor.encoder
    assert population.out_dim == 6 * encoder["pop_size"].default


def test_sb3s_policy_arguments_build_what_td3policy_builds():
    """Every argument SpikingTD3Policy hands on to SB3's TD3Policy reaches the critics and the
    optimizers as it does for SB3's own policy (the reference): activation, critics, sharing,
    optimizer class and kwargs, features extractor kwargs, image normalization."""
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from stable_baselines3.td3.policies import TD3Policy

    kwargs = dict(
        net_arch=dict(pi=[8, 8], qf=[12, 10]),
        activation_fn=nn.Tanh,
        features_extractor_class=FlattenExtractor,
        features_extractor_kwargs={},
        normalize_images=False,
        optimizer_class=th.optim.SGD,
        optimizer_kwargs=dict(momentum=0.5),
        n_critics=3,
        share_features_extractor=True,
    )
    ours, sb3 = make_policy(**kwargs), TD3Policy(OBS, ACT, ConstantSchedule(1e-3), **kwargs)

    def critics(policy):
        return [[type(m) for m in q] for q in policy.critic.q_networks]

    assert critics(ours) == critics(sb3) and len(critics(ours)) == 3
    for a, b in ((ours.critic.optimizer, sb3.critic.optimizer), (ours.actor.optimizer, sb3.actor.optimizer)):
        assert type(a) is type(b) is th.optim.SGD
        assert a.defaults["momentum"] == b.defaults["momentum"] == 0.5
    assert ours.share_features_extractor and ours.critic.features_extractor is ours.actor.features_extractor
    assert ours.normalize_images is False and ours.actor.normalize_images is False
    assert ours.critic.normalize_images is False
    # the constructor parameters a saved policy is rebuilt from hold them too
    data = ours._get_constructor_parameters()
    assert (data["n_critics"], data["activation_fn"], data["optimizer_class"]) == (3, nn.Tanh, th.optim.SGD)


@pytest.mark.parametrize("which", ["actor", "target"])
def test_one_side_of_the_hook_swaps_and_restores_only_that_actor(which):
    """``which='actor'`` or ``'target'`` puts the module in that actor's slot alone, and the layer-level
    hook (``set_layer`` / ``restore_layer`` of any slot) does the same; restoring gives back the very
    software Linear, and the other actor never changed."""
    policy = make_policy(time_steps=2, net_arch=dict(pi=[16, 16], qf=[8]))
    chosen, other = (policy.actor, policy.actor_target)[:: 1 if which == "actor" else -1]
    software, untouched = chosen.layer(2), other.layer(2)  # the output layer's slot
    module = FixedMatrix(*policy.mzi_layer_weight())
    policy.set_mzi_layer(module, which=which)
    assert chosen.mzi_layer is module and isinstance(other.mzi_layer, nn.Linear)
    policy.restore_software_mzi_layer(which=which)
    assert isinstance(chosen.mzi_layer, nn.Linear)
    head = FixedMatrix(software.weight.detach(), software.bias.detach())
    policy.set_layer(2, head, which=which)
    assert chosen.layer(2) is head and other.layer(2) is untouched
    assert chosen.software_layer(2) is software and chosen.layer_shape(2) == (3, 16)
    policy.restore_layer(2, which=which)
    assert chosen.layer(2) is software and other.layer(2) is untouched


def test_population_encoder_takes_its_range_and_the_layer_shape_is_out_by_in():
    kw = dict(net_arch=dict(pi=[16, 8], qf=[16]), encoding="population", pop_size=5, pop_range=2.0)
    model = PhotonicSNNTD3("SpikingMlpPolicy", "Pendulum-v1", policy_kwargs=kw, seed=0)
    actor = model.policy.actor
    np.testing.assert_allclose(actor.encoder.centres[0].numpy(), [-2, -1, 0, 1, 2])
    assert actor.encoder.sigma == pytest.approx(2 * 2.0 / 4)
    assert actor.mzi_shape == (8, 16)  # (out, in) of the 16 -> 8 hidden-to-hidden layer
