# configs/planner.yaml plus a pool of 300 generated random polygons (beyond the paper): the
# planner expert on the paper's ten training pairs and on random:1000-1300 (seeds disjoint from
# the train and held-out sets), 6 agents on seeds 1000-1099, 8 on 1100-1199, 9 on 1200-1299.
# Each spec gets an equal share of the trajectories, so the pool is 9/19 of the data. The aim is
# a policy that learns how to fill a domain rather than the ten pairs' target layouts: held-out
# domains and the zero-shot agent counts. python train.py --config configs/planner_pool.yaml
seed: 0
env:
  max_agents: 9
network:
  residual: true
  residual_scale: 4.0
  use_ld: true
planner:
  gain: 4.0
  alpha: 0.5
  blend: 0.5
bc:
  expert: planner
  trajectories: 2052
  envs: ["square:9", "pentagon:9", "train_random104:9", "heptagon:8", "square:8", "pentagon:8",
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6",
         "random:1000-1034:6", "random:1034-1067:6", "random:1067-1100:6",
         "random:1100-1134:8", "random:1134-1167:8", "random:1167-1200:8",
         "random:1200-1234:9", "random:1234-1267:9", "random:1267-1300:9"]
  steps: 4000
  batch_size: 256
  actor_lr: 1.0e-3
  critic: false
  dagger_rounds: 6
  dagger_trajectories: 380
  dagger_steps: 2000
ppo:
  iterations: 0
eval:
  episodes: 200
  agents: [5, 6, 7, 8, 9]
