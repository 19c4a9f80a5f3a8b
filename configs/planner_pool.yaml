# configs/planner.yaml (the shipped policy's setting: speed gate, range sensor, 16 DAgger rounds)
# plus a pool of 300 generated random polygons (beyond the paper): the planner expert on the
# paper's ten training pairs and on random:1000-1300 (seeds disjoint from the train and held-out
# sets), 6 agents on seeds 1000-1099, 8 on 1100-1199, 9 on 1200-1299. Each spec gets an equal
# share of the trajectories (85 expert and 21 DAgger trajectories each); the ten pairs are listed
# twice and the 6-agent pairs twice more (as in configs/fast.yaml: n = 6's time binds), so the
# pool is 9/33 of the data. The aim is a policy that learns how to fill a domain rather than the
# ten pairs' target layouts. python train.py --config configs/planner_pool.yaml (1162 s on the
# 2-core CPU): 51.6% / 9.94 s, 100.0% / 8.96, 55.4% / 14.38, 93.7% / 14.80, 99.0% / 12.38 at
# n = 5..9 on the training domains, 75.5% / 99.5% / 96.5% at 7 / 8 / 9 agents on the held-out
# polygons. It meets the trained-count bar for seed 0 only of the three seeds tried: seeds 1
# and 2 are 0.84x and 0.85x the controller's time at n = 6.
seed: 0
env:
  max_agents: 9
  obs_rays: 16  # range sensor: distance to the boundary along 16 directions
network:
  residual: true
  residual_scale: 4.0
  use_ld: true  # l_d = sqrt(area / n) tells the actor about the domain's size and n
  residual_gate: 2.0  # m/s
  residual_gate_on_action: false
planner:
  gain: 4.0
  alpha: 0.5
  blend: 0.5
bc:
  expert: planner
  trajectories: 2805
  envs: ["square:9", "pentagon:9", "train_random104:9", "heptagon:8", "square:8", "pentagon:8",
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6",
         "square:9", "pentagon:9", "train_random104:9", "heptagon:8", "square:8", "pentagon:8",
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6",
         "pentagon:6", "hexagon:6", "pentagon:6", "hexagon:6",
         "random:1000-1034:6", "random:1034-1067:6", "random:1067-1100:6",
         "random:1100-1134:8", "random:1134-1167:8", "random:1167-1200:8",
         "random:1200-1234:9", "random:1234-1267:9", "random:1267-1300:9"]
  steps: 4000
  batch_size: 256
  actor_lr: 1.0e-3
  critic: false  # no PPO follows, so the critic is not pre-trained
  dagger_rounds: 16
  dagger_trajectories: 693
  dagger_steps: 2000
ppo:
  iterations: 0
eval:
  episodes: 200
  agents: [5, 6, 7, 8, 9]
