seed: 0
env:
  max_agents: 9
  dt: 0.1
  max_steps: 300
  v_max: 2.0
  a_max: 2.0
  reward: paper
  outside_penalty: 20.0
  inside_scale: 0.5
  obs_direction: paper
  init_gap: 5.0
  init_span: 4.0
  init_jitter: 0.1
controller:
  c: 2.0
  a_h: 8.0
  a_i: 8.0
  noise: 0.0
  obs_direction: paper
network:
  lstm_hidden: 32
  lstm_embed: 32
  actor_hidden:
  - 64
  - 64
  critic_model: 32
  critic_key: 64
  critic_ff: 128
  critic_head: 128
  input_scale: 0.2
  init_log_std: -1.6
  min_log_std: -4.6
  max_log_std: -0.69
  a_max: 2.0
  use_ld: true
  residual: true
  critic_time: true
  residual_scale: 2.0
  residual_gate: 0.5
bc:
  enabled: true
  trajectories: 1200
  envs:
  - square:9
  - pentagon:9
  - train_random104:9
  - heptagon:8
  - square:8
  - pentagon:8
  - train_random107:8
  - train_random108:8
  - pentagon:6
  - hexagon:6
  steps: 1500
  batch_size: 128
  actor_lr: 0.001
  critic_lr: 0.001
  critic: true
ppo:
  iterations: 60
  envs:
  - square:9
  - pentagon:9
  - train_random104:9
  - square:9
  - heptagon:8
  - square:8
  - pentagon:8
  - train_random107:8
  - train_random108:8
  - pentagon:6
  - hexagon:6
  - hexagon:6
  episodes_per_env: 4
  actor_lr: 0.0001
  critic_lr: 0.001
  clip_eps: 0.2
  gamma: 0.99
  epochs: 2
  minibatches: 2
  subsample: 0.25
  ent_coef: 0.0
  actor_grad_clip: 200.0
  critic_grad_clip: 500.0
  advantage: gae
  gae_lambda: 0.95
  normalize_advantage: true
  per_timestep_advantage: true
  reward_scale: 0.01
  reward_log_scale: 0.0
  anneal_lr: false
eval:
  episodes: 200
  agents:
  - 5
  - 6
  - 7
  - 8
  - 9
  domains: train
checkpoint_every: 10
log_every: 1
