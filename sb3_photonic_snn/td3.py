"""PhotonicSNNTD3: SB3's TD3 with a spiking-actor policy alias and firing-rate logging."""

from __future__ import annotations

from typing import Any, ClassVar

from stable_baselines3 import TD3
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.td3.policies import CnnPolicy, MultiInputPolicy, TD3Policy

from sb3_photonic_snn.policies import SpikingTD3Policy


class PhotonicSNNTD3(TD3):
    """TD3 whose actor may be a spiking network with one layer computed on a photonic chip.

    ``"SpikingMlpPolicy"`` selects :class:`SpikingTD3Policy`; ``"MlpPolicy"`` is SB3's ANN ``TD3Policy``,
    so ANN baselines run through the same class.  Everything else is SB3's TD3.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": TD3Policy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
        "SpikingMlpPolicy": SpikingTD3Policy,
    }

    def __init__(self, policy: str | type[TD3Policy], env: Any, *args: Any, **kwargs: Any) -> None:
        try:
            super().__init__(policy, env, *args, **kwargs)
        except AssertionError as err:  # SB3 asserts on the action space; users deserve a ValueError
            if "action space" in str(err):
                raise ValueError(str(err)) from err
            raise

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        super().train(gradient_steps, batch_size)
        self._record_firing_rates()

    def _record_firing_rates(self) -> None:
        if isinstance(self.policy, SpikingTD3Policy):
            for i, rate in enumerate(self.policy.firing_rates()):
                self.logger.record(f"snn/firing_rate_lif{i + 1}", rate)
