"""The LIF neuron: dynamics, resets, the threshold and the exact surrogate gradients; the population
encoder's fields."""

import math

import numpy as np
import pytest
import torch as th

from sb3_photonic_snn.snn import LIF, LIFConfig, PopulationEncoder, lif_unroll, spike, surrogate_derivative


def test_hard_and_soft_reset_dynamics():
    x = th.full((1, 1), 0.6)
    # v: 0.6, 0.9, 1.05 -> spike, reset to 0; 0.6, 0.9
    assert LIF()(x, time_steps=5).flatten().tolist() == [0, 0, 1, 0, 0]
    # soft: 1.05 - 1 = 0.05, then 0.625, 0.9125: no second spike within 5 steps
    assert LIF(LIFConfig(v_reset=None))(x, time_steps=5).flatten().tolist() == [0, 0, 1, 0, 0]
    strong = th.full((1, 1), 1.5)
    assert LIF()(strong, time_steps=3).flatten().tolist() == [1, 1, 1]
    # a (T, batch, n) input is stepped through as given
    seq = th.tensor([[[2.0]], [[0.0]], [[0.0]], [[2.0]]])
    assert LIF(LIFConfig(tau_mem=1.0))(seq).flatten().tolist() == [1, 0, 0, 1]


@pytest.mark.parametrize(
    ("surrogate", "alpha", "derivative"),
    [
        ("atan", 2.0, lambda x, a: a / 2 / (1 + (math.pi / 2 * a * x) ** 2)),
        ("atan", 3.0, lambda x, a: a / 2 / (1 + (math.pi / 2 * a * x) ** 2)),
        ("sigmoid", 4.0, lambda x, a: a * th.sigmoid(a * x) * (1 - th.sigmoid(a * x))),
    ],
)
def test_surrogate_gradient_is_exact(surrogate, alpha, derivative):
    x = th.linspace(-2, 2, 41, dtype=th.float64, requires_grad=True)
    s = spike(x, surrogate, alpha)
    assert th.equal(s.detach(), (x >= 0).double())
    s.sum().backward()
    th.testing.assert_close(x.grad, derivative(x.detach(), alpha))


def test_reset_is_detached():
    cur = th.full((1, 1), 1.2, requires_grad=True)
    LIF(LIFConfig(surrogate="sigmoid"))(cur, time_steps=2).sum().backward()
    # step 1 spikes (v=1.2) and resets to 0, so step 2 sees only the new input: v2 = 1.2, no path via v1
    s = th.sigmoid(th.tensor(4 * 0.2))
    expected = 2 * 4 * s * (1 - s)
    th.testing.assert_close(cur.grad.flatten()[0], expected.float())


@pytest.mark.parametrize("dtype", [th.float32, th.float64])
def test_spikes_come_back_as_zeros_and_ones_of_the_input_dtype_without_gradients(dtype):
    # inference (no surrogate): the step itself, as the input's float dtype, not a bool mask
    x = th.linspace(-1, 1, 9, dtype=dtype)
    with th.no_grad():
        s = spike(x)
        out = LIF()(th.full((2, 3), 1.5, dtype=dtype), time_steps=2)
    assert s.dtype == dtype and s.tolist() == [0.0] * 4 + [1.0] * 5
    assert out.dtype == dtype and out.numel() == 12
    assert th.equal(out, th.ones_like(out))  # 1.5 fires every step


@pytest.mark.parametrize("v_reset", [0.0, 0.5, 1.0, -1.0, None])
def test_the_membranes_rebuilt_for_autograd_follow_the_recursion_by_hand(v_reset):
    # v_t = beta v_{t-1} + I_t from v_{-1} = v_reset (0 when soft); after a spike v restarts from v_reset
    # (hard) or drops by v_th (soft): the graph's membranes and the array kernel's alike
    config = LIFConfig(tau_mem=2.5, v_threshold=2.0, v_reset=v_reset)
    current = th.tensor([[1.5], [1.8], [0.2], [2.4], [0.9]], dtype=th.float64).reshape(5, 1, 1)
    prev, expected = v_reset or 0.0, []
    for i in current.flatten().tolist():
        v = config.beta * prev + i
        expected.append(v)
        prev = (v - config.v_threshold if v_reset is None else v_reset) if v >= config.v_threshold else v
    graph_current = current.clone().requires_grad_(True)
    spikes, membranes, _ = lif_unroll(graph_current, None, config)
    values = lif_unroll(current, None, config)[1]
    th.testing.assert_close(membranes.detach().flatten(), th.tensor(expected, dtype=th.float64))
    th.testing.assert_close(values.flatten(), th.tensor(expected, dtype=th.float64))
    assert spikes.flatten().tolist() == [float(x >= config.v_threshold) for x in expected]


@pytest.mark.parametrize(("surrogate", "alpha"), [("atan", 3.0), ("sigmoid", 1.5)])
def test_a_lif_populations_gradient_uses_its_configured_sharpness(surrogate, alpha):
    # one step from rest 0: v = I, so d spike / d I is the surrogate at I - v_th with the config's alpha
    current = th.linspace(0.0, 2.0, 21, dtype=th.float64).reshape(1, 21).requires_grad_(True)
    LIF(LIFConfig(surrogate=surrogate, alpha=alpha))(current, time_steps=1).sum().backward()

    def spike_grad(sharpness):  # d spike / d x at x = I - v_th, straight from spike()
        x = th.linspace(-1.0, 1.0, 21, dtype=th.float64, requires_grad=True)
        spike(x, surrogate, sharpness).sum().backward()
        return x.grad

    th.testing.assert_close(current.grad.flatten(), spike_grad(alpha))
    assert not th.allclose(current.grad.flatten(), spike_grad(None))  # not the default sharpness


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
