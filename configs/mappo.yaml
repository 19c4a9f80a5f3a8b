# The paper's BC -> MAPPO pipeline (Algorithm 1), made to learn on a 2-core CPU: BC from the
# classical controller on all 12 training environments, then MAPPO on the same environments
# (6, 8 and 9 agents). No planner, no layout input. Differences from configs/paper.yaml:
#  - env.reward: released (-20 outside, -0.5 Phi^i inside): with M = sup Phi the outside
#    penalty is ~99.6% of all reward and the settling phase gets no signal;
#  - ppo.advantage_norm: env (per environment, as the released code);
#  - network.init_log_std: std 0.5 (the released clamp), no entropy bonus;
#  - network.use_ld / critic_time: the critic sees l_d and t / T;
#  - BC on the training environments, not the square alone.
seed: 0
env:
  max_agents: 9
  reward: released
network:
  use_ld: true
  critic_time: true
  init_log_std: -0.69
bc:
  trajectories: 2400
  envs: ["square:9", "pentagon:9", "train_random104:9", "heptagon:8", "square:8", "pentagon:8",
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6"]
  steps: 4000
  batch_size: 256
ppo:
  iterations: 300
  episodes_per_env: 4
  actor_lr: 1.0e-4
  critic_lr: 5.0e-4
  epochs: 4
  minibatches: 4
  subsample: 0.25
  ent_coef: 0.0
  advantage: mc
  advantage_norm: env
  reward_scale: 0.05
  eval_every: 5
checkpoint_every: 10
eval:
  episodes: 1000
  agents: [5, 6, 7, 8, 9]
