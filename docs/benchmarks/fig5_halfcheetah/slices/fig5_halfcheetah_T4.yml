# A slice of sweeps/fig5_halfcheetah.yml (same settings, a narrower grid or other seeds), run
# because the session-7 sweep's Ray store was lost with its machine; see docs/benchmarks/sweeps.md.
#   python -m sb3_photonic_snn.sweep --config docs/benchmarks/fig5_halfcheetah/slices/fig5_halfcheetah_T4.yml
name: fig5_halfcheetah_T4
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
