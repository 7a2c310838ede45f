"""The hand-written passes give what autograd gives on the same modules: values and every gradient."""

import copy

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule
from stable_baselines3.td3.policies import TD3Policy

from sb3_photonic_snn import SpikingTD3Policy
from sb3_photonic_snn.fast import kernels, passes
from sb3_photonic_snn.fast.critic import TwinCritic
from sb3_photonic_snn.mzi_layers import StaticMZILayer
from sb3_photonic_snn.snn import lif_unroll

OBS = spaces.Box(-5.0, 5.0, (7,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (3,), np.float32)
ARCH = dict(pi=[16, 16], qf=[32, 32])


def _batch(n=64, seed=0):
    g = th.Generator().manual_seed(seed)
    return th.randn(n, 7, generator=g) * 2, th.rand(n, 3, generator=g) * 2 - 1


def _compare_actor(actor, margins=(), extra_loss=None):
    """The pass against autograd of ``<actions, grad_action>`` (plus ``extra_loss(obs)`` when given)."""
    obs, grad_action = _batch()
    ours = passes.actor_pass(actor, margins=margins)
    assert ours is not None
    actions = actor(obs)
    loss = (actions * grad_action).sum()
    (loss if extra_loss is None else loss + extra_loss(obs)).backward()
    expected = {n: p.grad.clone() for n, p in actor.named_parameters() if p.grad is not None}
    for p in actor.parameters():
        p.grad = None
    keep: list = []
    with th.no_grad():
        got = ours.forward(obs, keep)
        ours.backward(keep, got, grad_action)
    th.testing.assert_close(got, actions.detach(), rtol=0, atol=0)
    written = {n: p.grad for n, p in actor.named_parameters() if p.grad is not None}
    assert written.keys() == expected.keys()
    for name, grad in expected.items():
        th.testing.assert_close(written[name], grad, rtol=1e-5, atol=1e-6, msg=name)


@pytest.mark.parametrize("T", [1, 4])
@pytest.mark.parametrize(
    "neuron",
    [
        dict(),
        dict(v_reset=None),
        dict(v_reset=0.2, tau_mem=4.0),
        dict(surrogate="sigmoid", v_threshold=0.5),
        dict(encoding="population", pop_size=4),
    ],
)
def test_spiking_actor_pass_matches_autograd(T, neuron):
    th.manual_seed(1)
    policy = SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH, time_steps=T, **neuron)
    _compare_actor(policy.actor)


@pytest.mark.parametrize("pi", [[], [12], [12, 10, 8]], ids=["no-hidden-layer", "one", "three"])
def test_spiking_actor_pass_matches_autograd_at_any_depth(pi):
    th.manual_seed(2)
    arch = dict(pi=pi, qf=[32, 32])
    _compare_actor(SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=arch, time_steps=2).actor)


def test_spiking_actor_pass_with_a_static_chip_layer_leaves_it_frozen():
    th.manual_seed(2)
    policy = SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH, time_steps=4)
    weight, bias = policy.actor.mzi_layer_weight()
    policy.actor.set_mzi_layer(StaticMZILayer(weight.numpy() * 0.9, bias.numpy()))
    _compare_actor(policy.actor)


@pytest.mark.parametrize("layers", [[0], [2], [0, 2]], ids=["L1", "output", "L1-and-output"])
def test_spiking_actor_pass_with_chip_layers_anywhere_matches_autograd(layers):
    th.manual_seed(4)
    policy = SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH, time_steps=4)
    for layer in layers:
        linear = policy.actor.software_layer(layer)
        weight, bias = linear.weight.detach().numpy(), linear.bias.detach().numpy()
        policy.actor.set_layer(layer, StaticMZILayer(weight * 0.9, bias))
    _compare_actor(policy.actor)


@pytest.mark.parametrize("T", [1, 4])
def test_the_membrane_margin_adds_its_hinge_to_the_actor_gradient(T):
    th.manual_seed(3)
    policy = SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH, time_steps=T)
    actor = policy.actor
    weight, bias = actor.mzi_layer_weight()
    actor.set_mzi_layer(StaticMZILayer(weight.numpy(), bias.numpy()))
    config = actor.neurons[1].config
    width = passes.margin_widths(np.linspace(0.1, 0.4, 16), 3.0, config.beta, T)
    # the widths by hand: 3 sigma, times sqrt(1 + beta^2 + ...) at each step
    assert width[-1, 0, 0] == pytest.approx(0.3 * np.sqrt(sum(config.beta ** (2 * k) for k in range(T))))
    margin = passes.Margin(1, width, weight=2.0)
    membranes = []

    def hinge(obs):  # the chip-fed membranes rebuilt in the graph, the hinge written out
        spikes = actor.neurons[0](actor.linears[0](obs), time_steps=T)
        current = actor.linears[1](spikes.reshape(T * len(obs), -1)).reshape(T, len(obs), -1)
        v = lif_unroll(current, None, config)[1]
        membranes.append(v.detach())
        return _hinge(v, width, config)

    _compare_actor(actor, [margin], hinge)
    inside = ((membranes[0] - config.v_threshold).abs() < th.from_numpy(width)).float().mean().item()
    assert 0.05 < margin.band_fraction == pytest.approx(inside)  # the hinge was active on this batch


