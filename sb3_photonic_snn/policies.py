"""The spiking TD3 actor and policy, with the swappable MZI layer.

Actor: ``obs -> [encoder] -> L1 -> LIF -> L2 -> LIF -> ... -> mean over T -> L_out -> tanh``.  The MZI
layer is one hidden-to-hidden Linear of that chain; ``set_mzi_layer`` replaces it by any module that maps
``(batch, in) -> (batch, out)`` (the chip, a frozen matrix, a phase-parametrized layer).  The actor calls it
on all T spike vectors at once, so "batch" there is ``T * batch``.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, Literal

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from sb3_photonic_snn.proxy import ProxyActor
from sb3_photonic_snn.snn import LIF, LIFConfig, PopulationEncoder, RunningNormalizer
from sb3_photonic_snn.spiking_settings import AUTO, SpikingSettings, resolve_mzi_layer

MziWhich = Literal["both", "actor", "target"]


class SpaceError(ValueError, AssertionError):
    """A space the algorithm cannot handle.  Both a ValueError and the AssertionError that SB3 raises
    for it, so code written for either keeps working."""


def uncompiled(policy: Any) -> Any:
    """The policy itself when ``th.compile`` wrapped it (SB3 saves ``_orig_mod`` too: its GH#2137).

    :param policy: a policy, or the ``OptimizedModule`` that ``th.compile`` made of it.
    """
    return getattr(policy, "_orig_mod", policy)


class SpikingActor(BasePolicy):
    """Deterministic TD3 actor whose hidden layers are LIF populations simulated for ``time_steps`` steps.

    :param observation_space: the env's observation space.
    :param action_space: the env's (Box) action space.
    :param net_arch: the hidden sizes, e.g. ``[16, 16]``.
    :param features_extractor: SB3's features extractor module.
    :param features_dim: its output size.
    :param time_steps: T, the simulation steps per environment step.
    :param lif: the LIF populations' parameters.
    :param encoding: ``"direct"`` (the features as input current) or ``"population"``.
    :param pop_size: neurons per feature for the population encoding.
    :param pop_range: the range the population's preferred values span.
    :param mzi_layer: which hidden-to-hidden Linear is the chip's slot: ``"auto"`` (L2 when there is one),
        an index, or None.
    :param normalize_images: SB3's image normalization.
    :param obs_norm: normalize the features by running statistics before the encoder
        (:class:`~sb3_photonic_snn.snn.RunningNormalizer`, the zoo's ``normalize: true`` inside the actor).
    :param obs_clip: the bound of the normalized features.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        time_steps: int = 1,
        lif: LIFConfig | None = None,
        encoding: str = "direct",
        pop_size: int = 10,
        pop_range: float = 3.0,
        mzi_layer: int | str | None = AUTO,
        normalize_images: bool = True,
        obs_norm: bool = False,
        obs_clip: float = 10.0,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
            squash_output=True,
        )
        self.net_arch = list(net_arch)
        self.features_dim = features_dim
        self.time_steps = int(time_steps)
        self.lif_config = lif or LIFConfig()
        self.encoding = encoding
        self.pop_size = pop_size
        self.pop_range = pop_range
        self.mzi_index = resolve_mzi_layer(mzi_layer, len(self.net_arch))
        self.mzi_layer_arg = mzi_layer
        self.obs_norm, self.obs_clip = bool(obs_norm), float(obs_clip)

        # running normalization of the features before the encoder (shared with the target actor)
        self.normalizer: nn.Module = RunningNormalizer(features_dim, obs_clip) if obs_norm else nn.Identity()
        in_dim = features_dim
        if encoding == "population":
            self.encoder: nn.Module = PopulationEncoder(features_dim, pop_size, pop_range)
            in_dim = self.encoder.out_dim
        else:
            self.encoder = nn.Identity()
        sizes = [in_dim, *self.net_arch]
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.neurons = nn.ModuleList(LIF(self.lif_config) for _ in self.net_arch)
        self.head = nn.Linear(sizes[-1], get_action_dim(action_space))
        # slot (as a string) -> the software Linear a chip module replaced: registered, so that it stays a
        # parameter of the actor (device moves, and the fast path clears its stale gradient)
        self._software = nn.ModuleDict()
        self._last_spikes: list[th.Tensor] = []

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            features_dim=self.features_dim,
            features_extractor=self.features_extractor,
            time_steps=self.time_steps,
            lif=self.lif_config,
            encoding=self.encoding,
            pop_size=self.pop_size,
            pop_range=self.pop_range,
            mzi_layer=self.mzi_layer_arg,
            obs_norm=self.obs_norm,
            obs_clip=self.obs_clip,
        )
        return data

    def forward(self, obs: th.Tensor) -> th.Tensor:
        x = self.encoder(self.normalizer(self.extract_features(obs, self.features_extractor)))
        if not self.net_arch:
            return th.tanh(self.head(x))  # one affine layer: the output layer, in any module
        T = self.time_steps
        batch = x.shape[0]
        # Layer-major unroll: with a constant input current, L1 is computed once for all T steps.
        spikes = self.neurons[0](self.linears[0](x), time_steps=T)
        recorded = [spikes]
        for linear, neuron in zip(self.linears[1:], self.neurons[1:], strict=True):
            current = linear(spikes.reshape(T * batch, -1)).reshape(T, batch, -1)
            spikes = neuron(current)
            recorded.append(spikes)
        self._last_spikes = [s.detach() for s in recorded]
        head = self.head
        if not isinstance(head, nn.Linear):  # a chip module in the output slot: it sees the rate
            return th.tanh(head(spikes.sum(0) * (1 / T)))
        # the rate (mean over T) as count / T folded into the head: one op fewer than mean + linear
        return th.tanh(th.addmm(head.bias, spikes.sum(0), head.weight.T, alpha=1 / T))

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self(observation)

    # --- the layer slots: any Linear of the chain (0 = L1, ..., len(linears) = the output layer) --------

    @property
    def n_layers(self) -> int:
        """The affine layers of the chain: the hidden Linears and the output layer (the last index)."""
        return len(self.linears) + 1

    def layer_index(self, layer: int) -> int:
        """``layer`` checked: an index of the chain's affine layers, ``0 .. n_layers - 1``."""
        if isinstance(layer, bool) or not isinstance(layer, int) or not 0 <= layer < self.n_layers:
            raise ValueError(
                f"layer {layer!r} is not a layer of this actor: choose 0 (L1) .. {self.n_layers - 1} "
                "(the output layer)"
            )
        return layer

    def layer(self, layer: int) -> nn.Module:
        """The module computing affine layer ``layer`` (software, or a chip module put there)."""
        idx = self.layer_index(layer)
        return self.head if idx == len(self.linears) else self.linears[idx]

    def set_layer(self, layer: int, module: nn.Module) -> None:
        """Put ``module`` in slot ``layer``; the first software Linear is kept (:meth:`software_layer`)."""
        idx = self.layer_index(layer)
        current = self.layer(idx)
        if str(idx) not in self._software and isinstance(current, nn.Linear):
            self._software[str(idx)] = current
        self._put(idx, module)

    def restore_layer(self, layer: int) -> None:
        """Undo :meth:`set_layer`: the software Linear goes back in slot ``layer``."""
        idx = self.layer_index(layer)
        if str(idx) in self._software:
            self._put(idx, self._software.pop(str(idx)))

    def _put(self, idx: int, module: nn.Module) -> None:
        if idx == len(self.linears):
            self.head = module
        else:
            self.linears[idx] = module

    def software_layer(self, layer: int) -> nn.Linear:
        """The software Linear of slot ``layer`` (the one in the slot, or the one a chip module replaced)."""
        idx = self.layer_index(layer)
        found = self._software[str(idx)] if str(idx) in self._software else self.layer(idx)
        assert isinstance(found, nn.Linear)
        return found

    def layer_shape(self, layer: int) -> tuple[int, int]:
        """``(out, in)`` of affine layer ``layer``."""
        linear = self.software_layer(layer)
        return linear.out_features, linear.in_features

    def layer_macs(self) -> list[int]:
        """Multiply-accumulates of each affine layer per inference, as the actor computes them: L1 once
        (its input is constant over the T steps), each hidden-to-hidden layer T times, the output layer
        once (on the rate)."""
        T, last = self.time_steps, len(self.linears)
        macs = []
        for i in range(self.n_layers):
            out_dim, in_dim = self.layer_shape(i)
            macs.append(out_dim * in_dim * (T if 0 < i < last else 1))
        return macs

    # --- the MZI-layer hook: the slot the chip computes by default (L2) ---------------------------------

    @property
    def mzi_layer(self) -> nn.Module | None:
        """The module in the MZI slot, or None when the network has no hidden-to-hidden layer."""
        return None if self.mzi_index is None else self.linears[self.mzi_index]

    def _require_mzi(self) -> int:
        if self.mzi_index is None:
            raise ValueError(
                f"this actor has no MZI layer: net_arch={self.net_arch} has no hidden-to-hidden Linear "
                "(or mzi_layer=None was chosen), so there is nothing to map onto the chip"
            )
        return self.mzi_index

    def set_mzi_layer(self, module: nn.Module) -> None:
        """Put ``module`` in the MZI slot (:meth:`set_layer` of the MZI index)."""
        self.set_layer(self._require_mzi(), module)

    def restore_software_mzi_layer(self) -> None:
        """Undo ``set_mzi_layer``: put the software Linear back."""
        self.restore_layer(self._require_mzi())

    def mzi_layer_weight(self) -> tuple[th.Tensor, th.Tensor]:
        """The software weight ``(out, in)`` and bias ``(out,)`` of the MZI layer, detached copies."""
        layer = self.software_layer(self._require_mzi())
        return layer.weight.detach().clone(), layer.bias.detach().clone()

    @property
    def mzi_shape(self) -> tuple[int, int]:
        """``(out, in)`` of the MZI layer."""
        return self.layer_shape(self._require_mzi())

    def firing_rates(self) -> list[float]:
        """Mean firing rate of each spiking layer in the last forward (empty before the first one)."""
        return [float(s.mean()) for s in self._last_spikes]


