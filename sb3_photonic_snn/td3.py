"""PhotonicSNNTD3: SB3's TD3 with a spiking-actor policy alias, the chip's hardware state, and
firing-rate logging."""

from __future__ import annotations

import contextlib
import pathlib
from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.td3.policies import CnnPolicy, MultiInputPolicy, TD3Policy
from torch import nn

from sb3_photonic_snn import fast, manual, persistence
from sb3_photonic_snn.calibration import CalibrationResult, describe_backend
from sb3_photonic_snn.hardware import LiveMZILayer, PhaseMZILayer, StaticMZILayer
from sb3_photonic_snn.photonics.chip import PhotonicBackend, SimulatedChip
from sb3_photonic_snn.photonics.mesh import Topology
from sb3_photonic_snn.policies import SpikingTD3Policy


def _spec_id(env: Any) -> str | None:
    """The gymnasium id of an env or a one-env VecEnv, if it has one (saved so evaluate can check it)."""
    inner = env.envs[0] if hasattr(env, "envs") and len(env.envs) else env
    spec = getattr(inner, "spec", None) or getattr(getattr(inner, "unwrapped", None), "spec", None)
    return getattr(spec, "id", None)


class PhotonicSNNTD3(TD3):
    """TD3 whose actor may be a spiking network with one layer computed on a photonic chip.

    ``"SpikingMlpPolicy"`` selects :class:`SpikingTD3Policy`; ``"MlpPolicy"`` is SB3's ANN ``TD3Policy``,
    so ANN baselines run through the same class.  The training math is SB3's TD3; ``fast=True`` (the
    default) runs it with hand-written passes and fewer torch ops (:mod:`sb3_photonic_snn.manual`,
    :mod:`sb3_photonic_snn.fast`), ``fast=False`` uses SB3's code.

    Hardware state: ``calibration`` (the last :class:`CalibrationResult`), ``backend`` (the chip) and
    ``hardware_mode`` ('static', 'live', 'phase' or None).  ``save`` stores them as JSON/.npy entries in
    the zip; ``load`` restores them (pass ``backend=`` for a chip that is not a ``SimulatedChip``).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": TD3Policy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
        "SpikingMlpPolicy": SpikingTD3Policy,
    }

    def __init__(
        self, policy: str | type[TD3Policy], env: Any, *args: Any, fast: bool = True, **kwargs: Any
    ) -> None:
        self.fast = fast
        self._twin: Any = None
        self._twin_target: Any = None
        self._manual_critic: manual.TwinCritic | None = None
        self._manual_actors: tuple[Any, Any] | None = None
        self._action_scale: tuple[np.ndarray, np.ndarray] | None = None
        self._mode_free = False
        self._polyak_lists: list | None = None
        self.hardware_mode: str | None = None
        self.calibration: CalibrationResult | None = None
        self.backend: PhotonicBackend | None = None
        self.mzi_optimizer: th.optim.Optimizer | None = None
        self.env_id: str | None = env if isinstance(env, str) else _spec_id(env)
        try:
            super().__init__(policy, env, *args, **kwargs)
        except AssertionError as err:  # SB3 asserts on the action space; users deserve a ValueError
            if "action space" in str(err):
                raise ValueError(str(err)) from err
            raise

    # --- training -----------------------------------------------------------------------------------------

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.fast:
            self.actor.optimizer = fast.fused_adam_like(self.actor.optimizer)
            self.critic.optimizer = fast.fused_adam_like(self.critic.optimizer)
        self._polyak_lists = None
        self._manual_critic, self._manual_actors = None, None
        self._twin = fast.twin_layers(self.critic)
        self._twin_target = fast.twin_layers(self.critic_target)
        self._mode_free = fast.mode_free(self.policy)
        if self.fast and self._mode_free:
            # SB3 flips train/eval on every rollout step; without dropout or batch norm that changes
            # nothing but costs a walk over all modules, so only a real change of mode goes through
            fast.skip_repeated_mode_switches(self.policy)

    def _fast_ok(self) -> bool:
        return bool(
            self.fast and self._mode_free and self._twin is not None and self._twin_target is not None
        )

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if self._fast_ok():
            self._fast_train(gradient_steps, batch_size)
        else:
            super().train(gradient_steps, batch_size)
        if self.mzi_optimizer is not None:  # phase-parametrized MZI layer: its own optimizer
            self.mzi_optimizer.step()
            self.mzi_optimizer.zero_grad(set_to_none=True)

    def dump_logs(self) -> None:
        self._record_firing_rates()  # at each log dump, not each step: reading them costs a sync
        super().dump_logs()

    def _fast_train(self, gradient_steps: int, batch_size: int) -> None:
        """SB3's TD3 update with fewer ops (see :mod:`sb3_photonic_snn.fast`); same math, same logging."""
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        critic_losses, actor_losses = [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            batch = self._sample_batch(batch_size)
            critic_loss, actor_loss = self.gradient_step(batch, self._n_updates % self.policy_delay == 0)
            critic_losses.append(critic_loss)
            if actor_loss is not None:
                actor_losses.append(actor_loss)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", sum(x.item() for x in actor_losses) / len(actor_losses))
        self.logger.record("train/critic_loss", sum(x.item() for x in critic_losses) / len(critic_losses))

    def _sample_batch(self, batch_size: int) -> fast.Batch:
        batch = None if self._vec_normalize_env is not None else fast.sample(self.replay_buffer, batch_size)
        if batch is None:
            d = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            batch = fast.Batch(
                d.observations.float(), d.actions.float(), d.next_observations.float(), d.dones, d.rewards
            )
        return batch

    def _critic_pass(self) -> manual.TwinCritic | None:
        """The hand-written twin critic, built on first use (it rebinds the critics' storage)."""
        twin = self._manual_critic
        if twin is None or not twin.bound(self._twin):
            twin = self._manual_critic = manual.TwinCritic(self._twin, self._twin_target)
        return twin

    def _actor_passes(self) -> tuple[Any, Any]:
        """Hand-written passes for actor and target actor, or None each where autograd has to run."""
        passes = self._manual_actors
        if passes is None or not all(p is None or p.valid() for p in passes):
            passes = self._manual_actors = (
                manual.actor_pass(self.actor),
                manual.actor_pass(self.actor_target),
            )
            if passes[0] is not None:  # a parameter the pass does not write must not keep a stale gradient
                written = {id(p) for p in passes[0].parameters_written()}
                for p in self.actor.parameters():
                    if id(p) not in written:
                        p.grad = None
        return passes

    def gradient_step(self, batch: fast.Batch, update_actor: bool) -> tuple[th.Tensor, th.Tensor | None]:
        """One TD3 update on ``batch``: clipped double-Q critic step; every ``policy_delay``-th call an
        actor step on Q1 and Polyak averaging of both targets.  Returns the (detached) losses.

        Forward and backward are hand-written (:mod:`sb3_photonic_snn.manual`); an actor the hand-written
        passes do not cover (a live or phase-parametrized chip layer) runs through autograd."""
        twin = self._critic_pass()
        actor_pass, target_pass = self._actor_passes()
        obs, next_obs = batch.observations, batch.next_observations
        with th.no_grad():
            noise = th.empty_like(batch.actions).normal_(0, self.target_policy_noise)
            noise = noise.clamp_(-self.target_noise_clip, self.target_noise_clip)
            next_actions = target_pass.forward(next_obs) if target_pass else self.actor_target(next_obs)
            next_actions = next_actions.add_(noise).clamp_(-1, 1)
            next_q = twin.target_q(th.cat([next_obs, next_actions], 1)).min(0).values
            target_q = th.addcmul(batch.rewards, 1 - batch.dones, next_q, value=self.gamma)
            critic_loss = twin.loss_and_grads(th.cat([obs, batch.actions], 1), target_q)
        fast.adam_step(self.critic.optimizer)
        if not update_actor:
            return critic_loss, None
        columns = slice(obs.shape[1], None)
        if actor_pass is not None:
            with th.no_grad():
                keep: list = []
                actions = actor_pass.forward(obs, keep)
                q1, grad = twin.q1_and_input_grad(th.cat([obs, actions], 1), -1 / len(obs), columns)
                actor_pass.backward(keep, actions, grad)
        else:
            actions = self.actor(obs)
            with th.no_grad():
                q1, grad = twin.q1_and_input_grad(th.cat([obs, actions], 1), -1 / len(obs), columns)
            self.actor.optimizer.zero_grad()
            actions.backward(grad)
        fast.adam_step(self.actor.optimizer)
        if self._polyak_lists is None:  # parameter lists change only when the MZI layer is swapped
            self._polyak_lists = (list(self.actor.parameters()), list(self.actor_target.parameters()))
        twin.polyak(self.tau)
        fast.polyak(*self._polyak_lists, self.tau)
        return critic_loss, -q1.mean()

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """After warm-up, the actor's output under inference_mode instead of ``predict``: the same action
        (squashed, plus clipped exploration noise), without the mode switches and conversions."""
        simple = isinstance(self.observation_space, spaces.Box) and not is_image_space(self.observation_space)
        if not (self.fast and self._mode_free and simple) or self.num_timesteps < learning_starts:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        actor_pass = self._actor_passes()[0]
        if actor_pass is not None and self._numpy_rollout(actor_pass):
            scaled = actor_pass.forward_numpy(self._last_obs)
        else:
            with th.inference_mode():
                obs = th.as_tensor(self._last_obs, device=self.device).float()
                scaled = (actor_pass.forward(obs) if actor_pass else self.actor(obs)).cpu().numpy()
        if action_noise is not None:
            scaled = np.clip(scaled + action_noise(), -1, 1)
        if self._action_scale is None:  # SB3's unscale_action, with its constants computed once
            low, high = self.action_space.low, self.action_space.high
            self._action_scale = (low + 0.5 * (high - low), 0.5 * (high - low))
        mid, half = self._action_scale
        return mid + scaled * half, scaled

    def _numpy_rollout(self, actor_pass: Any) -> bool:
        """Rollout actions on arrays: CPU parameters, few envs, and (spiking) direct encoding."""
        return self.device.type == "cpu" and self.n_envs <= 8 and getattr(actor_pass, "encoder", None) is None

    def _record_firing_rates(self) -> None:
        if isinstance(self.policy, SpikingTD3Policy):
            for i, rate in enumerate(self.policy.firing_rates()):
                self.logger.record(f"snn/firing_rate_lif{i + 1}", rate)

    # --- the hardware layer -------------------------------------------------------------------------------

    @property
    def spiking_policy(self) -> SpikingTD3Policy:
        if not isinstance(self.policy, SpikingTD3Policy):
            raise ValueError("hardware features need the spiking policy ('SpikingMlpPolicy')")
        return self.policy

    def install_hardware(self, module: nn.Module) -> None:
        """Put a hardware module (static, live or phase) in the MZI slot of actor and target actor."""
        policy = self.spiking_policy
        current = policy.actor.mzi_layer
        policy.restore_software_mzi_layer()
        if isinstance(current, PhaseMZILayer) and not isinstance(module, PhaseMZILayer):
            self._sync_software_from_phases(current)
        policy.set_mzi_layer(module.to(self.device), which="both")
        self._polyak_lists = None
        self.hardware_mode = getattr(module, "mode", "custom")
        self.mzi_optimizer = None
        if isinstance(module, PhaseMZILayer):
            lr = self.lr_schedule(self._current_progress_remaining)
            self.mzi_optimizer = th.optim.Adam(module.parameters(), lr=lr)

    def _sync_software_from_phases(self, layer: PhaseMZILayer) -> None:
        """The phase layer was the trained network: its weight becomes the software reference."""
        software = self.spiking_policy.actor.mzi_layer
        with th.no_grad():
            software.weight.copy_(layer.weight().to(software.weight.dtype))
            software.bias.copy_(layer.bias.to(software.bias.dtype))

    def remove_hardware(self) -> None:
        """Back to the software MZI layer (the calibration and backend are kept)."""
        self.spiking_policy.restore_software_mzi_layer()
        self._polyak_lists = None
        self.hardware_mode = None
        self.mzi_optimizer = None

    @contextlib.contextmanager
    def software_path(self, keep_phase_layer: bool = True) -> Iterator[None]:
        """Within the block the MZI layer is computed in software; the chip module comes back after.

        A phase-parametrized layer (hardware-aware training) is itself software and stays, unless
        ``keep_phase_layer=False`` (as ``save`` needs, to write the plain network)."""
        policy = self.spiking_policy
        layer = policy.actor.mzi_layer
        kept = (nn.Linear, PhaseMZILayer) if keep_phase_layer else (nn.Linear,)
        swapped = layer is not None and not isinstance(layer, kept)
        if swapped:
            policy.restore_software_mzi_layer()
        try:
            yield
        finally:
            if swapped:
                policy.set_mzi_layer(layer, which="both")

    def hardware_layer(self, mode: str) -> nn.Module:
        """A static or live module built from ``self.calibration`` (and ``self.backend`` for live)."""
        if self.calibration is None:
            raise ValueError("no calibration yet: map the MZI layer onto a chip first (MZIMappingCallback)")
        bias = self.spiking_policy.mzi_layer_weight()[1].cpu().numpy()
        cal = self.calibration
        if mode == "static":
            return StaticMZILayer(cal.equivalent, bias)
        if mode == "live":
            if self.backend is None:
                raise ValueError("live mode needs a backend: set model.backend to the chip")
            self.backend.set_voltages(cal.voltages)
            return LiveMZILayer(self.backend, cal.gain, cal.equivalent, bias)
        raise ValueError(f"unknown hardware mode {mode!r}; choose 'static' or 'live'")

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
        layer = self.spiking_policy.actor.mzi_layer
        if isinstance(layer, PhaseMZILayer):
            return layer.weight().detach().double().cpu().numpy()
        return self.spiking_policy.mzi_layer_weight()[0].double().cpu().numpy()

    # --- persistence --------------------------------------------------------------------------------------

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            *(
                "calibration",
                "backend",
                "mzi_optimizer",
                "_twin",
                "_twin_target",
                "_mode_free",
                "_polyak_lists",
                "_manual_critic",
                "_manual_actors",
                "_action_scale",
            ),
        ]

    def save(self, path: str | pathlib.Path, *args: Any, **kwargs: Any) -> None:  # type: ignore[override]
        """SB3's save with the software network in ``policy.pth`` and the chip state beside it."""
        if not isinstance(path, str | pathlib.Path):
            raise ValueError("PhotonicSNNTD3.save needs a file path (the hardware entries are appended)")
        if not isinstance(self.policy, SpikingTD3Policy):
            super().save(path, *args, **kwargs)
            return
        layer = self.policy.actor.mzi_layer
        with self.software_path(keep_phase_layer=False):
            super().save(path, *args, **kwargs)
        installed = self.hardware_mode is not None and layer is not None and not isinstance(layer, nn.Linear)
        state, arrays = self._hardware_state(layer if installed else None)
        if state:
            persistence.write(persistence.zip_path(path, for_reading=False), state, arrays)

    def _hardware_state(self, layer: nn.Module | None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        state: dict[str, Any] = {}
        arrays: dict[str, np.ndarray] = {}
        if self.calibration is not None:
            state["calibration"] = self.calibration.to_json()
            arrays["voltages"] = self.calibration.voltages
            arrays["equivalent"] = self.calibration.equivalent
        if self.backend is not None:
            state["backend"] = describe_backend(self.backend)
        if layer is not None:
            state["mode"] = self.hardware_mode
            if isinstance(layer, PhaseMZILayer):
                state["phase_layer"] = {
                    "topology": layer.topology.name,
                    "n": layer.topology.n,
                    "log_gain": layer.log_gain.item(),
                }
                arrays["phases"] = layer.phases.detach().cpu().numpy()
                arrays["phase_bias"] = layer.bias.detach().cpu().numpy()
        if state:
            state["arrays"] = sorted(arrays)
        return state, arrays

    @classmethod
    def load(
        cls, path: str | pathlib.Path, *args: Any, backend: PhotonicBackend | None = None, **kwargs: Any
    ):  # type: ignore[override]
        """SB3's load, then the chip state: static and phase modes come back bit for bit; live mode
        rebuilds a ``SimulatedChip`` from its description, or uses ``backend``."""
        model = super().load(path, *args, **kwargs)
        zpath = persistence.zip_path(path, for_reading=True) if isinstance(path, str | pathlib.Path) else None
        found = persistence.read(zpath) if zpath is not None else None
        mode = getattr(model, "hardware_mode", None)
        model.hardware_mode = None
        model.calibration, model.backend, model.mzi_optimizer = None, None, None
        if found is None:
            if mode is not None:
                raise ValueError(
                    f"{zpath}: hardware entry '{persistence.STATE}' is missing (mode was {mode!r})"
                )
            return model
        state, arrays = found
        try:
            model._restore_hardware(state, arrays, backend)
        except KeyError as err:
            raise ValueError(f"{zpath}: hardware entry '{persistence.STATE}' lacks {err}") from err
        return model

    def _restore_hardware(
        self, state: dict[str, Any], arrays: dict[str, np.ndarray], backend: PhotonicBackend | None
    ) -> None:
        if "calibration" in state:
            for name in ("voltages", "equivalent"):
                if name not in arrays:
                    raise ValueError(f"hardware entry '{persistence.PREFIX}{name}.npy' is missing")
            self.calibration = CalibrationResult.from_json(
                state["calibration"], arrays["voltages"], arrays["equivalent"]
            )
        if backend is not None:
            self.backend = backend
        elif state.get("backend", {}).get("backend") == "SimulatedChip":
            self.backend = SimulatedChip.from_description(state["backend"])
        if self.backend is not None and self.calibration is not None:
            self.backend.set_voltages(self.calibration.voltages)
        mode = state.get("mode")
        if mode is None:
            return
        if mode == "phase":
            meta = state["phase_layer"]
            topo = Topology.build(meta["topology"], int(meta["n"]))
            layer = PhaseMZILayer(topo, arrays["phases"], 1.0, arrays["phase_bias"])
            with th.no_grad():
                layer.log_gain.fill_(float(meta["log_gain"]))
            self.install_hardware(layer)
        elif mode in ("static", "live"):
            self.install_hardware(self.hardware_layer(mode))
        else:
            raise ValueError(f"hardware entry '{persistence.STATE}' has unknown mode {mode!r}")