@pytest.mark.parametrize("T", [1, 4])
def test_a_margin_on_the_first_population_adds_its_hinge_there(T):
    """L1 on the chip (``hardware.layers`` with 0): the hinge is on LIF1's membranes, fed by L1's
    constant current, and reaches L1's gradient through the first population's backward."""
    th.manual_seed(4)
    policy = SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH, time_steps=T)
    actor = policy.actor
    config = actor.neurons[0].config
    n = actor.linears[0].out_features
    width = passes.margin_widths(np.linspace(0.2, 0.5, n), 3.0, config.beta, T)
    margin = passes.Margin(0, width, weight=2.0)

    def hinge(obs):  # LIF1's membranes rebuilt in the graph from L1's current, the hinge written out
        v = lif_unroll(actor.linears[0](obs), T, config)[1]
        return _hinge(v, width, config)

    _compare_actor(actor, [margin], hinge)
    assert margin.band_fraction > 0.05  # the hinge was active on this batch


def test_margins_on_both_chip_fed_populations_add_both_hinges():
    """L1 and L2 on chips (the whole actor): a hinge on each LIF population, each with its own widths,
    summed into the actor's loss; against autograd of both written out."""
    T = 4
    th.manual_seed(5)
    policy = SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH, time_steps=T)
    actor = policy.actor
    configs = [n.config for n in actor.neurons]
    widths = [
        passes.margin_widths(np.linspace(lo, lo + 0.3, 16), 3.0, c.beta, T)
        for lo, c in zip((0.2, 0.1), configs, strict=True)
    ]
    margins = [passes.Margin(i, w, weight=2.0) for i, w in enumerate(widths)]

    def hinges(obs):
        spikes = actor.neurons[0](actor.linears[0](obs), time_steps=T)
        v1 = lif_unroll(actor.linears[0](obs), T, configs[0])[1]
        current = actor.linears[1](spikes.reshape(T * len(obs), -1)).reshape(T, len(obs), -1)
        v2 = lif_unroll(current, None, configs[1])[1]
        return _hinge(v1, widths[0], configs[0]) + _hinge(v2, widths[1], configs[1])

    _compare_actor(actor, margins[::-1], hinges)  # the order given does not matter
    assert min(m.band_fraction for m in margins) > 0.02  # both hinges were active on this batch


def _hinge(v, width, config, weight=2.0):
    return weight * th.relu(1 - (v - config.v_threshold).abs() / th.from_numpy(width)).mean()


def test_mlp_actor_pass_matches_autograd():
    th.manual_seed(3)
    policy = TD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH)
    _compare_actor(policy.actor)


def test_unsupported_actors_fall_back_to_autograd():
    policy = TD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH, activation_fn=th.nn.Tanh)
    assert passes.actor_pass(policy.actor) is None
    spiking = SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH)
    spiking.actor.linears[0].weight.requires_grad_(False)
    assert passes.actor_pass(spiking.actor) is None


def test_twin_critic_matches_autograd_and_keeps_sb3_parameters():
    th.manual_seed(4)
    policy = TD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH)
    critic, target = policy.critic, policy.critic_target
    before = {k: v.clone() for k, v in critic.state_dict().items()}
    params = list(critic.parameters())
    twin = TwinCritic(kernels.twin_layers(critic), kernels.twin_layers(target))
    assert list(critic.parameters()) == params  # same Parameter objects, now views of one tensor
    for k, v in critic.state_dict().items():
        th.testing.assert_close(v, before[k], rtol=0, atol=0)
    obs, actions = _batch(seed=5)
    y = th.randn(len(obs), 1)
    # the critic loss and its gradient
    qs = critic(obs, actions)
    loss = sum(th.nn.functional.mse_loss(q, y) for q in qs)
    expected = th.autograd.grad(loss, params)
    got_loss = twin.loss_and_grads(th.cat([obs, actions], 1), y)
    th.testing.assert_close(got_loss, loss.detach(), rtol=1e-6, atol=1e-6)
    for p, g in zip(params, expected, strict=True):
        th.testing.assert_close(p.grad, g, rtol=1e-5, atol=1e-6)
    # the actor's view of Q1: value and gradient with respect to the action
    a = actions.clone().requires_grad_(True)
    q1 = critic.q1_forward(obs, a)
    (ga,) = th.autograd.grad(-q1.mean(), a)
    got_q1, got_ga = twin.q1_and_input_grad(th.cat([obs, actions], 1), -1 / len(obs), slice(7, None))
    th.testing.assert_close(got_q1, q1.detach(), rtol=1e-6, atol=1e-6)
    th.testing.assert_close(got_ga, ga, rtol=1e-5, atol=1e-7)
    # target Q values and Polyak averaging through the flat storage
    th.testing.assert_close(twin.target_q(th.cat([obs, actions], 1)), th.stack(target(obs, actions)))
    expected_target = [
        0.9 * t + 0.1 * s for s, t in zip(critic.parameters(), target.parameters(), strict=True)
    ]
    twin.polyak(0.1)
    for t, e in zip(target.parameters(), expected_target, strict=True):
        th.testing.assert_close(t, e)


