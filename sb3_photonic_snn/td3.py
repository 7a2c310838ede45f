"""PhotonicSNNTD3: SB3's TD3 with a spiking-actor policy alias, the fast update, and the chip slots.

The algorithm is SB3's; :class:`~sb3_photonic_snn.fast.FastPath` runs the same math with fewer ops.  The
chip verbs (``map_to_chip``, ``install_hardware`` ...: :mod:`sb3_photonic_snn.chip_verbs`) delegate to
``model.hardware`` (:mod:`sb3_photonic_snn.chip_slots`); saving and loading them without pickle is
:mod:`sb3_photonic_snn.persistence`.
"""

from __future__ import annotations

import contextlib
import pathlib
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.td3.policies import CnnPolicy, MultiInputPolicy, TD3Policy

from sb3_photonic_snn import persistence
from sb3_photonic_snn.chip_slots import ChipSlots
from sb3_photonic_snn.chip_verbs import ChipVerbs
from sb3_photonic_snn.fast import FastPath, kernels
from sb3_photonic_snn.fast.step import MARGIN_NEEDS_FAST_PATH, PROXY_NEEDS_FAST_PATH
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.policies import SpaceError, SpikingMultiInputPolicy, SpikingTD3Policy, uncompiled
from sb3_photonic_snn.proxy import ProxyActor
from sb3_photonic_snn.snn import RunningNormalizer


def _spec_id(env: Any) -> str | None:
    """The gymnasium id of an env or a one-env VecEnv, if it has one (saved so evaluate can check it)."""
    inner = env.envs[0] if hasattr(env, "envs") and len(env.envs) else env
    spec = getattr(inner, "spec", None) or getattr(getattr(inner, "unwrapped", None), "spec", None)
    return getattr(spec, "id", None)


def _mzi_slot_state(name: str, doc: str) -> property:
    """A model attribute that reads and writes the MZI slot's ``name`` (``model.hardware.mzi``)."""
    return property(
        lambda self: getattr(self.hardware.mzi, name),
        lambda self, value: setattr(self.hardware.mzi, name, value),
        doc=f"{doc} (``model.hardware.mzi.{name}``)",
    )


