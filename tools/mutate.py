"""A mutation check of our own: apply plausible one-line bugs to the core modules, one at a time, run the
test files that should catch each, and report which survive.  Not part of CI (too slow).

    python tools/mutate.py [--only NAME ...] [--list]

Each mutation replaces one exact piece of source text; the script refuses a mutation whose text is not
found exactly once (so the list cannot silently rot), and always restores the file.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = "sb3_photonic_snn"

# (name, file, original, mutated, test files)
MUTATIONS: list[tuple[str, str, str, str, list[str]]] = [
    (
        "static bias from the stale software layer",
        "td3.py",
        "bias = self.mzi_target_bias()",
        "bias = self.spiking_policy.mzi_layer_weight()[1].cpu().numpy()",
        [
            "tests/test_hardware.py::test_mapping_a_trained_phase_layer_keeps_its_bias_and_the_file_acts_the_same"
        ],
    ),
    (
        "lif threshold >= to > (hard reset)",
        "snn.py",
        "(np.less if hard else np.greater_equal)(m, v_th, out=gate)",
        "(np.less_equal if hard else np.greater_equal)(m, v_th, out=gate)",
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    (
        "lif threshold >= to > (soft reset)",
        "snn.py",
        "(np.less if hard else np.greater_equal)(m, v_th, out=gate)",
        "(np.less if hard else np.greater)(m, v_th, out=gate)",
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    (
        "soft reset subtracts 1",
        "snn.py",
        "np.multiply(gate, -v_th, out=nxt)",
        "np.multiply(gate, -1.0, out=nxt)",
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    (
        "atan default alpha",
        "snn.py",
        'DEFAULT_ALPHA = {"atan": 2.0',
        'DEFAULT_ALPHA = {"atan": 2.5',
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    (
        "population width halved",
        "snn.py",
        "self.sigma = float(2 * value_range / (pop_size - 1))",
        "self.sigma = float(value_range / (pop_size - 1))",
        ["tests/test_reference_values.py"],
    ),
    (
        "loss dB/10",
        "photonics/chip.py",
        "10 ** (-cfg.loss_db_per_mzi / 20)",
        "10 ** (-cfg.loss_db_per_mzi / 10)",
        ["tests/test_reference_values.py"],
    ),
    (
        "drift grows with n",
        "photonics/chip.py",
        "self.config.drift_std * math.sqrt(n_vectors)",
        "self.config.drift_std * n_vectors",
        ["tests/test_reference_values.py"],
    ),
    (
        "adc step halved",
        "photonics/chip.py",
        "step = 2 * full_scale / (2**cfg.adc_bits - 1)",
        "step = full_scale / (2**cfg.adc_bits - 1)",
        ["tests/test_reference_values.py"],
    ),
    (
        "live ignores gain",
        "mzi_layers.py",
        "np.asarray(reading) * self.gain",
        "np.asarray(reading)",
        ["tests/test_reference_values.py"],
    ),
    (
        "deviation not over range",
        "evaluation.py",
        "dev = 100.0 * np.abs(a - b) / (action_space.high - action_space.low)",
        "dev = 100.0 * np.abs(a - b)",
        ["tests/test_reference_values.py"],
    ),
    (
        "energy per op x1000",
        "photonics/energy.py",
        '"energy_per_op_pj": total / ops * 1e12',
        '"energy_per_op_pj": total / ops * 1e15',
        ["tests/test_reference_values.py"],
    ),
    (
        "n-step discounts ignored",
        "fast/step.py",
        "if batch.discounts is None:",
        "if True:",
        ["tests/test_sb3_compat.py"],
    ),
    (
        "rollout full range",
        "fast/step.py",
        "0.5 * (high - low))",
        "(high - low))",
        ["tests/test_sb3_compat.py"],
    ),
    (
        "timeouts not masked",
        "fast/kernels.py",
        "_float(done.sub_(done * timeouts.index_select(0, rows)))",
        "_float(done)",
        ["tests/test_td3.py"],
    ),
    (
        "env_idx dropped (memory path)",
        "fast/kernels.py",
        "th.from_numpy(((idx + 1) % buffer.buffer_size) * n + env_idx)",
        "th.from_numpy(((idx + 1) % buffer.buffer_size) * n)",
        ["tests/test_td3.py"],
    ),
    (
        "recalibration not reinstalled",
        "callbacks.py",
        "result = model.map_to_chip(backend, install=mode, **settings)",
        "result = model.map_to_chip(backend, **settings)",
        ["tests/test_hardware.py"],
    ),
    (
        "recalibration counts calls",
        "callbacks.py",
        "period = self.num_timesteps // self.every  # environment steps",
        "period = self.n_calls // self.every  # environment steps",
        ["tests/test_hardware.py"],
    ),
    (
        "cli ValueError exit 1",
        "cli/common.py",
        "return 2, None",
        "return 1, None",
        ["tests/test_cli_errors.py"],
    ),
    (
        "reading check dropped",
        "calibration/meter.py",
        "if not np.all(np.isfinite(y)):",
        "if False:",
        ["tests/test_failures.py"],
    ),
    (
        "failed calibration installed",
        "td3.py",
        "if problem is not None:",
        "if False:",
        ["tests/test_failures.py"],
    ),
    (
        "phase grad sign",
        "fast/mesh_model.py",
        "0.5 * (built.cos * d_sin - built.sin * d_cos)",
        "0.5 * (built.cos * d_sin + built.sin * d_cos)",
        ["tests/test_manual.py"],
    ),
    (
        "newton table dropped",
        "calibration/spgd.py",
        "return np.asarray(offsets.offsets, dtype=np.float64)",
        "return np.zeros_like(u)",
        ["tests/test_hardware.py"],
    ),
    # --- snn.py -----------------------------------------------------------------------------------------
    (
        "lif decay exp(-1/tau)",
        "snn.py",
        "return 1.0 - 1.0 / self.tau_mem",
        "return math.exp(-1.0 / self.tau_mem)",
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    (
        "sigmoid surrogate drops alpha",
        "snn.py",
        "np.subtract(1, x), out=x).__imul__(alpha * scale)",
        "np.subtract(1, x), out=x).__imul__(scale)",
        ["tests/test_snn.py", "tests/test_manual.py"],
    ),
    (
        "first membrane without the decayed rest",
        "snn.py",
        "np.add(current[0] if sequence else current, beta * rest, out=membranes[0])",
        "np.add(current[0] if sequence else current, rest, out=membranes[0])",
        ["tests/test_reference_values.py", "tests/test_snn.py", "tests/test_manual.py"],
    ),
    (
        "tau_mem >= 1 to > 1",
        "snn.py",
        "self.tau_mem >= 1.0):",
        "self.tau_mem > 1.0):",
        ["tests/test_reference_values.py", "tests/test_snn.py"],
    ),
    # --- policies.py ------------------------------------------------------------------------------------
    (
        "rate not divided by T",
        "policies.py",
        "spikes.sum(0), self.head.weight.T, alpha=1 / T))",
        "spikes.sum(0), self.head.weight.T, alpha=1.0))",
        ["tests/test_policy.py", "tests/test_manual.py"],
    ),
    (
        "auto mzi layer needs 3 hidden layers",
        "policies.py",
        "return 1 if n_hidden >= 2 else None",
        "return 1 if n_hidden > 2 else None",
        ["tests/test_policy.py"],
    ),
    (
        "pop_range given pop_size",
        "policies.py",
        'pop_range=sk["pop_range"],',
        'pop_range=sk["pop_size"],',
        [
            "tests/test_policy.py",
            "tests/test_manual.py",
            "tests/test_td3.py::test_save_load_round_trip",
            "tests/test_contracts.py",
        ],
    ),
    (
        "LIFConfig tau and threshold swapped",
        "policies.py",
        "LIFConfig(tau_mem, v_threshold, v_reset, surrogate, surrogate_alpha)",
        "LIFConfig(v_threshold, tau_mem, v_reset, surrogate, surrogate_alpha)",
        ["tests/test_policy.py", "tests/test_manual.py"],
    ),
    (
        "mzi_shape (in, out)",
        "policies.py",
        "return sizes[idx + 1], sizes[idx]",
        "return sizes[idx], sizes[idx + 1]",
        [
            "tests/test_policy.py",
            "tests/test_safe_load.py",
            "tests/test_hardware.py",
            "tests/test_contracts.py",
        ],
    ),
    # --- td3.py -----------------------------------------------------------------------------------------
    (
        "polyak only of shared pairs",
        "td3.py",
        "zip(params, target_params, strict=True) if p is not t]",
        "zip(params, target_params, strict=True) if p is t]",
        ["tests/test_td3.py::test_hardware_aware_training_on_the_fast_path_matches_sb3s_train"],
    ),
    (
        "phase weight not kept on install",
        "td3.py",
        "if isinstance(current, PhaseMZILayer) and not isinstance(module, PhaseMZILayer):",
        "if isinstance(current, PhaseMZILayer) and isinstance(module, PhaseMZILayer):",
        ["tests/test_hardware.py::test_phase_mode_trains_phases_and_round_trips"],
    ),
    (
        "read-noise opt-out inverted",
        "td3.py",
        "noise = cal.read_noise_std if self.train_with_read_noise else None",
        "noise = cal.read_noise_std if not self.train_with_read_noise else None",
        ["tests/test_hardware.py::test_fast_path_adds_read_noise_to_the_actor_update_not_the_target"],
    ),
    (
        "firing-rate keys from lif0",
        "td3.py",
        'f"snn/firing_rate_lif{i + 1}"',
        'f"snn/firing_rate_lif{i}"',
        ["tests/test_td3.py::test_firing_rates_are_logged"],
    ),
    # --- fast/step.py -----------------------------------------------------------------------------------
    (
        "policy delay off by one",
        "fast/step.py",
        "batch, model._n_updates % model.policy_delay == 0)",
        "batch, (model._n_updates - 1) % model.policy_delay == 0)",
        ["tests/test_td3.py::test_fast_gradient_steps_match_sb3_td3"],
    ),
    (
        "target noise clipped at its std",
        "fast/step.py",
        "noise.clamp_(-model.target_noise_clip, model.target_noise_clip)",
        "noise.clamp_(-model.target_policy_noise, model.target_policy_noise)",
        ["tests/test_sb3_compat.py::test_policy_delay_and_target_noise_follow_their_settings"],
    ),
    (
        "target actions not clamped",
        "fast/step.py",
        "next_actions = next_actions.add_(noise).clamp_(-1, 1)",
        "next_actions = next_actions.add_(noise)",
        ["tests/test_td3.py::test_fast_gradient_steps_match_sb3_td3", "tests/test_sb3_compat.py"],
    ),
    (
        "done mask flipped",
        "fast/step.py",
        "th.addcmul(batch.rewards, 1 - batch.dones, next_q, value=model.gamma)",
        "th.addcmul(batch.rewards, batch.dones, next_q, value=model.gamma)",
        ["tests/test_td3.py::test_fast_gradient_steps_match_sb3_td3"],
    ),
    (
        "logged actor loss sign",
        "fast/step.py",
        "return critic_loss, -q1.mean()",
        "return critic_loss, q1.mean()",
        ["tests/test_td3.py", "tests/test_sb3_compat.py"],
    ),
    (
        "exploration noise not clipped",
        "fast/step.py",
        "scaled = np.clip(scaled + action_noise(), -1, 1)",
        "scaled = scaled + action_noise()",
        ["tests/test_sb3_compat.py", "tests/test_td3.py"],
    ),
    # --- fast/passes.py ---------------------------------------------------------------------------------
    (
        "mlp tanh derivative 1 - a",
        "fast/passes.py",
        "g = grad_action * (1 - action * action)\n        for i in range",
        "g = grad_action * (1 - action)\n        for i in range",
        ["tests/test_manual.py"],
    ),
    (
        "lif backward drops the decay",
        "fast/passes.py",
        "nxt = g[t + 1] * beta",
        "nxt = g[t + 1]",
        ["tests/test_manual.py"],
    ),
    (
        "hard-reset carry inverted",
        "fast/passes.py",
        "carry = None if config.v_reset is None else gates.cpu().numpy()",
        "carry = None if config.v_reset is None else 1 - gates.cpu().numpy()",
        ["tests/test_manual.py"],
    ),
    (
        "numpy rollout divides the rate twice",
        "fast/passes.py",
        "self.head.forward_numpy(spikes.sum(0), alpha=1 / T)",
        "self.head.forward_numpy(spikes.mean(0), alpha=1 / T)",
        ["tests/test_manual.py"],
    ),
    # --- fast/critic.py ---------------------------------------------------------------------------------
    (
        "critic mse gradient 1/batch",
        "fast/critic.py",
        "g = diff.mul_(2.0 / batch)",
        "g = diff.mul_(1.0 / batch)",
        ["tests/test_manual.py"],
    ),
    (
        "critic polyak 1 - tau",
        "fast/critic.py",
        "self.target_flat.lerp_(self.flat, tau)",
        "self.target_flat.lerp_(self.flat, 1 - tau)",
        ["tests/test_manual.py", "tests/test_td3.py::test_fast_gradient_steps_match_sb3_td3"],
    ),
    (
        "target Q from the online critic",
        "fast/critic.py",
        "zip(self.twt, self.tbu, self.relu, strict=True)",
        "zip(self.wt, self.bu, self.relu, strict=True)",
        ["tests/test_manual.py", "tests/test_td3.py::test_fast_gradient_steps_match_sb3_td3"],
    ),
    # --- fast/layers.py ---------------------------------------------------------------------------------
    (
        "weight grad divided by alpha",
        "fast/layers.py",
        "w_grad.mul_(alpha)",
        "w_grad.div_(alpha)",
        ["tests/test_manual.py"],
    ),
    (
        "read noise on the target pass",
        "fast/layers.py",
        "self.noise = module.read_noise if read_noise else None",
        "self.noise = module.read_noise if not read_noise else None",
        ["tests/test_hardware.py::test_fast_path_adds_read_noise_to_the_actor_update_not_the_target"],
    ),
    (
        "phase bias grad overwritten",
        "fast/layers.py",
        "self.bias.grad = bias_grad if self.bias.grad is None else self.bias.grad.add_(bias_grad)",
        "self.bias.grad = bias_grad",
        [
            "tests/test_manual.py",
            "tests/test_td3.py::test_hardware_aware_training_on_the_fast_path_matches_sb3s_train",
        ],
    ),
    # --- fast/kernels.py --------------------------------------------------------------------------------
    (
        "wrapped memory sampler draws pos",
        "fast/kernels.py",
        "np.random.randint(1, buffer.buffer_size, size=batch_size) + buffer.pos",
        "np.random.randint(0, buffer.buffer_size, size=batch_size) + buffer.pos",
        ["tests/test_td3.py::test_fast_sampler_draws_what_sb3_draws"],
    ),
    (
        "actor polyak arguments swapped",
        "fast/kernels.py",
        "th._foreach_lerp_(target, source, tau)",
        "th._foreach_lerp_(source, target, tau)",
        ["tests/test_td3.py::test_fast_gradient_steps_match_sb3_td3"],
    ),
    (
        "adam betas swapped",
        "fast/kernels.py",
        'beta1, beta2 = group["betas"]',
        'beta2, beta1 = group["betas"]',
        ["tests/test_manual.py"],
    ),
    (
        "fused adam drops weight decay",
        "fast/kernels.py",
        'weight_decay=group["weight_decay"],',
        "weight_decay=0.0,",
        ["tests/test_manual.py", "tests/test_td3.py::test_fast_gradient_steps_match_sb3_td3"],
    ),
    # --- fast/mesh_model.py -----------------------------------------------------------------------------
    (
        "array model attenuator full angle",
        "fast/mesh_model.py",
        "atten = np.cos(phases[self.n_mzi :] / 2)",
        "atten = np.cos(phases[self.n_mzi :])",
        ["tests/test_manual.py"],
    ),
    (
        "log-gain grad from the bare mesh",
        "fast/mesh_model.py",
        "grad_log_gain = float(np.sum(grad_weight * built.weight))",
        "grad_log_gain = float(np.sum(grad_weight * built.mesh))",
        ["tests/test_manual.py"],
    ),
    # --- photonics/chip.py ------------------------------------------------------------------------------
    (
        "voltage_for adds the offset",
        "photonics/chip.py",
        "np.mod(np.asarray(phase) - offset, 4 * math.pi)",
        "np.mod(np.asarray(phase) + offset, 4 * math.pi)",
        [
            "tests/test_hardware.py::test_hardware_aware_mapping_programs_the_trained_phases_with_a_characterized_table"
        ],
    ),
    (
        "dac step v_max / 2^bits",
        "photonics/chip.py",
        "step = self.config.v_max / (2**bits - 1)",
        "step = self.config.v_max / 2**bits",
        ["tests/test_photonics.py::test_dac_quantization_makes_steps"],
    ),
    (
        "offsets subtracted from the drive",
        "photonics/chip.py",
        "return drive + th.as_tensor(self.offsets)",
        "return drive - th.as_tensor(self.offsets)",
        ["tests/test_calibration.py::test_sweeps_improve_a_typical_chip_and_offsets_table_helps"],
    ),
    (
        "detector noise not scaled by full scale",
        "photonics/chip.py",
        "cfg.detector_noise * full_scale\n",
        "cfg.detector_noise\n",
        ["tests/test_photonics.py::test_noise_makes_repeated_measurements_differ_and_seed_repeats"],
    ),
    # --- photonics/mesh.py ------------------------------------------------------------------------------
    (
        "rotation block transposed",
        "photonics/mesh.py",
        "return th.stack([th.stack([c, -s], -1), th.stack([s, c], -1)], -2)",
        "return th.stack([th.stack([c, s], -1), th.stack([-s, c], -1)], -2)",
        ["tests/test_photonics.py::test_clements_reconstructs_orthogonal"],
    ),
    (
        "neighbours two pitches apart",
        "photonics/mesh.py",
        "np.abs(p[:, None, 1] - p[None, :, 1]), 2.0)",
        "np.abs(p[:, None, 1] - p[None, :, 1]), 4.0)",
        ["tests/test_photonics.py::test_crosstalk_couples_neighbouring_heaters"],
    ),
    (
        "large svd meshes in the wrong order",
        "photonics/mesh.py",
        "return m_u @ (atten[:, None] * m_v)",
        "return m_v @ (atten[:, None] * m_u)",
        ["tests/test_photonics.py::test_svd_topology_reproduces_any_real_matrix"],
    ),
    # --- photonics/clements.py --------------------------------------------------------------------------
    (
        "clements angle not doubled",
        "photonics/clements.py",
        "theta = 2 * math.atan2(u[r, k], u[r, k + 1])",
        "theta = math.atan2(u[r, k], u[r, k + 1])",
        ["tests/test_photonics.py::test_clements_reconstructs_orthogonal"],
    ),
    (
        "clements output signs: left angles not negated",
        "photonics/clements.py",
        "[(k, -t * signs[k] * signs[k + 1] if flip_out else -t)",
        "[(k, t * signs[k] * signs[k + 1] if flip_out else -t)",
        ["tests/test_photonics.py::test_clements_reconstructs_orthogonal"],
    ),
    # --- photonics/programming.py -----------------------------------------------------------------------
    (
        "cosine similarity unsigned",
        "photonics/programming.py",
        "return float(a @ b / denom) if denom > 0 else 0.0",
        "return float(abs(a @ b) / denom) if denom > 0 else 0.0",
        [
            "tests/test_photonics.py::test_split_error_and_offsets_and_drift_change_the_matrix",
            "tests/test_calibration.py::test_spgd_works_with_any_conforming_backend",
            "tests/test_calibration.py::test_spgd_defaults_fit_backends_whose_ranges_differ_tenfold",
        ],
    ),
    (
        "svd gain from the smallest singular value",
        "photonics/programming.py",
        "gain = float(s[0])",
        "gain = float(s[-1])",
        ["tests/test_photonics.py::test_svd_topology_reproduces_any_real_matrix"],
    ),
    (
        "paper gain signed max",
        "photonics/programming.py",
        "gain = float(np.abs(d).max())",
        "gain = float(d.max())",
        ["tests/test_photonics.py::test_paper_ceiling_for_random_targets"],
    ),
    # --- photonics/energy.py ----------------------------------------------------------------------------
    (
        "laser power times wall-plug efficiency",
        "photonics/energy.py",
        "spec.laser_optical_mw * 1e-3 / spec.laser_wall_plug_efficiency",
        "spec.laser_optical_mw * 1e-3 * spec.laser_wall_plug_efficiency",
        [
            "tests/test_reference_values.py",
            "tests/test_photonics.py::test_energy_preset_reproduces_the_paper_chip",
        ],
    ),
    (
        "latency without group index",
        "photonics/energy.py",
        "spec.optical_path_mm * 1e-3 * spec.group_index / C_M_PER_S * 1e12",
        "spec.optical_path_mm * 1e-3 / C_M_PER_S * 1e12",
        [
            "tests/test_reference_values.py",
            "tests/test_photonics.py::test_energy_preset_reproduces_the_paper_chip",
        ],
    ),
    # --- photonics/heater_power.py ----------------------------------------------------------------------
    (
        "chooser picks the dearer drive",
        "photonics/heater_power.py",
        "int(self.cost(k, candidates[1]) < self.cost(k, candidates[0]))",
        "int(self.cost(k, candidates[1]) > self.cost(k, candidates[0]))",
        ["tests/test_photonics.py::test_cheapest_phases_keep_the_matrix_and_halve_the_heater_power"],
    ),
    (
        "angle mirrored on equal signs",
        "photonics/heater_power.py",
        "theta = phases[k] if signs[i] == signs[i + 1] else -phases[k]",
        "theta = phases[k] if signs[i] != signs[i + 1] else -phases[k]",
        ["tests/test_photonics.py::test_cheapest_phases_keep_the_matrix_and_halve_the_heater_power"],
    ),
    (
        "dark mode sign not tried",
        "photonics/heater_power.py",
        "for free in (1.0, -1.0):",
        "for free in (1.0,):",
        ["tests/test_photonics.py::test_cheapest_phases_by_hand_on_the_smallest_paper_mesh"],
    ),
    # --- calibration/spgd.py ----------------------------------------------------------------------------
    (
        "spgd gradient sign",
        "calibration/spgd.py",
        "grad = (s.loss(cos_p) - s.loss(cos_m)) / (2 * s.delta) * sign",
        "grad = (s.loss(cos_m) - s.loss(cos_p)) / (2 * s.delta) * sign",
        ["tests/test_calibration.py::test_spgd_works_with_any_conforming_backend"],
    ),
    (
        "adam second moment not bias-corrected",
        "calibration/spgd.py",
        "(np.sqrt(v2 / (1 - 0.999**it)) + 1e-8)",
        "(np.sqrt(v2) + 1e-8)",
        [
            "tests/test_calibration.py::test_spgd_works_with_any_conforming_backend",
            "tests/test_calibration.py::test_spgd_defaults_fit_backends_whose_ranges_differ_tenfold",
            "tests/test_calibration.py::test_newton_steps_from_an_offset_table_beat_spgd_alone",
            "tests/test_contracts.py",
        ],
    ),
    (
        "sweep probes span a closed period",
        "calibration/spgd.py",
        "steps = base + PERIOD * np.arange(points) / points",
        "steps = base + PERIOD * np.arange(points) / (points - 1)",
        [
            "tests/test_calibration.py::test_sweeps_improve_a_typical_chip_and_offsets_table_helps",
            "tests/test_contracts.py",
        ],
    ),
    (
        "one newton trial",
        "calibration/spgd.py",
        "for scale in (1.0, 0.5):",
        "for scale in (1.0,):",
        ["tests/test_calibration.py::test_newton_steps_from_an_offset_table_beat_spgd_alone"],
    ),
    (
        "read noise std without the gain",
        "calibration/spgd.py",
        "read_noise_std=None if spread is None else (abs(g) * spread).tolist(),",
        "read_noise_std=None if spread is None else spread.tolist(),",
        ["tests/test_calibration.py::test_equivalent_averages_its_reads_to_cut_the_twins_noise"],
    ),
    # --- calibration/meter.py ---------------------------------------------------------------------------
    (
        "measurements counted per call",
        "calibration/meter.py",
        "self.count += self.inputs.shape[0]",
        "self.count += 1",
        ["tests/test_calibration.py::test_spgd_works_with_any_conforming_backend"],
    ),
    (
        "read spread pooled over outputs",
        "calibration/meter.py",
        "ys.var(axis=0, ddof=1).mean(axis=0)",
        "ys.var(axis=0, ddof=1).mean(axis=1)",
        [
            "tests/test_calibration.py::test_equivalent_averages_its_reads_to_cut_the_twins_noise",
            "tests/test_hardware.py::test_fast_path_adds_read_noise_to_the_actor_update_not_the_target",
            "tests/test_contracts.py",
        ],
    ),
    (
        "scaled coordinates ignore the lower bound",
        "calibration/meter.py",
        "return PERIOD * (np.asarray(v, dtype=np.float64) - self.v_lo) / self.v_span",
        "return PERIOD * np.asarray(v, dtype=np.float64) / self.v_span",
        [
            "tests/test_calibration.py::test_spgd_works_with_any_conforming_backend",
            "tests/test_calibration.py::test_spgd_defaults_fit_backends_whose_ranges_differ_tenfold",
            "tests/test_contracts.py",
        ],
    ),
    # --- calibration/settings.py ------------------------------------------------------------------------
    (
        "explicit start never refines",
        "calibration/settings.py",
        'refine = self.init in ("model", "explicit") and has_table',
        'refine = self.init == "model" and has_table',
        [
            "tests/test_hardware.py::test_hardware_aware_mapping_programs_the_trained_phases_with_a_characterized_table"
        ],
    ),
    (
        "nmse loss unsigned",
        "calibration/settings.py",
        "else 1.0 - cos * abs(cos)",
        "else 1.0 - cos * cos",
        ["tests/test_calibration.py::test_data_probe_and_nmse_objective", "tests/test_contracts.py"],
    ),
    (
        "characterize allowed with explicit voltages",
        "calibration/settings.py",
        'if isinstance(offsets, str) and init != "model":',
        'if isinstance(offsets, str) and init == "random":',
        [
            "tests/test_calibration.py::test_bad_input_raises_value_error",
            "tests/test_calibration.py::test_characterized_model_start_reaches_099_on_a_typical_svd_chip",
            "tests/test_cli_errors.py",
            "tests/test_contracts.py",
        ],
    ),
    # --- calibration/characterization.py ----------------------------------------------------------------
    (
        "attenuator offset sign",
        "calibration/characterization.py",
        "offset = 2 * math.atan2(-c, b)",
        "offset = 2 * math.atan2(c, b)",
        ["tests/test_calibration.py::test_characterization_uses_only_the_protocol"],
    ),
    (
        "worst characterization attempt kept",
        "calibration/characterization.py",
        "found.sort(key=lambda f: f[0])",
        "found.sort(key=lambda f: -f[0])",
        [
            "tests/test_calibration.py::test_characterization_uses_only_the_protocol",
            "tests/test_contracts.py",
        ],
    ),
    # --- calibration/result.py --------------------------------------------------------------------------
    (
        "min_cosine inclusive",
        "calibration/result.py",
        "not self.cosine > min_cosine:",
        "not self.cosine >= min_cosine:",
        ["tests/test_failures.py", "tests/test_contracts.py"],
    ),
    (
        "read noise not loaded",
        "calibration/result.py",
        'read_noise_std=_floats_or_none(payload.get("read_noise_std")),',
        "read_noise_std=None,",
        ["tests/test_calibration.py::test_save_load_round_trip_without_pickle"],
    ),
    (
        "all-zero check needs every entry",
        "calibration/result.py",
        "if not np.any(self.equivalent):",
        "if not np.all(self.equivalent):",
        ["tests/test_failures.py", "tests/test_contracts.py"],
    ),
    # --- callbacks.py -----------------------------------------------------------------------------------
    (
        "at_step fires a step late",
        "callbacks.py",
        "done >= self.at_step:",
        "done > self.at_step:",
        ["tests/test_hardware.py::test_callbacks_fire_at_the_right_step"],
    ),
    (
        "at_step counted from 0 in a later learn",
        "callbacks.py",
        "self._start_timesteps = self.num_timesteps",
        "self._start_timesteps = 0",
        ["tests/test_hardware.py::test_callbacks_fire_at_the_right_step", "tests/test_contracts.py"],
    ),
    (
        "recalibration compares the transposed reading",
        "callbacks.py",
        "measured = np.asarray(backend.measure(np.eye(backend.n_inputs))).T",
        "measured = np.asarray(backend.measure(np.eye(backend.n_inputs)))",
        [
            "tests/test_hardware.py::test_recalibration_on_drift",
            "tests/test_hardware.py::test_recalibration_counts_environment_steps_and_reinstalls_the_new_matrix",
            "tests/test_contracts.py",
        ],
    ),
    # --- mzi_layers.py ----------------------------------------------------------------------------------
    (
        "live layer without straight-through gradient",
        "mzi_layers.py",
        "return linear + (chip - linear).detach() + self.bias",
        "return chip + self.bias",
        [
            "tests/test_reference_values.py",
            "tests/test_hardware.py::test_live_mode_calls_the_backend",
            "tests/test_contracts.py",
        ],
    ),
    (
        "static read noise in eval mode too",
        "mzi_layers.py",
        "if self.training and self.read_noise is not None:",
        "if self.read_noise is not None:",
        ["tests/test_hardware.py::test_static_layer_adds_the_measured_read_noise_only_in_training"],
    ),
    (
        "phase layer gain not logged",
        "mzi_layers.py",
        "th.tensor(math.log(max(float(gain), 1e-12)), dtype=th.float64)",
        "th.tensor(max(float(gain), 1e-12), dtype=th.float64)",
        [
            "tests/test_manual.py",
            "tests/test_hardware.py::test_phase_mode_trains_phases_and_round_trips",
            "tests/test_td3.py::test_hardware_aware_training_on_the_fast_path_matches_sb3s_train",
            "tests/test_contracts.py",
        ],
    ),
    # --- evaluation.py ----------------------------------------------------------------------------------
    (
        "p95 as the 0.95th percentile",
        "evaluation.py",
        "np.percentile(dev, 95)",
        "np.percentile(dev, 0.95)",
        ["tests/test_reference_values.py"],
    ),
    (
        "layer error over the global range",
        "evaluation.py",
        "span = y_sw.max(0) - y_sw.min(0)",
        "span = y_sw.max() - y_sw.min()",
        ["tests/test_hardware.py::test_evaluation_metrics", "tests/test_contracts.py"],
    ),
    (
        "deployed flag inverted",
        "evaluation.py",
        "with contextlib.nullcontext() if deployed else model.software_path():",
        "with model.software_path() if deployed else contextlib.nullcontext():",
        ["tests/test_hardware.py::test_evaluation_metrics", "tests/test_contracts.py"],
    ),
    # --- cli/config.py ----------------------------------------------------------------------------------
    (
        "unary minus dropped",
        "cli/config.py",
        "return -value if isinstance(node.op, ast.USub) else value",
        "return value",
        ["tests/test_contracts.py"],
    ),
    (
        "default mapping paper",
        "cli/config.py",
        'name = hw.get("mapping", "best")',
        'name = hw.get("mapping", "paper")',
        ["tests/test_contracts.py"],
    ),
    # --- the zoo front-end and sweeps ------------------------------------------------------------------
    (
        "hybrid: -n counts pretraining only",
        "cli/hybrid.py",
        "return total - finetune, finetune",
        "return total, finetune",
        ["tests/test_cli.py::test_train_writes_the_zoo_layout"],
    ),
    (
        "resume restarts the step count",
        "cli/experiment.py",
        "reset_num_timesteps=not self.continue_training",
        "reset_num_timesteps=True",
        ["tests/test_cli.py::test_continue_training_from_checkpoint"],
    ),
    (
        "hybrid accepts observation wrappers",
        "cli/experiment.py",
        'if self.pipeline == "hybrid" and wrapping:',
        "if False:",
        ["tests/test_zoo_cli.py::test_zoo_flags_refuse_a_hybrid_run_without_our_algorithm"],
    ),
    (
        "zoo schedule string not recognized",
        "cli/config.py",
        "if SCHEDULE.fullmatch(word):",
        "if False:",
        ["tests/test_zoo_cli.py::test_zoo_keys_n_envs_normalize_wrapper_callback_and_schedules"],
    ),
    (
        "sweep table: variance for std",
        "cli/sweep_results.py",
        "(float(np.mean(values)), float(np.std(values)))",
        "(float(np.mean(values)), float(np.var(values)))",
        ["tests/test_sweep.py::test_the_table_has_one_row_per_configuration_over_its_seeds"],
    ),
    (
        "sweep: final reward from the first evaluation",
        "cli/sweep.py",
        '"final_reward": float(means[-1]),',
        '"final_reward": float(means[0]),',
        ["tests/test_sweep.py::test_a_killed_sweep_resumes_and_keeps_its_finished_trial"],
    ),
    (
        "an included trial counted twice",
        "cli/sweep_results.py",
        "        if point in seen:",
        "        if False:",
        ["tests/test_sweep.py::test_an_included_results_json_joins_the_stored_trials_once"],
    ),
    (
        "an included run from another grid accepted",
        "cli/sweep_results.py",
        'if unknown or labels["seed"] not in sweep.seeds:',
        "if False:",
        ["tests/test_sweep.py::test_an_included_results_json_joins_the_stored_trials_once"],
    ),
    (
        "the zoo's fast path not switched off by fast:false",
        "cli/config.py",
        '} | {"n_timesteps", "noise_type", "noise_std", "fast", "train_with_read_noise", "hardware"}',
        '} | {"n_timesteps", "noise_type", "noise_std", "train_with_read_noise", "hardware"}',
        ["tests/test_zoo_cli.py::test_the_zoos_td3_entry_trains_the_same_network_under_both_algos"],
    ),
    # --- cli/checks.py ----------------------------------------------------------------------------------
    (
        "inf accepted as a number",
        "cli/checks.py",
        "and not isinstance(value, bool) and math.isfinite(value)",
        "and not isinstance(value, bool)",
        ["tests/test_contracts.py"],
    ),
    (
        "gamma 0 accepted",
        "cli/checks.py",
        "return _number(value) and 0 < value <= 1",
        "return _number(value) and 0 <= value <= 1",
        ["tests/test_contracts.py"],
    ),
    # --- the membrane margin ----------------------------------------------------------------------------
    (
        "margin hinge pulls membranes toward the threshold",
        "fast/passes.py",
        "grad = np.divide(-np.sign(d), self.width",
        "grad = np.divide(np.sign(d), self.width",
        ["tests/test_manual.py"],
    ),
    (
        "margin width not grown over the time steps",
        "fast/passes.py",
        "growth = np.sqrt(np.cumsum(beta ** (2 * np.arange(T))))",
        "growth = np.ones(T)",
        [
            "tests/test_manual.py",
            "tests/test_hardware.py::test_threshold_margin_hinges_the_chip_fed_membranes_on_the_measured_noise",
        ],
    ),
    (
        "margin kept after it is switched off",
        "fast/step.py",
        "margin_key = (model.threshold_margin, model.calibration, model.hardware_mode)",
        "margin_key = (model.calibration, model.hardware_mode)",
        ["tests/test_hardware.py::test_threshold_margin_hinges_the_chip_fed_membranes_on_the_measured_noise"],
    ),
    (
        "a sweep's trial outlives its killed driver",
        "cli/sweep.py",
        "        os._exit(1)",
        "        pass",
        ["tests/test_sweep.py::test_a_trial_process_ends_when_its_parent_is_killed"],
    ),
    (
        "resume chain from a relative -i path lost",
        "cli/figures.py",
        "return next((up / agent for up in run.resolve().parents if (up / agent).parent.is_dir()), agent)",
        "return agent",
        ["tests/test_cli.py::test_figure_curves_follow_a_resumed_run_back_to_its_checkpoint"],
    ),
    (
        "enjoy records from gymnasium's fixed camera",
        "cli/enjoy.py",
        'return {"camera_name": "track"}',
        "return {}",
        ["tests/test_zoo_cli.py::test_enjoy_records_two_seconds_that_follow_the_running_cheetah"],
    ),
]


def run(name: str, rel: str, original: str, mutated: str, tests: list[str]) -> bool:
    """True when the mutation is caught (a test fails)."""
    path = ROOT / PKG / rel
    text = path.read_text()
    if text.count(original) != 1:
        raise SystemExit(f"{name}: the original text occurs {text.count(original)} times in {rel}")
    try:
        path.write_text(text.replace(original, mutated))
        done = subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
            cwd=ROOT, capture_output=True, text=True, timeout=1200,
        )  # fmt: skip
    finally:
        path.write_text(text)
    return done.returncode != 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--only", nargs="*", help="names of the mutations to run")
    p.add_argument("--list", action="store_true")
    args = p.parse_args()
    chosen = [m for m in MUTATIONS if not args.only or m[0] in args.only]
    if args.list:
        print("\n".join(m[0] for m in chosen))
        return
    caught = 0
    for name, rel, original, mutated, tests in chosen:
        t0 = time.perf_counter()
        ok = run(name, rel, original, mutated, tests)
        caught += ok
        print(
            f"{'caught  ' if ok else 'SURVIVED'} {name} ({rel}, {time.perf_counter() - t0:.0f} s)", flush=True
        )
    print(f"score: {caught} of {len(chosen)} caught ({100 * caught / max(len(chosen), 1):.0f} %)")


if __name__ == "__main__":
    main()
