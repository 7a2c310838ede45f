"""The spiking actor's settings, as ``policy_kwargs`` give them and save/load restores them, checked
before any module exists; and the choice of the MZI layer's slot."""

from __future__ import annotations

import dataclasses
from typing import Any

from sb3_photonic_snn.proxy import check_net_arch
from sb3_photonic_snn.snn import ENCODINGS, LIFConfig

__all__ = ["AUTO", "SpikingSettings", "resolve_mzi_layer"]

AUTO = "auto"


def resolve_mzi_layer(mzi_layer: int | str | None, n_hidden: int) -> int | None:
    """Index of the Linear that the chip computes (0 = L1), or None when there is none.

    ``"auto"`` means the first hidden-to-hidden layer if the network has one.  An explicit index must name
    a hidden-to-hidden Linear, i.e. lie in ``1 .. n_hidden - 1``.
    """
    if mzi_layer is None:
        return None
    if mzi_layer == AUTO:
        return 1 if n_hidden >= 2 else None
    if isinstance(mzi_layer, bool) or not isinstance(mzi_layer, int):
        raise ValueError(f"mzi_layer must be an int, 'auto' or None, got {mzi_layer!r}")
    if not 1 <= mzi_layer <= n_hidden - 1:
        valid = f"1..{n_hidden - 1}" if n_hidden >= 2 else "none (fewer than 2 hidden layers)"
        raise ValueError(
            f"mzi_layer={mzi_layer} is out of range: it must index a hidden-to-hidden Linear "
            f"(L1 is 0); valid indices for net_arch with {n_hidden} hidden layers: {valid}"
        )
    return mzi_layer


@dataclasses.dataclass(frozen=True)
class SpikingSettings:
    """The spiking actor's settings, as ``policy_kwargs`` give them and save/load restores them.

    :param time_steps: T >= 1, the simulation steps per environment step.
    :param tau_mem: the membrane time constant (:class:`~sb3_photonic_snn.snn.LIFConfig`).
    :param v_threshold: the firing threshold.
    :param v_reset: the hard-reset potential, or None for a soft reset.
    :param surrogate: ``"atan"`` or ``"sigmoid"``.
    :param surrogate_alpha: the surrogate's sharpness (None: its default).
    :param encoding: ``"direct"`` or ``"population"``.
    :param pop_size: neurons per feature (population encoding).
    :param pop_range: the range of the population's preferred values.
    :param mzi_layer: the chip's slot: ``"auto"`` (L2 when there is one), an index of a
        hidden-to-hidden Linear, or None.
    :param obs_norm: normalize the observations inside the actor by running statistics (the zoo's
        ``normalize: true`` for the actor alone; the critics see raw observations).
    :param obs_clip: the bound of the normalized observations (``VecNormalize``'s 10).
    :param critic_obs_norm: the critics read the observations normalized with the same statistics (with
        ``obs_norm``: the zoo's ``normalize: true`` for all four networks).
    :param proxy_target: hidden sizes of an ANN proxy that stands in for the target actor in the critics'
        target (:mod:`~sb3_photonic_snn.proxy`), or None: the spiking target actor, as TD3 has it.
    """

    time_steps: int = 1
    tau_mem: float = 2.0
    v_threshold: float = 1.0
    v_reset: float | None = 0.0
    surrogate: str = "atan"
    surrogate_alpha: float | None = None
    encoding: str = "direct"
    pop_size: int = 10
    pop_range: float = 3.0
    mzi_layer: int | str | None = AUTO
    obs_norm: bool = False
    obs_clip: float = 10.0
    critic_obs_norm: bool = False
    proxy_target: list[int] | None = None

    @staticmethod
    def of(given: dict[str, Any], net_arch: list[int] | dict[str, list[int]]) -> SpikingSettings:
        """The settings from keyword arguments, checked (with the actor's ``net_arch``) before any
        module exists; an unknown name is a TypeError, as for any keyword argument."""
        known = {f.name for f in dataclasses.fields(SpikingSettings)}
        unknown = sorted(set(given) - known)
        if unknown:
            raise TypeError(
                f"SpikingTD3Policy got unexpected keyword argument(s) {unknown}; "
                f"the spiking ones: {sorted(known)}"
            )
        if "proxy_target" in given:
            given = {**given, "proxy_target": check_net_arch(given["proxy_target"])}
        settings = SpikingSettings(**given)
        T = settings.time_steps
        if not (isinstance(T, int) and not isinstance(T, bool)) or T < 1:
            raise ValueError(f"time_steps (T) must be an int >= 1, got {T!r}")
        if settings.encoding not in ENCODINGS:
            raise ValueError(f"unknown encoding {settings.encoding!r}; choose one of {ENCODINGS}")
        actor_arch = net_arch["pi"] if isinstance(net_arch, dict) else net_arch
        if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in actor_arch):
            raise ValueError(f"the actor's net_arch must list layer sizes >= 1, got {actor_arch!r}")
        resolve_mzi_layer(settings.mzi_layer, len(actor_arch))
        if not isinstance(settings.obs_norm, bool):
            raise ValueError(f"obs_norm must be True or False, got {settings.obs_norm!r}")
        if not isinstance(settings.critic_obs_norm, bool) or (
            settings.critic_obs_norm and not settings.obs_norm
        ):
            raise ValueError(
                "critic_obs_norm (the critics read the actor's normalized observations) must be True or "
                f"False, and True needs obs_norm=True; got {settings.critic_obs_norm!r} with obs_norm="
                f"{settings.obs_norm!r}"
            )
        clip = settings.obs_clip
        if isinstance(clip, bool) or not isinstance(clip, int | float) or not 0 < clip < float("inf"):
            raise ValueError(f"obs_clip must be a finite number > 0, got {clip!r}")
        settings.lif()  # the neuron's own checks
        return settings

    def lif(self) -> LIFConfig:
        """The LIF populations' parameters."""
        return LIFConfig(self.tau_mem, self.v_threshold, self.v_reset, self.surrogate, self.surrogate_alpha)
