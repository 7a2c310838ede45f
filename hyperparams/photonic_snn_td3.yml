# rl-zoo style hyperparameters for PhotonicSNNTD3 (python -m sb3_photonic_snn.train --env ENV).
# TD3 fields follow the zoo's td3.yml; the actor is the paper's spiking 16x16, the critics 32x32.
# policy_kwargs may be a mapping or a "dict(...)" string; both are parsed without eval.
# hardware: used by --pipeline hybrid (pretrain map_step steps, map L2 onto the chip, fine-tune
# finetune_steps more with L2 on the chip).  mapping: best (default: L2 trained in the chip's phases,
# mapped with an offset table characterized in situ) or paper (a software L2, SPGD from random voltages);
# hardware_aware and calibration, when given, override the preset.

Pendulum-v1:
  n_timesteps: 30000
  policy: SpikingMlpPolicy
  policy_kwargs: "dict(time_steps=1, net_arch=dict(pi=[16, 16], qf=[32, 32]))"
  learning_starts: 10000
  noise_type: normal
  noise_std: 0.1
  gamma: 0.98
  buffer_size: 200000
  batch_size: 256
  learning_rate: !!float 1e-3
  train_freq: 1
  gradient_steps: 1
  hardware:
    topology: paper
    preset: typical
    chip_seed: 0
    map_step: 30000
    finetune_steps: 10000
    mode: static
    mapping: best  # or paper; see docs/cli.md

HalfCheetah-v4: &mujoco
  n_timesteps: !!float 1e6
  policy: SpikingMlpPolicy
  policy_kwargs:
    time_steps: 4
    net_arch:
      pi: [16, 16]
      qf: [32, 32]
  learning_starts: 10000
  noise_type: normal
  noise_std: 0.1
  gamma: 0.99
  buffer_size: 1000000
  batch_size: 256
  learning_rate: !!float 1e-3
  train_freq: 1
  gradient_steps: 1
  hardware:
    topology: paper
    preset: typical
    chip_seed: 0
    map_step: 750000
    finetune_steps: 250000
    mode: static
    mapping: best  # or paper; see docs/cli.md

HalfCheetah-v5: *mujoco
Hopper-v4: *mujoco
Walker2d-v4: *mujoco
Ant-v4: *mujoco

default:
  n_timesteps: !!float 1e6
  policy: SpikingMlpPolicy
  policy_kwargs: "dict(time_steps=4, net_arch=dict(pi=[16, 16], qf=[32, 32]))"
  learning_starts: 10000
  noise_type: normal
  noise_std: 0.1
  hardware:
    topology: paper
    preset: typical
    map_step: 750000
    finetune_steps: 250000
    mode: static
    mapping: best
