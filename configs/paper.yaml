# The paper's setting (Sec. V): BC pre-training on 10,000 controller trajectories over 6, 8 and
# 9 agents in the square, then MAPPO on 12 environments across 6, 8 and 9 agents, each with its
# own domain, 4 episodes per environment per iteration, ~500 iterations.
seed: 0
env:
  max_agents: 9
  reward: paper
bc:
  trajectories: 10000
  envs: ["square:6", "square:8", "square:9"]
  steps: 20000
  batch_size: 512
ppo:
  iterations: 500
  episodes_per_env: 4
  actor_lr: 1.0e-4
  critic_lr: 5.0e-4
  clip_eps: 0.2
  gamma: 0.99
  epochs: 4
  minibatches: 4
  ent_coef: 0.01
  advantage: mc
checkpoint_every: 25
