# The config of policies/shipped.msgpack: configs/plan_obs.yaml, seed 0.
# python train.py --config configs/plan_obs.yaml reproduces it.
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
  obs_rays: 16
  obs_ray_range: 20.0
controller:
  c: 2.0
  a_h: 8.0
  a_i: 8.0
  noise: 0.0
  obs_direction: paper
planner:
  gain: 4.0
  alpha: 0.5
  blend: 0.5
  sweeps: 3
  seed: 0
network:
  lstm_hidden: 32
  lstm_embed: 32
  actor_hidden:
  - 128
  - 128
  critic_model: 32
  critic_key: 64
  critic_ff: 128
  critic_head: 128
  input_scale: 0.2
  init_log_std: -1.2
  min_log_std: -4.6
  max_log_std: -0.69
  a_max: 2.0
  use_ld: true
  actor_encoder: lstm
  lstm_nearest: 0
  ld_units: false
  residual: false
  critic_time: false
  residual_scale: 1.0
  residual_gate: 0.0
  residual_gate_phi: 0.0
  residual_gate_on_action: true
  residual_settle: 1.0
  residual_settle_ratio: 4.0
  obs_plan: true
  plan_anchor: true
bc:
  enabled: true
  trajectories: 1020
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
  steps: 4000
  batch_size: 256
  actor_lr: 0.001
  critic_lr: 0.001
  critic: false
  dagger_rounds: 16
  dagger_trajectories: 256
  dagger_steps: 2000
  expert: planner
  expert_avoid: 0.0
ppo:
  iterations: 0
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
  critic_lr: 0.0005
  clip_eps: 0.2
  gamma: 0.99
  epochs: 4
  minibatches: 4
  subsample: 1.0
  ent_coef: 0.01
  actor_grad_clip: 200.0
  critic_grad_clip: 500.0
  advantage: mc
  gae_lambda: 0.95
  normalize_advantage: true
  per_timestep_advantage: false
  reward_scale: 0.01
  reward_log_scale: 0.0
  objective: potential
  anneal_lr: false
  actor_warmup: 0
eval:
  episodes: 200
  agents:
  - 5
  - 6
  - 7
  - 8
  - 9
  domains: train
checkpoint_every: 25
log_every: 1
init_from: null
init_from_strict: true
