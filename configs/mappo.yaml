# The paper's pipeline (Algorithm 1) made to learn on a 2-core CPU: BC from the classical
# controller on the 6-, 8- and 9-agent training environments, then MAPPO on the paper's 12
# training environments. No planner, no layout input. Changes from configs/paper.yaml (each is
# a documented option; docs/results.md, "MAPPO", measures them one at a time):
#  - network.residual: the actor's mean is the controller's action plus a learned correction
#    residual_scale * tanh(.), faded out at rest (residual_gate, m/s), so PPO starts from the
#    controller instead of from an imitation of it that reaches half its success;
#  - ppo.objective: time: -1 per step with Phi >= 0.15, shared by the agents (the convergence
#    time itself), with gamma 0.995. Under the paper's reward the outside penalty M is ~99.6% of
#    all reward and the phase that decides success gets no signal (env.reward is then unused);
#  - network.init_log_std: std 0.5 (the released clamp), no entropy bonus;
#  - ppo.advantage_norm: env (per environment, as the released code);
#  - network.use_ld / critic_time: the critic sees l_d and t / T (fixed 30 s horizon);
#  - BC on the training environments, not the square alone; 16 Adam steps per iteration on a
#    random quarter of the samples.
seed: 0
env:
  max_agents: 9
  reward: released
network:
  use_ld: true
  critic_time: true
  init_log_std: -0.69
  residual: true
  residual_scale: 2.0
  residual_gate: 0.5
bc:
  trajectories: 1200
  envs: ["square:9", "pentagon:9", "train_random104:9", "heptagon:8", "square:8", "pentagon:8",
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6"]
  steps: 1500
  batch_size: 256
ppo:
  iterations: 300
  episodes_per_env: 4
  actor_lr: 5.0e-4
  critic_lr: 5.0e-4
  gamma: 0.995
  epochs: 4
  minibatches: 4
  subsample: 0.25
  ent_coef: 0.0
  advantage: mc
  advantage_norm: env
  objective: time
  reward_scale: 1.0
  eval_every: 5
checkpoint_every: 10
eval:
  episodes: 1000
  agents: [5, 6, 7, 8, 9]
