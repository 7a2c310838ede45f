algo: photonic_snn_td3
command_line:
- --env
- Walker2d-v4
- --seed
- '0'
- -n
- '300000'
- --num-threads
- '1'
- --save-freq
- '100000'
- --save-replay-buffer
- -f
- logs/abl_w_actornorm_pop
- --verbose
- '0'
- -params
- policy_kwargs:dict(time_steps=4, obs_norm=True, encoding='population', net_arch=dict(pi=[64,
  64], qf=[256, 256]))
conf_file: null
device: auto
env: Walker2d-v4
env_kwargs: null
eval_env_kwargs: null
eval_episodes: 5
eval_freq: 25000
gym_packages: []
hyperparams:
- policy_kwargs:dict(time_steps=4, obs_norm=True, encoding='population', net_arch=dict(pi=[64,
  64], qf=[256, 256]))
log_folder: logs/abl_w_actornorm_pop
log_interval: -1
max_total_trials: null
n_eval_envs: 1
n_evaluations: null
n_jobs: 1
n_startup_trials: 10
n_timesteps: 300000
n_trials: 500
no_optim_plots: false
num_threads: 1
optimization_log_path: null
optimize_hyperparameters: false
pipeline: software
preset: null
progress: false
pruner: median
sampler: tpe
save_freq: 100000
save_replay_buffer: true
seed: 0
storage: null
study_name: null
tensorboard_log: ''
track: false
trained_agent: ''
trial_id: null
truncate_last_trajectory: true
uuid: false
vec_env: dummy
verbose: 0
wandb_entity: null
wandb_group: null
wandb_project_name: sb3
wandb_tags: []
