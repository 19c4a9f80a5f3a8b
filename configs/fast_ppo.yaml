# A residual PPO setting (policies/fast_ppo.msgpack): minutes, not
# hours, on a 2-core CPU. Differences from paper.yaml, all documented options beyond the paper:
#  - network.residual: the actor's mean is the classical controller's action plus a learned,
#    bounded correction, so training starts from the controller rather than from an imitation
#    of it (BC still runs; with a residual actor it only fits the critic in earnest);
#  - network.residual_gate: the correction fades out where the controller and the agent are at
#    rest, so the controller's equilibria are kept (without it the learned correction leaves a
#    small steady offset that costs the held-out 7-agent polygon its subcover);
#  - network.use_ld / critic_time: l_d (which the controller knows) for both networks, t/T for
#    the critic (the horizon is fixed at 30 s with no bootstrap);
#  - smaller networks, BC on the training domains, GAE, per-time-step advantage normalisation,
#    subsampled PPO epochs.
seed: 0
env:
  max_agents: 9
  reward: paper
network:
  lstm_hidden: 32
  lstm_embed: 32
  actor_hidden: [64, 64]
  use_ld: true
  residual: true
  residual_scale: 2.0
  residual_gate: 0.5
  critic_time: true
  init_log_std: -1.6
bc:
  trajectories: 1200
  envs: ["square:9", "pentagon:9", "train_random104:9", "heptagon:8", "square:8", "pentagon:8",
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6"]
  steps: 1500
  batch_size: 128
ppo:
  iterations: 60
  episodes_per_env: 4
  actor_lr: 1.0e-4
  critic_lr: 1.0e-3
  epochs: 2
  minibatches: 2
  subsample: 0.25
  ent_coef: 0.0
  advantage: gae
  reward_scale: 0.01
  advantage_norm: timestep
checkpoint_every: 10
eval:
  episodes: 200
  agents: [5, 6, 7, 8, 9]
