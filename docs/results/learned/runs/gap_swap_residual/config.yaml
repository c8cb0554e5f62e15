name: gap_swap_residual
scenario: gap_swap
overrides:
  reward_mode: log_progress
  effort_weight: 0.05
  log_progress_c: 0.0001
  c_att: 4.0
baseline: avoidance
algo: ppo
timesteps: 30000000
max_minutes: 30
num_envs: 32
seed: 1000000
torch_threads: 1
env_threads: 1
residual: avoidance
residual_scale: 0.5
safety_filter: true
checkpoint_every: 2000000
eval_seeds: 20
vec_normalize:
  norm_obs: true
  norm_reward: true
  clip_obs: 10.0
  clip_reward: 10.0
ppo:
  n_steps: 128
  batch_size: 4096
  n_epochs: 5
  learning_rate: linear:3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  target_kl: null
policy:
  net_arch:
  - 64
  - 64
  activation: tanh
  log_std_init: -1.0
