# Fast setting: reaches the paper's bar on a 2-core CPU in minutes rather than hours.
# Differences from paper.yaml: BC on the training domains (not only the square), fewer BC
# trajectories, smaller networks, subsampled PPO epochs, l_d given to the networks.
seed: 0
env:
  max_agents: 9
  reward: paper
network:
  lstm_hidden: 32
  lstm_embed: 32
  actor_hidden: [64, 64]
  use_ld: true
bc:
  trajectories: 1200
  envs: ["square:9", "train_random101:9", "train_random102:9", "train_random108:9",
         "heptagon:8", "train_random103:8", "train_random106:8", "train_random105:8",
         "pentagon:6", "hexagon:6", "train_random104:6", "train_random107:6"]
  steps: 3000
  batch_size: 128
ppo:
  iterations: 120
  episodes_per_env: 4
  actor_lr: 3.0e-4
  critic_lr: 1.0e-3
  epochs: 2
  minibatches: 2
  subsample: 0.25
  ent_coef: 0.0
  advantage: mc
checkpoint_every: 10
