"""SB3 callbacks for the hardware pipeline: map the MZI layer onto the chip, swap it in, fine-tune with
it there, and recalibrate when the chip drifts.

All of them act on a :class:`~sb3_photonic_snn.td3.PhotonicSNNTD3` with the spiking policy.  ``at_step``
counts environment steps of the current ``learn()``; ``at_step=0`` acts at training start.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_photonic_snn.calibration import CalibrationResult, spgd_calibrate
from sb3_photonic_snn.characterization import characterize_offsets
from sb3_photonic_snn.hardware import PhaseMZILayer
from sb3_photonic_snn.photonics.chip import PhotonicBackend
from sb3_photonic_snn.photonics.programming import cosine_similarity
from sb3_photonic_snn.td3 import PhotonicSNNTD3


class _AtStep(BaseCallback):
    """Fires ``_act`` once, at training start (``at_step=0``) or on the step that reaches ``at_step``."""

    def __init__(self, at_step: int = 0, verbose: int = 0) -> None:
        super().__init__(verbose)
        if at_step < 0:
            raise ValueError(f"at_step must be >= 0, got {at_step}")
        self.at_step = int(at_step)
        self.fired_at: int | None = None

    @property
    def photonic(self) -> PhotonicSNNTD3:
        if not isinstance(self.model, PhotonicSNNTD3):
            raise ValueError(
                f"{type(self).__name__} needs a PhotonicSNNTD3 model, got {type(self.model).__name__}"
            )
        return self.model

    def _log(self, key: str, value: float) -> None:
        if getattr(self.model, "_logger", None) is not None:  # a model that never ran learn() has none
            self.logger.record(key, value)

    def _steps_done(self) -> int:
        return self.num_timesteps - getattr(self, "_start_timesteps", 0)

    def _on_training_start(self) -> None:
        self._start_timesteps = self.num_timesteps
        if self.at_step == 0:
            self._fire()

    def _on_step(self) -> bool:
        if self.fired_at is None and self.at_step > 0 and self._steps_done() >= self.at_step:
            self._fire()
        return True

    def _fire(self) -> None:
        self.fired_at = self.num_timesteps
        self._act()

    def _act(self) -> None:
        raise NotImplementedError


def layer_inputs(model: PhotonicSNNTD3, observations: np.ndarray) -> np.ndarray:
    """The spike vectors the MZI layer receives for these observations (all T steps stacked)."""
    actor = model.spiking_policy.actor
    captured: list[th.Tensor] = []
    handle = actor.mzi_layer.register_forward_pre_hook(lambda _m, args: captured.append(args[0].detach()))
    try:
        with th.no_grad():
            actor(th.as_tensor(observations, dtype=th.float32, device=model.device))
    finally:
        handle.remove()
    return captured[0].double().cpu().numpy()


class MZIMappingCallback(_AtStep):
    """Calibrates ``backend`` to the actor's MZI-layer weight and keeps the result on the model.

    Extra keyword arguments go to :func:`~sb3_photonic_snn.calibration.spgd_calibrate`.  With
    ``probe='data'`` and no ``probe_inputs``, the layer's real input spikes for ``probe_states``
    observations from the replay buffer are used.  Logs ``hardware/calibration_cosine``.
    """

    def __init__(
        self,
        backend: PhotonicBackend,
        at_step: int = 0,
        probe_states: int = 256,
        verbose: int = 0,
        **calibration_kwargs: Any,
    ) -> None:
        super().__init__(at_step, verbose)
        self.backend = backend
        self.probe_states = probe_states
        self.calibration_kwargs = calibration_kwargs
        self.result: CalibrationResult | None = None

    def _act(self) -> None:
        model = self.photonic
        if not model.spiking_policy.has_mzi_layer:
            print(
                f"{type(self).__name__}: the actor has no hidden-to-hidden layer, so there is nothing to map"
            )
            return
        kwargs = dict(self.calibration_kwargs)
        if kwargs.get("probe") == "data" and kwargs.get("probe_inputs") is None:
            kwargs["probe_inputs"] = self._replay_spikes(model)
        target = model.mzi_target_weight()
        layer = model.spiking_policy.actor.mzi_layer
        law = getattr(self.backend, "phase_law", None)
        if isinstance(layer, PhaseMZILayer) and "init" not in kwargs and law is not None:
            # hardware-aware training: mapping is programming the trained phases, then refining in situ
            phases = layer.phases.detach().cpu().numpy()
            table = kwargs.pop("offsets", 0.0)
            if isinstance(table, str) and table == "characterize":  # measured here, counted in the result
                kwargs["offsets"] = characterize_offsets(self.backend, seed=int(kwargs.get("seed", 0)))
                table = kwargs["offsets"].offsets
            kwargs["init"] = law.voltage_for(phases, table)
        self.result = spgd_calibrate(self.backend, target, **kwargs)
        model.calibration = self.result
        model.backend = self.backend
        self._log("hardware/calibration_cosine", self.result.cosine)
        self._log("hardware/calibration_measurements", self.result.n_measurements)
        if self.verbose:
            r = self.result
            print(f"mapped the MZI layer: cosine {r.cosine:.4f}, {r.n_measurements} measurements")

    def _replay_spikes(self, model: PhotonicSNNTD3) -> np.ndarray:
        buffer = model.replay_buffer
        size = buffer.buffer_size if buffer.full else buffer.pos
        if size == 0:
            raise ValueError("probe='data' needs observations: the replay buffer is empty at this step")
        idx = np.random.default_rng(0).integers(0, size, self.probe_states)
        obs = buffer.observations[idx, 0]
        return layer_inputs(model, obs)


class HardwareSwapCallback(_AtStep):
    """Swaps the MZI layer of actor and target actor to the hardware path.

    ``static``: the hardware-equivalent matrix, frozen, plus the software bias.  ``live``: every forward
    goes through ``backend.measure``.  Needs ``model.calibration`` (from :class:`MZIMappingCallback`).
    """

    def __init__(self, mode: str = "static", at_step: int = 0, verbose: int = 0) -> None:
        super().__init__(at_step, verbose)
        if mode not in ("static", "live"):
            raise ValueError(f"mode must be 'static' or 'live', got {mode!r}")
        self.mode = mode

    def _act(self) -> None:
        model = self.photonic
        if not model.spiking_policy.has_mzi_layer:
            return
        model.install_hardware(model.hardware_layer(self.mode))
        if self.verbose:
            print(f"MZI layer now runs on the chip ({self.mode})")


class HybridFineTuneCallback(_AtStep):
    """Map, swap and freeze at ``at_step``; the rest of the actor and the critics keep learning.

    The hardware modules have no trainable parameters, so the MZI layer is frozen by construction.
    """

    def __init__(
        self,
        backend: PhotonicBackend,
        at_step: int = 0,
        mode: str = "static",
        verbose: int = 0,
        **calibration_kwargs: Any,
    ) -> None:
        super().__init__(at_step, verbose)
        self.mapping = MZIMappingCallback(backend, at_step=0, verbose=verbose, **calibration_kwargs)
        self.swap = HardwareSwapCallback(mode, at_step=0, verbose=verbose)

    def _act(self) -> None:
        for cb in (self.mapping, self.swap):
            cb.init_callback(self.model)
            cb._fire()


class RecalibrationCallback(BaseCallback):
    """Every ``every`` steps, re-measures the chip; when the similarity to the target drops below
    ``threshold``, re-calibrates from the present voltages and refreshes the hardware layer."""

    def __init__(
        self, every: int, threshold: float = 0.95, verbose: int = 0, **calibration_kwargs: Any
    ) -> None:
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.every = every
        self.threshold = threshold
        self.calibration_kwargs = {"iterations": 200, **calibration_kwargs}
        self.recalibrations = 0
        self.last_cosine: float | None = None

    def _on_step(self) -> bool:
        model = self.model
        if not isinstance(model, PhotonicSNNTD3) or model.backend is None or model.calibration is None:
            return True
        if self.n_calls % self.every:
            return True
        backend = model.backend
        target = model.mzi_target_weight()
        backend.set_voltages(model.calibration.voltages)
        measured = np.asarray(backend.measure(np.eye(backend.n_inputs))).T
        self.last_cosine = cosine_similarity(measured, target)
        self.logger.record("hardware/measured_cosine", self.last_cosine)
        if self.last_cosine < self.threshold:
            kwargs = {"init": model.calibration.voltages, **self.calibration_kwargs}
            model.calibration = spgd_calibrate(backend, target, **kwargs)
            self.recalibrations += 1
            if model.hardware_mode in ("static", "live"):
                model.install_hardware(model.hardware_layer(model.hardware_mode))
            self.logger.record("hardware/calibration_cosine", model.calibration.cosine)
        return True