class PhotonicSNNTD3(ChipVerbs, TD3):
    """TD3 whose actor may be a spiking network with layers computed on photonic chips.

    ``"SpikingMlpPolicy"`` selects :class:`SpikingTD3Policy`; ``"MlpPolicy"`` is SB3's ANN ``TD3Policy``,
    so ANN baselines run through the same class.  The chip slots are ``model.hardware``
    (:class:`~sb3_photonic_snn.chip_slots.ChipSlots`); the MZI layer's state is ``calibration`` (the last
    :class:`CalibrationResult`), ``backend`` (the chip) and ``hardware_mode`` ('static', 'live', 'phase'
    or None).  ``save`` stores every slot as JSON/.npy entries in the zip; ``load`` restores them (pass
    ``backend=`` for a chip that is not a ``SimulatedChip``).

    :param policy: ``"SpikingMlpPolicy"``, ``"SpikingMultiInputPolicy"``, one of SB3's TD3 policies, or a
        policy class.
    :param env: the environment (an id, an env or a VecEnv), as for SB3's TD3.
    :param args: SB3's TD3 positional arguments.
    :param fast: train on the fast path (:class:`~sb3_photonic_snn.fast.FastPath`: the same math as SB3's,
        fewer ops); False: SB3's code.
    :param train_with_read_noise: the actor's updates with a static chip layer add the chip's measured read
        noise to its output (rollouts and evaluation stay exact); on in the train command's ``best``
        mapping (four times smaller paper's metric on Pendulum-v1: ``docs/benchmarks/pipeline.md``).
    :param threshold_margin: weight ``w`` (> 0) of a hinge that pushes the membranes a static chip layer
        feeds out of the band where the live chip's noise flips spikes (fast path only,
        :class:`~sb3_photonic_snn.fast.passes.Margin`); 0, off, by default: no gain measured at 2 and 10.
    :param live_reads: readouts a live chip layer averages into each forward (1, the paper's chip: one
        reading per input vector); the read noise falls as 1/sqrt(live_reads), the chip's time and
        energy per forward grow as many times.
    :param chip_digital: each static or live chip layer gets a digital side, a per-output gain and bias
        after the chip's reading (:class:`~sb3_photonic_snn.mzi_layers.DigitalSide`), trained with the
        actor's updates by an Adam of its own at the actor's learning rate: with every layer on chips,
        the only part of the actor that still learns.
    :param kwargs: SB3's TD3 keyword arguments (``learning_rate``, ``buffer_size``, ``policy_kwargs``...).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": TD3Policy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
        "SpikingMlpPolicy": SpikingTD3Policy,
        "SpikingMultiInputPolicy": SpikingMultiInputPolicy,
    }

    def __init__(
        self,
        policy: str | type[TD3Policy],
        env: Any,
        *args: Any,
        fast: bool = True,  # these five defaults are safe_zip.MODEL_FLAGS' (a test keeps them equal)
        train_with_read_noise: bool = False,
        threshold_margin: float = 0.0,
        live_reads: int = 1,
        chip_digital: bool = False,
        **kwargs: Any,
    ) -> None:
        self.fast = fast
        self._fast: FastPath | None = None
        # every slot's chip state; the MZI slot's also as the properties below
        self.hardware = ChipSlots(self)
        self.train_with_read_noise = train_with_read_noise
        self.threshold_margin = float(threshold_margin)
        if not (isinstance(live_reads, int) and not isinstance(live_reads, bool) and live_reads >= 1):
            raise ValueError(f"live_reads must be an int >= 1, got {live_reads!r}")
        self.live_reads = live_reads
        self.chip_digital = bool(chip_digital)
        self.env_id: str | None = env if isinstance(env, str) else _spec_id(env)
        try:
            super().__init__(policy, env, *args, **kwargs)
        except AssertionError as err:  # SB3 asserts on the action space: keep that, and be a ValueError too
            if "action space" in str(err) and not isinstance(err, SpaceError):
                raise SpaceError(str(err)) from err
            raise

    # --- the MZI slot's state, under the paper pipeline's names (kept in model.hardware.mzi) -------------

    calibration = _mzi_slot_state("calibration", "The MZI layer's last calibration (a CalibrationResult).")
    backend = _mzi_slot_state("backend", "The MZI layer's chip (a PhotonicBackend).")
    hardware_mode = _mzi_slot_state(
        "mode", "What computes the MZI layer: 'static', 'live', 'phase', 'custom' or None (software)."
    )

    # --- training -----------------------------------------------------------------------------------------

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.fast:
            self.actor.optimizer = kernels.fused_adam_like(self.actor.optimizer)
            self.critic.optimizer = kernels.fused_adam_like(self.critic.optimizer)
        self._fast = FastPath(self)
        if self.proxy is not None and not self._fast.ok:
            raise ValueError(PROXY_NEEDS_FAST_PATH)

    @property
    def proxy(self) -> ProxyActor | None:
        """The ANN proxy for the target actor (``policy_kwargs`` ``proxy_target``), or None."""
        return getattr(uncompiled(self.policy), "proxy", None)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        if self.proxy is not None:  # its Adam state, beside the actor's and the critic's
            state_dicts = [*state_dicts, "policy.proxy.optimizer"]
        return state_dicts, variables

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        fast = self._fast is not None and self._fast.ok
        if not fast and self.threshold_margin and self._has_static_chip_layer():
            raise ValueError(MARGIN_NEEDS_FAST_PATH)  # the fast path checks its own when it builds the pass
        if fast:
            self._fast.train(gradient_steps, batch_size)
        else:  # SB3's update; a phase layer (shared by actor and target) kept out of its Polyak update
            unlisted = (
                self.hardware.phase_layer_unlisted()
                if self.hardware.phase_optimizers()
                else contextlib.nullcontext()
            )
            with unlisted, self.hardware.digital_steps_after(self.actor.optimizer):
                super().train(gradient_steps, batch_size)
        self.hardware.step_phase_layer()

    def _has_static_chip_layer(self) -> bool:
        """Whether a static chip module computes a layer of the actor (the margin's precondition)."""
        return self.hardware_mode == "static" or any(s.mode == "static" for s in self.hardware.installed())

    def _store_transition(
        self, replay_buffer: Any, buffer_action: np.ndarray, new_obs: Any, *args: Any
    ) -> None:
        """SB3's, after the actor's running observation statistics (``obs_norm``) take in ``new_obs``:
        they move while the model trains, as ``VecNormalize``'s do, and only then."""
        normalizer = getattr(getattr(uncompiled(self.policy), "actor", None), "normalizer", None)
        if isinstance(normalizer, RunningNormalizer):
            normalizer.update(new_obs)
        super()._store_transition(replay_buffer, buffer_action, new_obs, *args)

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if self._fast is not None and self._fast.rollout_ok(learning_starts):
            return self._fast.sample_action(action_noise)
        return super()._sample_action(learning_starts, action_noise, n_envs)

    def dump_logs(self) -> None:
        # at each dump, not each step: reading costs a sync
        if isinstance(uncompiled(self.policy), SpikingTD3Policy):
            for i, rate in enumerate(self.policy.firing_rates()):
                self.logger.record(f"snn/firing_rate_lif{i + 1}", rate)
        super().dump_logs()

    # --- persistence --------------------------------------------------------------------------------------

    def get_parameters(self) -> dict[str, dict]:
        """SB3's parameters of the software network (what ``save`` writes), chip module or not."""
        if not isinstance(uncompiled(self.policy), SpikingTD3Policy):
            return super().get_parameters()
        with self.software_path(keep_phase_layer=False):
            return super().get_parameters()

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: Any = "auto") -> None:
        """SB3's, into the software network; each static or live chip module is rebuilt on top (same
        calibration, the new bias), a phase layer stays.  Map again if the new weights need it."""
        spiking = isinstance(uncompiled(self.policy), SpikingTD3Policy)
        if not spiking or not self.hardware.installed():  # no chip module in a slot (as during load)
            super().set_parameters(load_path_or_dict, exact_match, device)
            return
        with self.software_path(keep_phase_layer=False):
            super().set_parameters(load_path_or_dict, exact_match, device)
        self.hardware.rebuild()

    def _excluded_save_params(self) -> list[str]:
        excluded = ["_fast", "hardware", "hardware_mode"]  # hardware_mode: an older zip's
        return [*super()._excluded_save_params(), *excluded]

    def save(self, path: str | pathlib.Path, *args: Any, **kwargs: Any) -> None:  # type: ignore[override]
        """SB3's save, with the software network in ``policy.pth``, the chip state and a JSON description
        (for ``load(safe=True)``) beside it, written whole or not at all (:func:`persistence.save`)."""
        if not isinstance(path, str | pathlib.Path):
            raise ValueError("PhotonicSNNTD3.save needs a file path (the hardware entries are appended)")
        persistence.save(self, path, lambda p: super(PhotonicSNNTD3, self).save(p, *args, **kwargs))

    @classmethod
    def load(  # type: ignore[override]
        cls,
        path: str | pathlib.Path,
        env: Any = None,
        device: th.device | str = "auto",
        *args: Any,
        backend: PhotonicBackend | None = None,
        safe: bool = False,
        **kwargs: Any,
    ) -> PhotonicSNNTD3:
        """SB3's load, then every slot's chip state (:func:`~sb3_photonic_snn.persistence.load`).  SB3's
        format unpickles the zip's ``data`` entry; ``safe=True`` reads nothing pickled."""
        sb3_load = super().load
        return persistence.load(cls, path, env, device, args, kwargs, backend, safe, sb3_load)