class NormalizedFlatten(FlattenExtractor):
    """SB3's ``FlattenExtractor``, then the actor's running observation normalizer: the critics read the
    observations normalized as the actor does (``critic_obs_norm``; what the zoo's ``normalize`` gives
    both).  The module is the actor's own, so one set of statistics serves all four networks.

    :param observation_space: the env's observation space.
    :param normalizer: the actor's :class:`~sb3_photonic_snn.snn.RunningNormalizer`.
    """

    def __init__(self, observation_space: spaces.Space, normalizer: RunningNormalizer) -> None:
        super().__init__(observation_space)
        self.normalizer = normalizer

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.normalizer(super().forward(observations))


class SpikingTD3Policy(TD3Policy):
    """TD3 policy with a spiking actor and SB3's ``ContinuousCritic`` MLP critics.

    The spiking settings are keyword arguments too (all through ``policy_kwargs``, all restored by
    save/load): the fields of :class:`SpikingSettings`, checked before any module exists.

    :param observation_space: as SB3's ``TD3Policy``.
    :param action_space: as SB3's ``TD3Policy`` (a Box).
    :param lr_schedule: as SB3's ``TD3Policy``.
    :param net_arch: as SB3's ``TD3Policy``: a list, or ``dict(pi=[...], qf=[...])``.
    :param activation_fn: the critics' activation (the actor spikes).
    :param features_extractor_class: as SB3's ``TD3Policy``.
    :param features_extractor_kwargs: as SB3's ``TD3Policy``.
    :param normalize_images: as SB3's ``TD3Policy``.
    :param optimizer_class: as SB3's ``TD3Policy``.
    :param optimizer_kwargs: as SB3's ``TD3Policy``.
    :param n_critics: as SB3's ``TD3Policy``.
    :param share_features_extractor: as SB3's ``TD3Policy``.
    :param spiking: :class:`SpikingSettings` fields (``time_steps``, ``tau_mem``, ``v_threshold``,
        ``v_reset``, ``surrogate``, ``surrogate_alpha``, ``encoding``, ``pop_size``, ``pop_range``,
        ``mzi_layer``, ``obs_norm``, ``obs_clip``, ``proxy_target``).
    """

    actor: SpikingActor
    actor_target: SpikingActor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        **spiking: Any,
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise SpaceError(f"SpikingTD3Policy needs a Box action space, got {action_space}")
        if isinstance(observation_space, spaces.Dict) and features_extractor_class is FlattenExtractor:
            raise SpaceError(
                "You must use `SpikingMultiInputPolicy` when working with dict observation space, "
                "not SpikingMlpPolicy"
            )
        if net_arch is None:
            net_arch = dict(pi=[16, 16], qf=[32, 32])
        self.spiking = SpikingSettings.of(spiking, net_arch)
        flat = isinstance(observation_space, spaces.Box) and features_extractor_class is FlattenExtractor
        if self.spiking.obs_norm and not flat:
            raise SpaceError(
                "obs_norm normalizes flat Box observations (SpikingMlpPolicy's FlattenExtractor)"
            )
        self.lif_config = self.spiking.lif()
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            share_features_extractor,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(dataclasses.asdict(self.spiking))
        return data

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        if self.spiking.obs_norm:  # one set of statistics for actor and target, as VecNormalize has
            self.actor_target.normalizer = self.actor.normalizer
        if self.spiking.critic_obs_norm:  # and for the critics
            for critic in (self.critic, self.critic_target):
                critic.features_extractor = NormalizedFlatten(self.observation_space, self.actor.normalizer)
        self.proxy: ProxyActor | None = None
        if self.spiking.proxy_target is not None:  # the critics' target reads it instead of actor_target
            action_dim = get_action_dim(self.action_space)
            self.proxy = ProxyActor(self.actor.features_dim, action_dim, self.spiking.proxy_target)
            self.proxy.to(self.device)
            self.proxy.optimizer = self.optimizer_class(
                self.proxy.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
            )

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> SpikingActor:
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        kwargs.pop("activation_fn", None)
        sk = self.spiking
        return SpikingActor(
            **kwargs,
            time_steps=sk.time_steps,
            lif=self.lif_config,
            encoding=sk.encoding,
            pop_size=sk.pop_size,
            pop_range=sk.pop_range,
            mzi_layer=sk.mzi_layer,
            obs_norm=sk.obs_norm,
            obs_clip=sk.obs_clip,
        ).to(self.device)

    # --- the MZI-layer hook, for actor and target actor together ------------------------------------------

    def _actors(self, which: MziWhich) -> list[SpikingActor]:
        choices = {
            "both": [self.actor, self.actor_target],
            "actor": [self.actor],
            "target": [self.actor_target],
        }
        if which not in choices:
            raise ValueError(f"which must be one of {tuple(choices)}, got {which!r}")
        return choices[which]

    def set_layer(self, layer: int, module: nn.Module, which: MziWhich = "both") -> None:
        """Put ``module`` in slot ``layer`` of the actor, the target actor or both (the same object)."""
        for actor in self._actors(which):
            actor.set_layer(layer, module)

    def restore_layer(self, layer: int, which: MziWhich = "both") -> None:
        """The software Linear back in slot ``layer`` of the actor, the target actor or both."""
        for actor in self._actors(which):
            actor.restore_layer(layer)

    def set_mzi_layer(self, module: nn.Module, which: MziWhich = "both") -> None:
        """Swap the MZI layer of the actor, the target actor or both (the same module object)."""
        for actor in self._actors(which):
            actor.set_mzi_layer(module)

    def restore_software_mzi_layer(self, which: MziWhich = "both") -> None:
        for actor in self._actors(which):
            actor.restore_software_mzi_layer()

    def mzi_layer_weight(self) -> tuple[th.Tensor, th.Tensor]:
        """Software weight and bias of the (online) actor's MZI layer."""
        return self.actor.mzi_layer_weight()

    @property
    def has_mzi_layer(self) -> bool:
        return self.actor.mzi_index is not None

    def firing_rates(self) -> list[float]:
        return self.actor.firing_rates()


SpikingMlpPolicy = SpikingTD3Policy


class SpikingMultiInputPolicy(SpikingTD3Policy):
    """The spiking policy for dict observations: SB3's ``CombinedExtractor`` by default (as its
    ``MultiInputPolicy``), then the same spiking actor on the combined features.

    :param args: :class:`SpikingTD3Policy`'s arguments.
    :param kwargs: :class:`SpikingTD3Policy`'s keyword arguments.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(*args, **kwargs)
