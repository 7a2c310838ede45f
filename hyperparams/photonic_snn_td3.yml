# rl-zoo style hyperparameters for PhotonicSNNTD3 (python -m sb3_photonic_snn.train --env ENV).
# TD3 fields follow the zoo's td3.yml; the actor is the paper's spiking 16x16, the critics 32x32.
# policy_kwargs may be a mapping or a "dict(...)" string; both are parsed without eval.
# hardware: used by --pipeline hybrid, which trains n_timesteps (or -n) steps in all: the last
# finetune_steps of them with L2 mapped onto the chip, the rest in software before it.
# mapping: best (default: L2 trained in the chip's phases, mapped with an offset table characterized in
# situ) or paper (a software L2, SPGD from random voltages); hardware_aware and calibration, when given,
# override the preset.

Pendulum-v1:
  n_timesteps: 40000  # 30k in software, then 10k with L2 on the chip (hybrid)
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
    finetune_steps: 10000
    mode: static
    mapping: best  # or paper; see docs/cli.md

# HalfCheetah-v4 presets (--preset paper|best); the plain HalfCheetah-v4 entry is the best one.
# paper: the paper's sizes (critic 23x32x32x1), 1M steps, 750k pretraining + 250k on the chip.
"HalfCheetah-v4:paper": &mujoco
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
    finetune_steps: 250000
    mode: static
    mapping: best  # or paper; see docs/cli.md
    read_noise: false  # exact fine-tuning: what the HalfCheetah-v4 agents in zoo/ were measured with

# best: the same chip-side actor, a 64x64 critic (never on the chip), 900k + 100k steps; the highest
# hybrid reward measured (zoo/README.md: against a 128x128 critic at 500k steps and the paper preset).
"HalfCheetah-v4:best": &best
  <<: *mujoco
  policy_kwargs:
    time_steps: 4
    net_arch:
      pi: [16, 16]
      qf: [64, 64]
  hardware:
    topology: paper
    preset: typical
    chip_seed: 0
    finetune_steps: 100000
    mode: static
    mapping: best
    read_noise: false

HalfCheetah-v4: *best

# tiles64 (issue 29; zoo/ HalfCheetah-v4_tiles64, 3 seeds: live 8235 +- 1275): a 64-wide actor whose 64x64 L2 runs on 16 tiles of typical 16x16
# paper chips (one chip per tile), mapped with the in-situ characterized model start on each tile (no
# hardware-aware training: it trains one chip's phases), a 64x64 critic, 900k + 100k steps; a live forward
# averages 4 readouts (hw vs twin 0.67-1.25 %, where one readout gave 1.20-3.52 %).
"HalfCheetah-v4:tiles64": &tiles64
  <<: *mujoco
  policy_kwargs:
    time_steps: 4
    net_arch:
      pi: [64, 64]
      qf: [64, 64]
  hardware: &tiles64_hardware
    topology: paper
    preset: typical
    chip_seed: 0
    tile_size: 16
    finetune_steps: 100000
    mode: static
    mapping: best
    hardware_aware: false
    read_noise: false
    live_reads: 4
    calibration:
      init: model
      offsets: characterize
      iterations: 500
# tiles64_all (issues 28, 29): the same agent with its whole actor on tiles of typical 16x16 paper chips,
# mapped from input to output: L1 (64x17: 8 tiles) at 800k, L2 (64x64: 16 tiles) 75k steps later, the
# output layer (6x64: 4 tiles) 75k after that, each frozen once mapped while the layers after it adapt
# (hardware.layers: all; chip seeds from chip_seed + 1000 (layer + 1) for L1 and the output layer).
"HalfCheetah-v4:tiles64_all":
  <<: *tiles64
  hardware:
    <<: *tiles64_hardware
    finetune_steps: 200000
    layers: all
    layer_stagger: 75000
    live_reads: 1  # as its measured run (docs/benchmarks/whole_actor.md), before tiles64 took 4
HalfCheetah-v5: *mujoco

