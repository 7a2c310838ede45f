batch_size: 256
buffer_size: 1000000
gamma: 0.99
gradient_steps: 1
hardware:
  calibration:
    init: model
    iterations: 500
    offsets: characterize
  chip_seed: 0
  digital: true
  finetune_steps: 100000
  hardware_aware: true
  layer_stagger: 25000
  layers: all
  live_reads: 4
  mapping: best
  mode: static
  preset: typical
  read_noise: false
  tile_size: 16
  topology: paper
learning_rate: 0.001
learning_starts: 10000
n_timesteps: 1000000.0
noise_std: 0.1
noise_type: normal
policy: SpikingMlpPolicy
policy_kwargs:
  critic_obs_norm: true
  encoding: population
  net_arch:
    pi:
    - 64
    - 64
    qf:
    - 256
    - 256
  obs_norm: true
  time_steps: 4
train_freq: 1
