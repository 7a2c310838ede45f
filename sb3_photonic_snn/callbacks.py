"""SB3 callbacks for the hardware pipeline: map the MZI layer onto the chip, swap it in, fine-tune with
it there, recalibrate when the chip drifts, and evaluate hardware against software.

All of them act on a :class:`~sb3_photonic_snn.td3.PhotonicSNNTD3` with the spiking policy, through its
public hardware API (``map_to_chip``, ``install_hardware``).  ``at_step`` counts environment steps of
the current ``learn()``; ``at_step=0`` acts at training start.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback

from sb3_photonic_snn.calibration import CalibrationResult, check_calibration_kwargs
from sb3_photonic_snn.mzi_layers import HARDWARE_MODES, starts_from_phases
from sb3_photonic_snn.photonics.backend import PhotonicBackend
from sb3_photonic_snn.photonics.backend_checker import check_backend
from sb3_photonic_snn.photonics.programming import cosine_similarity
from sb3_photonic_snn.td3 import PhotonicSNNTD3


class _AtStep(BaseCallback):
    """Acts once (``_act``), at training start (``at_step=0``) or on the step that reaches ``at_step``."""

    def __init__(self, at_step: int = 0, verbose: int = 0) -> None:
        super().__init__(verbose)
        if at_step < 0:
            raise ValueError(f"at_step must be >= 0, got {at_step}")
        self.at_step = int(at_step)
        self.fired_at: int | None = None
        self._start_timesteps = 0

    @property
    def photonic(self) -> PhotonicSNNTD3:
        if not isinstance(self.model, PhotonicSNNTD3):
            raise ValueError(
                f"{type(self).__name__} needs a PhotonicSNNTD3 model, got {type(self.model).__name__}"
            )
        return self.model

    def _on_training_start(self) -> None:
        self._start_timesteps = self.num_timesteps
        if self.at_step == 0:
            self._fire()

    def _on_step(self) -> bool:
        done = self.num_timesteps - self._start_timesteps
        if self.fired_at is None and self.at_step > 0 and done >= self.at_step:
            self._fire()
        return True

    def _fire(self) -> None:
        self.fired_at = self.num_timesteps
        if self.photonic.spiking_policy.has_mzi_layer:
            self._act()
        else:
            warnings.warn(
                f"{type(self).__name__}: the actor has no hidden-to-hidden layer: nothing runs on the chip",
                stacklevel=2,
            )

    def _act(self) -> None:
        raise NotImplementedError


class MZIMappingCallback(_AtStep):
    """Calibrates ``backend`` to the actor's MZI layer (``model.map_to_chip``) and keeps the result on
    the model.  Extra keyword arguments go to :func:`~sb3_photonic_snn.calibration.spgd_calibrate`;
    ``probe_states`` is the number of replay states whose spikes ``probe='data'`` sends.  Logs
    ``hardware/calibration_cosine`` and ``hardware/calibration_measurements``.

    :param backend: the chip (any :class:`~sb3_photonic_snn.photonics.PhotonicBackend`, a ``TiledChip``
        or a ``RemoteChip`` included).
    :param at_step: the environment step of this ``learn()`` at which to map (0: at training start).
    :param probe_states: replay-buffer states whose spikes ``probe='data'`` sends.
    :param verbose: 1 prints the mapping's cosine and measurements.
    :param calibration_kwargs: settings for :func:`~sb3_photonic_snn.calibration.calibrate`.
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

    def _init_callback(self) -> None:  # at learn() start: a mistake fails before training, not at the map
        layer = self.photonic.spiking_policy.actor.mzi_layer
        aware = starts_from_phases(layer, self.backend)
        settings = self.settings_for(layer, self.backend)
        check_calibration_kwargs({**settings, "probe_states": self.probe_states}, aware)
        check_backend(self.backend, measure=False)

    def settings_for(self, layer: Any, chip: PhotonicBackend) -> dict[str, Any]:
        """The calibration settings a mapping of ``layer`` onto ``chip`` uses: the callback's own."""
        return dict(self.calibration_kwargs)

    def _act(self) -> None:
        model = self.photonic
        self.result = model.map_to_chip(
            self.backend, probe_states=self.probe_states, **self.calibration_kwargs
        )
        if self.verbose:
            r = self.result
            print(f"mapped the MZI layer: cosine {r.cosine:.4f}, {r.n_measurements} measurements")


class HardwareSwapCallback(_AtStep):
    """Swaps the MZI layer of actor and target actor to the hardware path.

    ``static``: the hardware-equivalent matrix, frozen, plus the software bias.  ``live``: every forward
    goes through ``backend.measure``.  Needs ``model.calibration`` (from :class:`MZIMappingCallback`).

    :param mode: ``'static'`` or ``'live'``.
    :param at_step: the environment step of this ``learn()`` at which to swap (0: at training start).
    :param verbose: 1 prints the swap.
    """

    def __init__(self, mode: str = "static", at_step: int = 0, verbose: int = 0) -> None:
        super().__init__(at_step, verbose)
        if mode not in HARDWARE_MODES:
            raise ValueError(f"mode must be 'static' or 'live', got {mode!r}")
        self.mode = mode

    def _act(self) -> None:
        model = self.photonic
        model.install_hardware(model.hardware_layer(self.mode))
        if self.verbose:
            print(f"MZI layer now runs on the chip ({self.mode})")


