# a 2-trial grid with a tiny budget (what tests/test_sweep.py runs)
env: Pendulum-v1
n_timesteps: 400
seeds: [0]
grid:
  policy_kwargs.time_steps: [1, 2]
params: ["learning_starts:100", "policy_kwargs.net_arch:dict(pi=[8, 8], qf=[16, 16])"]
names: {policy_kwargs.time_steps: T}
threshold: -1500
window: 1
eval_freq: 200
eval_episodes: 1