# The rest of the MuJoCo suite: the paper's actor and chip, rl-zoo's TD3 settings for these envs (td3.yml's
# mujoco defaults: 1M steps, learning_starts 10000, normal noise 0.1, lr 1e-3, batch 256, gamma 0.99, which
# the best preset already holds), and the best preset's 64x64 critic with its last 100k steps on the chip.
# (ENV:best names the same entry, for --preset best and the zoo's ENV_best agents)
Hopper-v4: *best
"Hopper-v4:best": *best
Walker2d-v4: *best
"Walker2d-v4:best": *best
Ant-v4: *best
"Ant-v4:best": *best

# suite (issue 42): the spiking actor of the one ablation arm measured so far (docs/benchmarks/suite.md:
# Walker2d-v4 4735 at 300k in software, against 472): observations normalized by running statistics for
# the actor and the critics alike (obs_norm + critic_obs_norm: the zoo's normalize, inside the model),
# population coding of 10 per dimension, a 64-wide actor whose 64x64 L2 runs on 16 tiles of typical
# 16x16 paper chips (as tiles64), 256x256 critics; 900k steps in software, then 100k with L2 on the
# tiles. No proxy target: the arm with one (and the actor alone normalized) lagged at 200k (1091, every
# episode falling). Its 1M-step agents are not trained yet.
"Walker2d-v4:suite": &suite
  <<: *mujoco
  policy_kwargs:
    time_steps: 4
    obs_norm: true
    critic_obs_norm: true
    encoding: population
    net_arch:
      pi: [64, 64]
      qf: [256, 256]
  hardware: *tiles64_hardware
"Hopper-v4:suite": *suite
"Ant-v4:suite": *suite
"HalfCheetah-v4:suite": *suite

# suite_all (issue 46): the suite agent with its whole actor on tiles of typical 16x16 paper chips, mapped
# from input to output as tiles64_all: L1 (64 x 10 obs_dim, population-coded inputs) at the start of the
# last 200k steps, L2 75k steps later, the output layer 75k after that; each chip layer's digital side (a
# gain and bias per output) trained from its mapping on, so that the actor still learns once every layer
# is on chips. Measured: one Walker2d-v4 agent from a 300k software checkpoint, live 3935 without falls
# (without the digital sides: -21; docs/benchmarks/whole_actor.md).
"HalfCheetah-v4:suite_all": &suite_all
  <<: *suite
  hardware:
    <<: *tiles64_hardware
    finetune_steps: 200000
    layers: all
    layer_stagger: 75000
    digital: true
"Hopper-v4:suite_all": *suite_all
"Walker2d-v4:suite_all": *suite_all
"Ant-v4:suite_all": *suite_all

# suite_all_phases (issue 46): suite_all with hardware-aware training of every layer on its tiles: from the
# run's start (with -i, from the software checkpoint it continues: -n 200000 from a suite agent's) L1, L2
# and the output layer each train in the phases and gains of their typical 16x16 paper tiles, so that each
# stays a matrix its tiles can realize; then L1 is mapped 100k steps before the end, L2 25k later, the
# output layer 25k after that, each from the characterized model's fit, with trained digital sides.
"HalfCheetah-v4:suite_all_phases": &suite_all_phases
  <<: *suite
  hardware:
    <<: *tiles64_hardware
    hardware_aware: true
    finetune_steps: 100000
    layers: all
    layer_stagger: 25000
    digital: true
"Hopper-v4:suite_all_phases": *suite_all_phases
"Walker2d-v4:suite_all_phases": *suite_all_phases
"Ant-v4:suite_all_phases": *suite_all_phases

# suite_l12 (issue 46): L1 and L2 on tiles, 98.6 % of the suite actor's multiply-accumulates, the output
# layer (384 MACs) in software so that fine-tuning still has a layer that learns after the last mapping:
# L1 at the start of the last 200k steps, L2 75k later. Its measured state is the suite_all run's 400k
# checkpoint (Walker2d-v4 seed 0: 3556-3905 without falls; docs/benchmarks/whole_actor.md); its own runs
# are not trained yet.
"HalfCheetah-v4:suite_l12": &suite_l12
  <<: *suite
  hardware:
    <<: *tiles64_hardware
    finetune_steps: 200000
    layers: [0, 1]
    layer_stagger: 75000
"Hopper-v4:suite_l12": *suite_l12
"Walker2d-v4:suite_l12": *suite_l12
"Ant-v4:suite_l12": *suite_l12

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
    finetune_steps: 250000
    mode: static
    mapping: best
