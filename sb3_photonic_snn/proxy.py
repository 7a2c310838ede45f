"""The proxy target actor: an ANN that imitates the spiking actor and stands in for the target actor.

A spiking target actor gives the critics' target a policy whose output jumps with every spike count; on
Walker2d-v4 a plain LIF actor collapses with it (Xu et al., NeurIPS 2025: 1862 against TD3's 4340, and
4314 with a proxy).  The proxy is a ReLU MLP with a tanh output, trained by mean squared error to output
what the actor outputs on replay states, one Adam step each time the actor is updated (on the actor's own
batch, whose actions the actor's update has computed anyway).  The critics' target then reads
``proxy(s')`` plus TD3's clipped smoothing noise.  The actor itself, what is deployed and what the chip
computes, is unchanged; the proxy exists only during training, in software, like the critics.
"""

from __future__ import annotations

import itertools

import torch as th
from torch import nn

__all__ = ["ProxyActor", "check_net_arch"]


def check_net_arch(net_arch: object) -> list[int] | None:
    """``net_arch`` as a list of hidden sizes, or None (no proxy); ValueError for anything else.

    :param net_arch: None, or a list of layer sizes (ints >= 1; an empty list is one affine layer).
    """
    if net_arch is None:
        return None
    if not isinstance(net_arch, list | tuple) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in net_arch
    ):
        raise ValueError(f"proxy_target must be None or a list of hidden sizes >= 1, got {net_arch!r}")
    return list(net_arch)


class ProxyActor(nn.Module):
    """``obs -> [Linear -> ReLU] * len(net_arch) -> Linear -> tanh``, the proxy for the target actor.

    :param obs_dim: the flat observation size.
    :param action_dim: the action size.
    :param net_arch: the hidden sizes (the paper's: ``[512, 512]``).
    """

    def __init__(self, obs_dim: int, action_dim: int, net_arch: list[int]) -> None:
        super().__init__()
        sizes = [obs_dim, *net_arch]
        layers: list[nn.Module] = []
        for a, b in itertools.pairwise(sizes):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.net = nn.Sequential(*layers, nn.Linear(sizes[-1], action_dim), nn.Tanh())
        self.optimizer: th.optim.Optimizer | None = None  # the policy sets it, as SB3 sets the actor's

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return self.net(obs.flatten(1))

    def imitate(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """One optimizer step of the mean squared error between ``self(obs)`` and ``actions`` (detached);
        returns the loss before the step."""
        assert self.optimizer is not None, "the proxy has no optimizer: the policy builds it"
        loss = nn.functional.mse_loss(self(obs), actions.detach())
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return loss.detach()