class HybridFineTuneCallback(CallbackList):
    """Map, then swap, at ``at_step``; the rest of the actor and the critics keep learning.

    A :class:`CallbackList` of an :class:`MZIMappingCallback` and a :class:`HardwareSwapCallback` at the
    same step (``.mapping``, ``.swap``).  The hardware modules have no trainable parameters, so the MZI
    layer is frozen by construction.

    :param backend: the chip.
    :param at_step: the environment step of this ``learn()`` at which to map and swap.
    :param mode: ``'static'`` or ``'live'``.
    :param verbose: 1 prints both steps.
    :param calibration_kwargs: settings for :func:`~sb3_photonic_snn.calibration.calibrate`.
    """

    def __init__(
        self,
        backend: PhotonicBackend,
        at_step: int = 0,
        mode: str = "static",
        verbose: int = 0,
        **calibration_kwargs: Any,
    ) -> None:
        self.mapping = MZIMappingCallback(backend, at_step=at_step, verbose=verbose, **calibration_kwargs)
        self.swap = HardwareSwapCallback(mode, at_step=at_step, verbose=verbose)
        super().__init__([self.mapping, self.swap])

    @property
    def result(self) -> CalibrationResult | None:
        return self.mapping.result


class RecalibrationCallback(BaseCallback):
    """Every ``every`` environment steps, re-measures the chip; when the similarity to the target drops
    below ``threshold``, re-calibrates from the present voltages and refreshes the hardware layer.

    :param every: environment steps between two checks.
    :param threshold: the cosine under which it re-calibrates.
    :param verbose: 1 prints each re-calibration.
    :param calibration_kwargs: settings of the re-calibration (default 200 SPGD iterations).
    """

    def __init__(
        self, every: int, threshold: float = 0.95, verbose: int = 0, **calibration_kwargs: Any
    ) -> None:
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.every = every
        self.threshold = threshold
        self.calibration_kwargs = {"iterations": 200, **calibration_kwargs}
        check_calibration_kwargs(
            {"init": np.zeros(1), **self.calibration_kwargs}
        )  # init: the present voltages
        self.recalibrations = 0
        self.last_cosine: float | None = None
        self._period = 0

    def _on_training_start(self) -> None:
        self._period = self.num_timesteps // self.every

    def _on_step(self) -> bool:
        model = self.model
        if not isinstance(model, PhotonicSNNTD3) or model.backend is None or model.calibration is None:
            return True
        period = self.num_timesteps // self.every  # environment steps, whatever the number of envs
        if period > self._period:
            self._period = period
            self._check(model)
        return True

    def _check(self, model: PhotonicSNNTD3) -> None:
        backend = model.backend
        target = model.mzi_target_weight()
        backend.set_voltages(model.calibration.voltages)
        measured = np.asarray(backend.measure(np.eye(backend.n_inputs))).T
        self.last_cosine = cosine_similarity(measured, target)
        self.logger.record("hardware/measured_cosine", self.last_cosine)
        if self.last_cosine >= self.threshold:
            return
        mode = model.hardware_mode if model.hardware_mode in HARDWARE_MODES else None
        settings = {"init": model.calibration.voltages, **self.calibration_kwargs}
        result = model.map_to_chip(backend, install=mode, **settings)
        self.recalibrations += 1
        if self.verbose:
            before, after = self.last_cosine, result.cosine
            print(f"recalibrated at step {self.num_timesteps}: cosine {before:.4f} -> {after:.4f}")


class HardwareEvalCallback(EvalCallback):
    """SB3's EvalCallback, plus the paper's metric on fixed states while the MZI layer is on the chip:
    the live chip against the deployed network's software twin (``eval/hw_vs_twin_pct``, mean action
    deviation in % of the range) and the fraction of states with a flipped spike
    (``eval/spike_flip_fraction``).

    :param args: SB3's ``EvalCallback`` arguments (the eval env first).
    :param states: the fixed states of the paper's metric (None: only SB3's evaluation).
    :param kwargs: SB3's ``EvalCallback`` keyword arguments.
    """

    def __init__(self, *args: Any, states: np.ndarray | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.states = states

    def _on_step(self) -> bool:
        # recorded before SB3's evaluation, which dumps the logger: both are written at this step
        due = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        model = self.model
        on_chip = getattr(model, "hardware_mode", None) in HARDWARE_MODES and model.backend is not None
        if due and self.states is not None and on_chip:
            from sb3_photonic_snn.evaluation import hardware_vs_twin

            twin = hardware_vs_twin(model, self.states)
            self.logger.record("eval/hw_vs_twin_pct", twin["mean_pct"])
            self.logger.record("eval/spike_flip_fraction", twin["spike_flip_fraction"])
        return super()._on_step()
