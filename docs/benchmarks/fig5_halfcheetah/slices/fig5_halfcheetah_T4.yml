name: fig5_halfcheetah_T4
# The paper's Fig. 5 grid (T and hidden size) on HalfCheetah-v4 at a budget that fits a 2-core machine:
# 100k steps (the paper trains 1M), 2 seeds, software pipeline.  Hidden size h: actor h x h, critic
# h x h x h (one layer deeper, as in the paper).  The rest is the HalfCheetah-v4 entry of
# hyperparams/photonic_snn_td3.yml (learning_starts 10000, normal noise 0.1, the zoo's TD3 settings).
#   python -m sb3_photonic_snn.sweep --config sweeps/fig5_halfcheetah.yml
env: HalfCheetah-v4
pipeline: software
n_timesteps: 100000
seeds: [0]
grid:
  policy_kwargs.time_steps: [4]
  policy_kwargs.net_arch:
    "16": {pi: [16, 16], qf: [16, 16, 16]}
    "32": {pi: [32, 32], qf: [32, 32, 32]}
    "64": {pi: [64, 64], qf: [64, 64, 64]}
names: {policy_kwargs.time_steps: T, policy_kwargs.net_arch: hidden}
threshold: 3000
window: 10
eval_freq: 10000
eval_episodes: 5