def test_fused_adam_like_keeps_an_adam_already_fused_or_foreach_and_copies_the_settings():
    p = [th.nn.Parameter(th.randn(3))]
    for kept in (th.optim.Adam(p, fused=True), th.optim.Adam(p, foreach=True), th.optim.SGD(p, lr=0.1)):
        assert kernels.fused_adam_like(kept) is kept
    plain = th.optim.Adam(p, lr=3e-4, betas=(0.8, 0.9), eps=1e-6, weight_decay=0.1)
    fused = kernels.fused_adam_like(plain)
    assert fused is not plain and fused.param_groups[0]["fused"]
    for key in ("lr", "betas", "eps", "weight_decay", "amsgrad", "maximize"):
        assert fused.param_groups[0][key] == plain.param_groups[0][key], key


def test_adam_step_takes_in_a_parameter_added_to_its_group():
    """The cached lists (kept while the gradients stay the same tensors, as on the fast path) are
    rebuilt when the group gains a parameter: the new one is stepped too."""
    ps = [th.nn.Parameter(th.randn(4)) for _ in range(2)]
    for q in ps:
        q.grad = th.randn(4)
    optimizer = th.optim.Adam(ps, lr=0.1, fused=True)
    for _ in range(2):
        kernels.adam_step(optimizer)
    new = th.nn.Parameter(th.zeros(4))
    new.grad = th.ones(4)
    optimizer.param_groups[0]["params"].append(new)
    kernels.adam_step(optimizer)
    th.testing.assert_close(new.detach(), th.full((4,), -0.1))  # Adam's first step: -lr sign(grad)


@pytest.mark.parametrize("same_grad_tensors", [False, True], ids=["new-grads", "grads-in-place"])
@pytest.mark.parametrize("weight_decay", [0.0, 1e-2])
def test_adam_step_is_adam(weight_decay, same_grad_tensors):
    """Parameters and step counters are Adam's, with new gradient tensors at every step or the same ones
    written in place (as the fast path's passes do, so that its cached lists serve), and across a state
    loaded from a copy (new tensors, as a saved model's) mid-run."""
    th.manual_seed(6)
    ps = [th.nn.Parameter(th.randn(5, 3)) for _ in range(3)]
    qs = [th.nn.Parameter(p.detach().clone()) for p in ps]
    kw = dict(lr=1e-2, fused=True, weight_decay=weight_decay)
    ref, ours = th.optim.Adam(ps, **kw), th.optim.Adam(qs, **kw)
    for p, q in zip(ps, qs, strict=True):
        p.grad, q.grad = th.zeros(5, 3), th.zeros(5, 3)
    for i in range(6):
        for p, q in zip(ps, qs, strict=True):
            g = th.randn(5, 3)
            if same_grad_tensors:
                p.grad.copy_(g)
                q.grad.copy_(g)
            else:
                p.grad, q.grad = g.clone(), g.clone()
        ref.step()
        kernels.adam_step(ours)
        if i == 2:
            ours.load_state_dict(copy.deepcopy(ours.state_dict()))
    for p, q in zip(ps, qs, strict=True):
        th.testing.assert_close(p, q, rtol=0, atol=0)
    assert [float(ours.state[q]["step"]) for q in qs] == [6.0] * 3


@pytest.mark.parametrize("variant", [dict(amsgrad=True), dict(decoupled_weight_decay=True)])
def test_adam_step_leaves_the_variants_it_does_not_run_to_adam(variant):
    """AMSGrad and decoupled weight decay (AdamW's) go through ``Optimizer.step``: Adam's values."""
    th.manual_seed(4)
    ps = [th.nn.Parameter(th.randn(5, 3)) for _ in range(2)]
    qs = [th.nn.Parameter(p.detach().clone()) for p in ps]
    kw = dict(lr=1e-2, fused=True, weight_decay=0.1, **variant)
    ref, ours = th.optim.Adam(ps, **kw), th.optim.Adam(qs, **kw)
    for _ in range(4):
        for p, q in zip(ps, qs, strict=True):
            p.grad = th.randn(5, 3)
            q.grad = p.grad.clone()
        ref.step()
        kernels.adam_step(ours)
    for p, q in zip(ps, qs, strict=True):
        th.testing.assert_close(p, q, rtol=0, atol=0)


