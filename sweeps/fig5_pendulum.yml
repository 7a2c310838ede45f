# The paper's Fig. 5 grid (T and hidden size) on Pendulum-v1, software pipeline, the zoo's TD3 budget
# (20k steps), 3 seeds.  Hidden size h: actor h x h, critic one hidden layer deeper (h x h x h), as the
# paper configures its Fig. 5 critics.
#   python -m sb3_photonic_snn.sweep --config sweeps/fig5_pendulum.yml
env: Pendulum-v1
pipeline: software
n_timesteps: 20000
seeds: [0, 1, 2]
grid:
  policy_kwargs.time_steps: [1, 2, 4]
  policy_kwargs.net_arch:
    "16": {pi: [16, 16], qf: [16, 16, 16]}
    "32": {pi: [32, 32], qf: [32, 32, 32]}
    "64": {pi: [64, 64], qf: [64, 64, 64]}
    "128": {pi: [128, 128], qf: [128, 128, 128]}
names: {policy_kwargs.time_steps: T, policy_kwargs.net_arch: hidden}
threshold: -200
window: 10
eval_freq: 2000
eval_episodes: 5
