# Smoke test: a few BC steps and PPO iterations; under 2 minutes on a 2-core CPU.
seed: 0
env:
  max_agents: 9
bc:
  trajectories: 64
  envs: ["square:6", "square:9"]
  steps: 200
  batch_size: 128
ppo:
  iterations: 4
  envs: ["square:9", "pentagon:6", "train_random107:8"]
  episodes_per_env: 1
  epochs: 2
  minibatches: 2
checkpoint_every: 2
eval:
  episodes: 20
  agents: [6, 9]
