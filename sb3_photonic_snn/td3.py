"""PhotonicSNNTD3: SB3's TD3 with a spiking-actor policy alias, the fast update, and the chip.

The algorithm is SB3's; :class:`~sb3_photonic_snn.fast.FastPath` runs the same math with fewer ops.
What this class adds is the hardware API: map the MZI layer onto a chip (:meth:`map_to_chip`), put a
hardware module in its slot (:meth:`install_hardware`), and save and load that state without pickle
(:mod:`sb3_photonic_snn.persistence`).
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
from torch import nn

from sb3_photonic_snn import persistence, safe_zip
from sb3_photonic_snn.calibration import CalibrationResult
from sb3_photonic_snn.chip_slots import ChipSlots
from sb3_photonic_snn.fast import FastPath, kernels
from sb3_photonic_snn.fast.step import MARGIN_NEEDS_FAST_PATH
from sb3_photonic_snn.mzi_layers import HARDWARE_MODES, PhaseMZILayer
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.policies import SpaceError, SpikingMultiInputPolicy, SpikingTD3Policy, uncompiled


def _spec_id(env: Any) -> str | None:
    """The gymnasium id of an env or a one-env VecEnv, if it has one (saved so evaluate can check it)."""
    inner = env.envs[0] if hasattr(env, "envs") and len(env.envs) else env
    spec = getattr(inner, "spec", None) or getattr(getattr(inner, "unwrapped", None), "spec", None)
    return getattr(spec, "id", None)


class PhotonicSNNTD3(TD3):
    """TD3 whose actor may be a spiking network with one layer computed on a photonic chip.

    ``"SpikingMlpPolicy"`` selects :class:`SpikingTD3Policy`; ``"MlpPolicy"`` is SB3's ANN ``TD3Policy``,
    so ANN baselines run through the same class.  ``fast=True`` (the default) trains on the fast path,
    ``fast=False`` with SB3's code.  ``train_with_read_noise=True``: the actor's updates with a static
    chip layer add the chip's measured read noise to that layer's output (noise-aware fine-tuning;
    rollouts and evaluation stay exact); off by default here, on in the train command's ``best`` mapping
    (it made the paper's metric four times smaller on Pendulum-v1: ``docs/benchmarks/pipeline.md``).
    ``threshold_margin=w`` (> 0): the actor's updates with a static chip layer add ``w`` times a hinge
    that pushes the membranes that layer feeds out of a band around the threshold where the live chip's
    noise flips spikes (three stds of that noise as summed in the membrane; fast path only;
    :class:`~sb3_photonic_snn.fast.passes.Margin`); off by default: at weights 2 and 10 it measured no
    gain on the paper's metric (``docs/benchmarks/pipeline.md``).

    Hardware state: ``calibration`` (the last :class:`CalibrationResult`), ``backend`` (the chip) and
    ``hardware_mode`` ('static', 'live', 'phase' or None).  ``save`` stores them as JSON/.npy entries in
    the zip; ``load`` restores them (pass ``backend=`` for a chip that is not a ``SimulatedChip``).

    :param policy: ``"SpikingMlpPolicy"``, ``"SpikingMultiInputPolicy"``, one of SB3's TD3 policies, or a
        policy class.
    :param env: the environment (an id, an env or a VecEnv), as for SB3's TD3.
    :param args: SB3's TD3 positional arguments.
    :param fast: train on the fast path (the same math as SB3's, fewer ops); False: SB3's code.
    :param train_with_read_noise: add the chip's measured read noise to a static chip layer's output in
        the actor's updates.
    :param threshold_margin: weight of the hinge that keeps chip-fed membranes away from the threshold
        (0: off).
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
        fast: bool = True,
        train_with_read_noise: bool = False,
        threshold_margin: float = 0.0,
        **kwargs: Any,
    ) -> None:
        self.fast = fast
        self._fast: FastPath | None = None
        self.hardware = ChipSlots(self)  # the MZI slot's state is the next three attributes
        self.hardware_mode: str | None = None
        self.calibration: CalibrationResult | None = None
        self.backend: PhotonicBackend | None = None
        self.mzi_optimizers: list[th.optim.Optimizer] = []  # a phase layer's own, one per dtype
        # fine-tuning with a static chip layer adds the chip's measured read noise to its output
        self.train_with_read_noise = train_with_read_noise
        # fine-tuning with a static chip layer adds a hinge that keeps the chip-fed membranes away from
        # the threshold by a few read-noise stds (fast path only: FastPath.margin)
        self.threshold_margin = float(threshold_margin)
        self.env_id: str | None = env if isinstance(env, str) else _spec_id(env)
        try:
            super().__init__(policy, env, *args, **kwargs)
        except AssertionError as err:  # SB3 asserts on the action space: keep that, and be a ValueError too
            if "action space" in str(err) and not isinstance(err, SpaceError):
                raise SpaceError(str(err)) from err
            raise

    # --- training -----------------------------------------------------------------------------------------

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.fast:
            self.actor.optimizer = kernels.fused_adam_like(self.actor.optimizer)
            self.critic.optimizer = kernels.fused_adam_like(self.critic.optimizer)
        self._fast = FastPath(self)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        fast = self._fast is not None and self._fast.ok
        if not fast and self.threshold_margin and self.hardware_mode == "static":
            raise ValueError(MARGIN_NEEDS_FAST_PATH)  # the fast path checks its own when it builds the pass
        if fast:
            self._fast.train(gradient_steps, batch_size)
        elif not self.mzi_optimizers:
            super().train(gradient_steps, batch_size)
        else:  # the phase layer, shared by actor and target, out of SB3's Polyak update
            with self.hardware.phase_layer_unlisted():
                super().train(gradient_steps, batch_size)
        for optimizer in self.mzi_optimizers:  # a phase layer, after a step that updated the actor
            params = optimizer.param_groups[0]["params"]
            if any(p.grad is not None for p in params):
                kernels.adam_step(optimizer)
                for p in params:
                    p.grad = None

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

    # --- the chip: delegates to the slots of model.hardware (sb3_photonic_snn.chip_slots) ---------------

    @property
    def spiking_policy(self) -> SpikingTD3Policy:
        policy = uncompiled(self.policy)
        if not isinstance(policy, SpikingTD3Policy):
            raise ValueError("hardware features need the spiking policy ('SpikingMlpPolicy')")
        return policy

    def map_to_chip(
        self,
        backend: PhotonicBackend,
        install: str | None = None,
        probe_states: int = 256,
        min_cosine: float | None = None,
        layer: int | None = None,
        **settings: Any,
    ) -> CalibrationResult:
        """Calibrate ``backend`` to a layer of the actor (:meth:`mzi_target_weight` for the MZI layer) and
        keep the result and the backend on its slot; ``install='static'`` or ``'live'`` then puts the
        chip in the layer's place.

        ``settings`` go to :func:`~sb3_photonic_snn.calibration.spgd_calibrate` (for each tile of a
        :class:`~sb3_photonic_snn.photonics.TiledChip`: :func:`~sb3_photonic_snn.calibration.calibrate`).
        A phase layer (hardware-aware training) starts from its trained phases.  With ``probe='data'`` and no
        ``probe_inputs``, the layer's inputs for ``probe_states`` replay-buffer states are sent.
        A calibration that failed (see :meth:`CalibrationResult.problem`), or ended at a cosine not above
        ``min_cosine``, raises :class:`~sb3_photonic_snn.calibration.CalibrationFailed` and changes
        nothing on the model.  Logs ``hardware/calibration_cosine`` and ``_measurements`` (another
        layer: ``hardware/L1_calibration_cosine`` ...).

        :param backend: the chip: any ``PhotonicBackend``, a ``TiledChip`` or a ``RemoteChip``.
        :param install: ``'static'`` or ``'live'`` puts the chip in the slot after mapping; None: not.
        :param probe_states: replay-buffer states whose inputs ``probe='data'`` sends.
        :param min_cosine: refuse a result whose cosine is not above this (None: no floor).
        :param layer: which affine layer: None (the MZI layer, L2 by default), 0 (L1) up to the output
            layer (the last index, or -1); its calibration is ``model.hardware.slot(layer).calibration``.
        :param settings: :func:`~sb3_photonic_snn.calibration.calibrate`'s settings.
        :return: the calibration result (for the MZI layer also kept as ``model.calibration``).
        """
        if layer is None and not self.spiking_policy.has_mzi_layer:
            raise ValueError("the actor has no hidden-to-hidden layer: there is nothing to map")
        slot = self.hardware.slot(layer)
        return slot.map(backend, install, probe_states, min_cosine, **settings)

    def mzi_layer_inputs(self, observations: np.ndarray) -> np.ndarray:
        """The spike vectors the MZI layer receives for these observations (all T steps stacked)."""
        return self.hardware.mzi.inputs(observations)

    def install_hardware(self, module: nn.Module, layer: int | None = None) -> None:
        """Put a hardware module (static, live or phase) in a layer's slot of actor and target actor
        (``layer``: as in :meth:`map_to_chip`; None: the MZI layer)."""
        self.hardware.slot(layer).install(module)

    def remove_hardware(self, layer: int | None = None) -> None:
        """Back to the software layer (the calibration and backend are kept); None: the MZI layer."""
        self.hardware.slot(layer).remove()

    def software_path(self, keep_phase_layer: bool = True) -> contextlib.AbstractContextManager[None]:
        """Within the block every layer is computed in software; the chip modules come back after.

        A phase-parametrized layer (hardware-aware training) is itself software and stays, unless
        ``keep_phase_layer=False`` (as ``save`` needs, to write the plain network)."""
        return self.hardware.software_path(keep_phase_layer)

    def hardware_layer(self, mode: str, layer: int | None = None) -> nn.Module:
        """A static or live module built from the slot's calibration (``self.calibration`` and
        ``self.backend`` for the MZI layer)."""
        return self.hardware.slot(layer).build(mode)

    def enable_hardware_aware(self, topology: Topology | str) -> PhaseMZILayer:
        """Train the MZI layer in the topology's phase parametrization from now on (beyond the paper)."""
        weight, bias = self.spiking_policy.mzi_layer_weight()
        out_dim, in_dim = weight.shape
        if out_dim != in_dim:
            raise ValueError(f"the MZI layer must be square for an N x N chip, got {out_dim}x{in_dim}")
        topo = Topology.build(topology, out_dim) if isinstance(topology, str) else topology
        layer = PhaseMZILayer.from_weight(topo, weight.double().cpu().numpy(), bias.cpu().numpy())
        self.install_hardware(layer)
        return layer

    def mzi_target_weight(self) -> np.ndarray:
        """The matrix the chip should realize: the phase layer's weight, else the software weight."""
        return self.hardware.mzi.target_weight()

    def mzi_target_bias(self) -> np.ndarray:
        """The bias that goes with :meth:`mzi_target_weight`: the trained phase layer's while it is
        installed (the software layer's is then stale), else the software layer's."""
        return self.hardware.mzi.target_bias()

    # --- persistence --------------------------------------------------------------------------------------

    def get_parameters(self) -> dict[str, dict]:
        """SB3's parameters of the software network (what ``save`` writes), chip module or not."""
        if not isinstance(uncompiled(self.policy), SpikingTD3Policy):
            return super().get_parameters()
        with self.software_path(keep_phase_layer=False):
            return super().get_parameters()

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: Any = "auto") -> None:
        """SB3's, into the software network; a static or live chip module is rebuilt on top (same
        calibration, the new bias), a phase layer stays.  Map again if the new weights need it."""
        policy = uncompiled(self.policy)
        layer = policy.actor.mzi_layer if isinstance(policy, SpikingTD3Policy) else None
        if layer is None or isinstance(layer, nn.Linear):  # no chip module in the slot (as during load)
            super().set_parameters(load_path_or_dict, exact_match, device)
            return
        mode = self.hardware_mode
        with self.software_path(keep_phase_layer=False):
            super().set_parameters(load_path_or_dict, exact_match, device)
        if mode in HARDWARE_MODES:
            self.install_hardware(self.hardware_layer(mode))

    def _excluded_save_params(self) -> list[str]:
        excluded = ["calibration", "backend", "mzi_optimizers", "_fast", "hardware"]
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
        """SB3's load, then the chip state (:func:`~sb3_photonic_snn.persistence.restore_hardware`).

        SB3's format unpickles the zip's ``data`` entry: load only files you trust.  ``safe=True`` reads
        nothing pickled (:mod:`~sb3_photonic_snn.safe_zip`) and refuses files it cannot rebuild."""
        zpath = persistence.zip_path(path, for_reading=True) if isinstance(path, str | pathlib.Path) else None
        try:
            if safe:
                if zpath is None or args or kwargs:
                    raise ValueError("load(safe=True) takes a file path, env and device only")
                model = safe_zip.load_safe(cls, zpath, env=env, device=device)
            else:
                model = super().load(path, env, device, *args, **kwargs)
        except persistence.FILE_ERRORS as err:  # SB3 fails on a broken file in many ways: name the file
            raise persistence.ModelFileError.of(path, err) from err
        if zpath is not None:
            persistence.attach_hardware(model, zpath, backend)
        return model
