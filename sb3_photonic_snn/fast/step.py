"""The fast TD3 update and rollout action of one model: SB3's math, with fewer torch ops.

:class:`FastPath` holds what the fast path caches for a model (the twin critics as one network, the
hand-written passes, the Polyak lists, the action scale).  The model builds one in ``_setup_model`` and
asks it to train when :attr:`FastPath.ok`; otherwise SB3's own ``TD3.train`` runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space

from sb3_photonic_snn.fast import critic, kernels, passes

MARGIN_SIGMAS = 3.0  # the hinge's half-width, in stds of the read noise integrated in a membrane
MARGIN_NEEDS_FAST_PATH = (
    "threshold_margin is computed by the fast path's hand-written spiking-actor pass: "
    "train with fast=True and a SpikingActor it covers, or set threshold_margin=0"
)
PROXY_NEEDS_FAST_PATH = (
    "proxy_target is trained by the fast path's TD3 update (SB3's TD3.train has no proxy): train with "
    "fast=True on flat Box observations and SB3's twin critics, or leave proxy_target out"
)


class FastPath:
    """SB3's TD3 update on ``model`` (a ``TD3`` subclass), written with fewer ops."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.twin = kernels.twin_layers(model.critic)
        self.twin_target = kernels.twin_layers(model.critic_target)
        self.mode_free = kernels.mode_free(model.policy)
        self.plain_observations = _box(model.observation_space)  # fixed once the model is set up
        self.critic: critic.TwinCritic | None = None
        self.actors: tuple[Any, Any] | None = None
        self.margin_key: tuple | None = None  # what the actor pass's margins were built from
        self.polyak_lists: tuple[list, list] | None = None
        self.action_scale: tuple[np.ndarray, np.ndarray] | None = None
        self.proxy_losses: list[th.Tensor] = []  # the imitation losses of the last train() call
        if model.fast and self.mode_free:
            # SB3 flips train/eval on every rollout step; without dropout or batch norm that changes
            # nothing but costs a walk over all modules, so only a real change of mode goes through
            kernels.skip_repeated_mode_switches(model.policy)

    @property
    def ok(self) -> bool:
        """The fast update applies: asked for, no mode-dependent layers, plain twin critics, and
        observations that SB3 would not preprocess (a non-image Box; others go to SB3's ``train``)."""
        model = self.model
        plain = self.twin is not None and self.twin_target is not None and self.plain_observations
        return bool(model.fast and self.mode_free and plain)

    def parameters_changed(self) -> None:
        """The actor's parameter list changed (the MZI layer was swapped)."""
        self.polyak_lists = None

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """``TD3.train``: the same updates, learning-rate schedule and logged losses."""
        model = self.model
        proxy = model.proxy
        optimizers = [model.actor.optimizer, model.critic.optimizer]
        model._update_learning_rate(optimizers if proxy is None else [*optimizers, proxy.optimizer])
        critic_losses, actor_losses, self.proxy_losses = [], [], []
        for _ in range(gradient_steps):
            model._n_updates += 1
            batch = self.sample_batch(batch_size)
            critic_loss, actor_loss = self.gradient_step(batch, model._n_updates % model.policy_delay == 0)
            critic_losses.append(critic_loss)
            if actor_loss is not None:
                actor_losses.append(actor_loss)
        model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
        if actor_losses:
            model.logger.record("train/actor_loss", sum(x.item() for x in actor_losses) / len(actor_losses))
        if self.proxy_losses:  # how closely the proxy follows the actor (the mean squared action error)
            model.logger.record(
                "train/proxy_loss", sum(x.item() for x in self.proxy_losses) / len(self.proxy_losses)
            )
        model.logger.record("train/critic_loss", sum(x.item() for x in critic_losses) / len(critic_losses))
        margins = getattr(self.actors[0], "margins", ()) if self.actors else ()
        if margins and actor_losses:  # the membranes in the hinges' bands at the last update
            fraction = sum(m.band_fraction for m in margins) / len(margins)
            model.logger.record("train/margin_band_fraction", fraction)

    def sample_batch(self, batch_size: int) -> kernels.Batch:
        model = self.model
        normalize = model._vec_normalize_env
        batch = None if normalize is not None else kernels.sample(model.replay_buffer, batch_size)
        if batch is None:
            d = model.replay_buffer.sample(batch_size, env=normalize)
            batch = kernels.Batch(  # rows flat, as kernels.sample gives them (Box observations of any shape)
                d.observations.float().flatten(1),
                d.actions.float(),
                d.next_observations.float().flatten(1),
                d.dones,
                d.rewards,
                getattr(d, "discounts", None),  # SB3's n-step buffer discounts each sample by its own steps
            )
        return batch

    def critic_pass(self) -> critic.TwinCritic:
        """The hand-written twin critic, built on first use (it rebinds the critics' storage)."""
        twin = self.critic
        if twin is None or not twin.bound(self.twin):
            twin = self.critic = critic.TwinCritic(self.twin, self.twin_target)
        return twin

    def actor_passes(self) -> tuple[Any, Any]:
        """Hand-written passes for actor and target actor, or None each where autograd has to run."""
        found, model = self.actors, self.model
        margin_key = (
            model.threshold_margin,
            *(x for s in self.margin_slots() for x in (s.calibration, s.mode)),
        )
        known = self.margin_key
        stale = (
            known is None
            or len(known) != len(margin_key)
            or any(a is not b for a, b in zip(margin_key, known, strict=True))
        )
        if found is None or stale or not all(p is None or p.valid() for p in found):
            margins = self.margins()
            found = (
                passes.actor_pass(model.actor, read_noise=True, margins=margins),
                passes.actor_pass(model.actor_target),
            )
            if margins and found[0] is None:
                raise ValueError(MARGIN_NEEDS_FAST_PATH)
            self.actors, self.margin_key = found, margin_key
            if found[0] is not None:  # a parameter the pass does not write must not keep a stale gradient
                written = {id(p) for p in found[0].parameters_written()}
                for p in model.actor.parameters():
                    if id(p) not in written:
                        p.grad = None
        return found

    def margin_slots(self) -> list[Any]:
        """The static chip slots whose layer feeds a LIF population (not the output layer): where
        ``model.threshold_margin`` puts a hinge."""
        model = self.model
        neurons = getattr(model.actor, "neurons", None)
        if not model.threshold_margin or neurons is None:
            return []
        slots = [s for s in model.hardware.installed() if s.mode == "static"]
        return [s for s in slots if s.index < len(neurons)]

    def margins(self) -> list[passes.Margin]:
        """The membrane hinges of the actor's updates when ``model.threshold_margin`` > 0: one per LIF
        population a static chip layer feeds (none without one); ValueError when one cannot be built."""
        model, actor = self.model, self.model.actor
        spiking = getattr(actor, "mzi_index", None) is not None
        if model.threshold_margin and model.hardware_mode == "static" and not spiking:
            raise ValueError(MARGIN_NEEDS_FAST_PATH)
        margins = []
        for slot in self.margin_slots():
            noise = slot.calibration.read_noise_std
            if noise is None:
                raise ValueError(
                    f"threshold_margin needs the read-noise std of {slot.name}'s chip, which the calibration "
                    "measures only when it reads the final setting more than once (calibration reads > 1)"
                )
            config = actor.neurons[slot.index].config
            width = passes.margin_widths(noise, MARGIN_SIGMAS, config.beta, actor.time_steps)
            margins.append(passes.Margin(slot.index, width, float(model.threshold_margin)))
        return margins

    def gradient_step(self, batch: kernels.Batch, update_actor: bool) -> tuple[th.Tensor, th.Tensor | None]:
        """One TD3 update on ``batch``: clipped double-Q critic step; when ``update_actor``, an actor step
        on Q1 and Polyak averaging of both targets.  Returns the (detached) losses."""
        model, twin = self.model, self.critic_pass()
        actor_pass, target_pass = self.actor_passes()
        obs, next_obs = batch.observations, batch.next_observations
        with th.no_grad():
            noise = th.empty_like(batch.actions).normal_(0, model.target_policy_noise)
            noise = noise.clamp_(-model.target_noise_clip, model.target_noise_clip)
            next_actions = self.target_actions(target_pass, next_obs)
            next_actions = next_actions.add_(noise).clamp_(-1, 1)
            critic_obs, critic_next = self.critic_inputs(obs), self.critic_inputs(next_obs)
            next_q = twin.target_q(th.cat([critic_next, next_actions], 1)).min(0).values
            if batch.discounts is None:
                target_q = th.addcmul(batch.rewards, 1 - batch.dones, next_q, value=model.gamma)
            else:  # as SB3's TD3.train writes it for an n-step buffer
                target_q = batch.rewards + (1 - batch.dones) * batch.discounts * next_q
            critic_loss = twin.loss_and_grads(th.cat([critic_obs, batch.actions], 1), target_q)
        kernels.adam_step(model.critic.optimizer)
        if not update_actor:
            return critic_loss, None
        q1, actions = self._actor_step(twin, actor_pass, obs, critic_obs)
        if model.proxy is not None:  # the proxy follows the actor as it was before this step
            self.proxy_losses.append(model.proxy.imitate(obs, actions))
        if self.polyak_lists is None:  # parameter lists change only when the MZI layer is swapped
            self.polyak_lists = (list(model.actor.parameters()), list(model.actor_target.parameters()))
        twin.polyak(model.tau)
        kernels.polyak(*self.polyak_lists, model.tau)
        return critic_loss, -q1.mean()

    def target_actions(self, target_pass: Any, next_obs: th.Tensor) -> th.Tensor:
        """The critics' target policy at ``next_obs``: the proxy when the model has one, else the target
        actor (its hand-written pass where there is one)."""
        model = self.model
        if model.proxy is not None:
            return model.proxy(next_obs)
        return target_pass.forward(next_obs) if target_pass else model.actor_target(next_obs)

    def critic_inputs(self, obs: th.Tensor) -> th.Tensor:
        """The observations as the critics read them: normalized by the actor's statistics where the
        critics' extractor does that (``critic_obs_norm``), else as they are."""
        normalizer = getattr(self.model.critic.features_extractor, "normalizer", None)
        return obs if normalizer is None else normalizer(obs)

    def _actor_step(
        self, twin: critic.TwinCritic, actor_pass: Any, obs: th.Tensor, critic_obs: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """Gradient of -Q1(s, actor(s)) into the actor (the critic reading ``critic_obs``), then its Adam
        step; returns Q1 and the actor's actions before the step (detached)."""
        actor = self.model.actor
        columns = slice(obs.shape[1], None)
        if actor_pass is not None:
            with th.no_grad():
                keep: list = []
                actions = actor_pass.forward(obs, keep)
                q1, grad = twin.q1_and_input_grad(th.cat([critic_obs, actions], 1), -1 / len(obs), columns)
                actor_pass.backward(keep, actions, grad)
        else:  # a live or phase-parametrized chip layer: autograd
            actions = actor(obs)
            with th.no_grad():
                q1, grad = twin.q1_and_input_grad(th.cat([critic_obs, actions], 1), -1 / len(obs), columns)
            actor.optimizer.zero_grad()
            actions.backward(grad)
            actions = actions.detach()
        kernels.adam_step(actor.optimizer)
        self.model.hardware.step_digital()
        return q1, actions

    def rollout_ok(self, learning_starts: int) -> bool:
        """The fast rollout action applies: flat Box observations, after warm-up."""
        model = self.model
        simple = self.plain_observations
        return bool(model.fast and self.mode_free and simple and model.num_timesteps >= learning_starts)

    def sample_action(self, action_noise: Any) -> tuple[np.ndarray, np.ndarray]:
        """``TD3._sample_action`` after warm-up, under inference_mode instead of ``predict``: the same
        action (squashed, plus clipped exploration noise), without the mode switches and conversions."""
        model = self.model
        actor_pass = self.actor_passes()[0]
        if actor_pass is not None and self._numpy_rollout(actor_pass):
            scaled = actor_pass.forward_numpy(model._last_obs)
        else:
            with th.inference_mode():
                obs = th.as_tensor(model._last_obs, device=model.device).float()
                scaled = (actor_pass.forward(obs) if actor_pass else model.actor(obs)).cpu().numpy()
        scaled = scaled.reshape(-1, *model.action_space.shape)  # as predict shapes it
        if action_noise is not None:
            scaled = np.clip(scaled + action_noise(), -1, 1)
        if self.action_scale is None:  # SB3's unscale_action, with its constants computed once
            low, high = model.action_space.low, model.action_space.high
            self.action_scale = (low + 0.5 * (high - low), 0.5 * (high - low))
        mid, half = self.action_scale
        return mid + scaled * half, scaled

    def _numpy_rollout(self, actor_pass: Any) -> bool:
        """Rollout actions on arrays: CPU parameters, few envs, and (spiking) direct encoding."""
        model = self.model
        return (
            model.device.type == "cpu" and model.n_envs <= 8 and getattr(actor_pass, "encoder", None) is None
        )


def _box(space: spaces.Space) -> bool:
    """A Box of floats that SB3 feeds to the networks as it is (no one-hot, no image scaling)."""
    return isinstance(space, spaces.Box) and not is_image_space(space)
