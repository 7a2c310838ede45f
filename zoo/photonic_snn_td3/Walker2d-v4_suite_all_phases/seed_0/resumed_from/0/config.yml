batch_size: 256
buffer_size: 1000000
gamma: 0.99
gradient_steps: 1
hardware:
  chip_seed: 0
  finetune_steps: 100000
  mapping: best
  mode: static
  preset: typical
  read_noise: false
  topology: paper
learning_rate: 0.001
learning_starts: 10000
n_timesteps: 1000000.0
noise_std: 0.1
noise_type: normal
policy: SpikingMlpPolicy
policy_kwargs:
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
