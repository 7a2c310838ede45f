# Fig. 5(b) with L2 on the chip (issue 29), placement 2: (h/16)^2 tiles of `typical` 16x16 paper chips
# (chip seeds 0, 1, ...; h = 16 is one tile, the chip of placement 1, so it is not run again here).
# HalfCheetah-v4, T = 4, hidden h (actor h x h, critic h x h x h), the hybrid pipeline at the software
# sweep's budget: 100k steps, of which the last 20k fine-tune with L2 on the chip (static), mapped with
# the characterized model start (no hardware-aware training, as on tiles).  Seeds 0 and 1.
#   python -m sb3_photonic_snn.sweep --config sweeps/fig5b_chip_tiles.yml --cpus 1
# Per-trial figures (software reward before mapping, chip reward, hw vs twin, cosine): each run's
# summary.json; the table: python benchmarks/fig5b_chip.py
env: HalfCheetah-v4
pipeline: hybrid
n_timesteps: 100000
seeds: [0, 1]
params:
  - "policy_kwargs.time_steps:4"
  - "hardware.finetune_steps:20000"
  - "hardware.hardware_aware:false"
  - "hardware.read_noise:false"
  - "hardware.tile_size:16"
  - "hardware.calibration:dict(init='model', offsets='characterize', iterations=500)"
grid:
  policy_kwargs.net_arch:
    "32": {pi: [32, 32], qf: [32, 32, 32]}
    "64": {pi: [64, 64], qf: [64, 64, 64]}
    "128": {pi: [128, 128], qf: [128, 128, 128]}
names: {policy_kwargs.net_arch: hidden}
threshold: 3000
window: 10
eval_freq: 10000
eval_episodes: 5
