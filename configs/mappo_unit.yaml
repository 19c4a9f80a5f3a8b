# configs/mappo.yaml on the paper's own controller (unit gains, c = 0.5), with the residual
# learned in the controller's frame (network.residual_frame) and the convergence-time objective
# shaped by log Phi (ppo.phi_shaping) with GAE. BC from that controller, then MAPPO on the
# paper's 12 training environments; no planner, no layout input. Changes from mappo.yaml:
#  - controller: the paper's unit-gain law, the BC expert and the residual's base;
#  - network.residual_frame: controller. In world axes the largest, noisiest component of the
#    policy gradient is the output bias, a drift of the whole team in one direction; in the
#    controller's frame a constant output is a gain on the controller's force;
#  - std fixed at 0.15 (min = max log-std): at 0.5 the unit-gain controller's noisy rollouts
#    never succeed, and the time objective is then -300 in every episode (no signal);
#  - ppo.advantage: gae with ppo.phi_shaping: 17 (about the steps per e-fold of Phi), actor lr
#    1e-3, 3 critic-only iterations first;
#  - ppo.fail_penalty: 150: an episode that ends at Phi >= 0.15 costs 150 steps more. Discounted
#    at 0.995, a failure otherwise costs about as much as 5 s of a success, and PPO trades
#    success for time (without it: 8 agents 56.2% -> 45.1%);
#  - ppo.episodes_per_env: 8 (96 episodes per iteration): with 4, 250 iterations lost 6 points
#    of success at 8 agents; with 8, 200 iterations gain 5.6 (docs/results.md).
# python train.py --config configs/mappo_unit.yaml
seed: 0
env:
  max_agents: 9
  reward: released
controller:
  c: 0.5
  a_h: 1.0
  a_i: 1.0
network:
  use_ld: true
  critic_time: true
  init_log_std: -1.9
  min_log_std: -1.9
  max_log_std: -1.9
  residual: true
  residual_scale: 2.0
  residual_gate: 0.5
  residual_frame: controller
bc:
  trajectories: 400
  envs: ["square:9", "pentagon:9", "train_random104:9", "heptagon:8", "square:8", "pentagon:8",
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6"]
  steps: 500
  batch_size: 256
ppo:
  iterations: 200
  episodes_per_env: 8
  actor_lr: 1.0e-3
  critic_lr: 5.0e-4
  gamma: 0.995
  epochs: 4
  minibatches: 4
  subsample: 0.25
  ent_coef: 0.0
  advantage: gae
  advantage_norm: env
  objective: time
  phi_shaping: 17.0
  fail_penalty: 150.0
  actor_warmup: 3
  reward_scale: 1.0
  eval_every: 10
checkpoint_every: 10
eval:
  episodes: 1000
  agents: [5, 6, 7, 8, 9]