@pytest.mark.parametrize("fused, step_calls", [(True, 1), (False, 4)])
def test_adam_step_runs_the_kernels_itself_past_the_first_step(fused, step_calls):
    """A fused Adam goes through ``Optimizer.step`` (and its hooks) only for its first step, which creates
    its state; an Adam adam_step does not take over goes through it every time."""
    p = th.nn.Parameter(th.randn(4))
    p.grad = th.randn(4)
    optimizer = th.optim.Adam([p], fused=fused)
    calls = []
    optimizer.register_step_pre_hook(lambda *_: calls.append(1))
    for _ in range(4):
        kernels.adam_step(optimizer)
    assert len(calls) == step_calls


@pytest.mark.parametrize("policy_class", [TD3Policy, SpikingTD3Policy])
def test_rollout_forward_on_arrays_matches_the_torch_pass(policy_class):
    th.manual_seed(7)
    kwargs = dict(time_steps=4, v_threshold=0.5) if policy_class is SpikingTD3Policy else {}
    policy = policy_class(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH, **kwargs)
    ours = passes.actor_pass(policy.actor)
    obs, _ = _batch(n=20, seed=8)
    with th.no_grad():
        expected = ours.forward(obs)
    got = np.concatenate([ours.forward_numpy(o[None].numpy().astype(np.float64)) for o in obs])
    np.testing.assert_allclose(got, expected.numpy(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("index, tile", [(1, None), (0, 4), (2, 4)])
def test_spiking_actor_pass_trains_a_phase_layer_as_autograd_does(index, tile):
    """Hardware-aware training on the fast path: dL/dW from the hand-written pass, pushed once through
    the mesh model (all tiles at once for a tiled layer: L1, 16 x 7 on 4 x 2 tiles of 4, and the output
    layer, 3 x 16 on 1 x 4, both with padded edge tiles), gives autograd's phase, gain and bias
    gradients; the weight follows every change."""
    from sb3_photonic_snn.mzi_layers import PhaseMZILayer, TiledPhaseLayer
    from sb3_photonic_snn.photonics import Topology

    th.manual_seed(5)
    policy = SpikingTD3Policy(OBS, ACT, ConstantSchedule(1e-3), net_arch=ARCH, time_steps=4)
    software = policy.actor.software_layer(index)
    weight, bias = software.weight.detach().double().numpy(), software.bias.detach().numpy()
    if tile is None:
        layer = PhaseMZILayer.from_weight(Topology.build("paper", 16), weight, bias)
    else:
        layer = TiledPhaseLayer.from_weight(Topology.build("paper", tile), weight, bias)
    policy.actor.set_layer(index, layer)
    _compare_actor(policy.actor)
    ours = passes.actor_pass(policy.actor)
    with th.no_grad():
        layer.phases.add_(0.3)  # an optimizer step moves the phases in place
        obs = _batch()[0]
        th.testing.assert_close(ours.forward(obs), policy.actor(obs), rtol=0, atol=0)
        np.testing.assert_allclose(
            ours.forward_numpy(obs[:1].numpy()), policy.actor(obs[:1]).numpy(), atol=1e-6
        )


@pytest.mark.parametrize("n", [2, 7, 16])
def test_paper_mesh_model_on_arrays_matches_the_torch_model_and_autograd(n):
    from sb3_photonic_snn.fast.mesh_model import PaperMeshModel
    from sb3_photonic_snn.photonics import Topology

    topology = Topology.build("paper", n)
    rng = np.random.default_rng(n)
    phases, log_gain = rng.uniform(0, 4 * np.pi, topology.n_controls), -0.4
    grad_weight = rng.normal(size=(n, n))
    p = th.tensor(phases, requires_grad=True)
    g = th.tensor(log_gain, dtype=th.float64, requires_grad=True)
    weight = g.exp() * topology.ideal_matrix(p)
    weight.backward(th.as_tensor(grad_weight))
    model = PaperMeshModel(topology)
    built = model.forward(phases, log_gain)
    np.testing.assert_allclose(built.weight, weight.detach().numpy(), rtol=0, atol=1e-14)
    grad, grad_log_gain = model.backward(built, grad_weight, phases)
    np.testing.assert_allclose(grad, p.grad.numpy(), rtol=0, atol=1e-13)
    assert grad_log_gain == pytest.approx(g.grad.item(), abs=1e-13)
