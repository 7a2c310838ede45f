"""The LIF neuron: dynamics, resets and the exact surrogate gradients."""

import math

import pytest
import torch as th

from sb3_photonic_snn.snn import LIF, LIFConfig, spike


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
