# Behaviour cloning of an actor that reads its layout target (beyond the paper).
# Each episode is planned once from its start line by jaxcover.layout (a centroidal Voronoi
# layout of the polygon descended on Phi, with restarts; no per-pair table, defined at every n
# and on every polygon), and every agent reads its offset to its own target beside s^i
# (network.obs_plan). The expert tracks that target where the layout is below Phi = 0.15 and is
# the planner expert elsewhere; the actor is not residual, so it produces every action itself,
# on every episode (unlike eval.py --layout switch, where the tracking law acts).
# Trained on the shipped policy's pairs (6, 8, 9 agents): 5 and 7 are zero-shot.
# python train.py --config configs/plan_obs.yaml
seed: 0
env:
  max_agents: 9
  obs_rays: 16  # range sensor: distance to the boundary along 16 directions
network:
  obs_plan: true  # the actor reads its offset to its target in the episode's Lloyd layout
  residual: false  # the actor's own action, a_max tanh(.): no controller underneath
  # minus the MLP at rest on the target: zero action there (without it, seed 0 and 1 rested
  # 1.6-7 cm off near-threshold targets on unseen polygons: 73.0% and 63.5% at n = 8)
  plan_anchor: true
  use_ld: true
planner:
  gain: 4.0
  alpha: 0.5
  blend: 0.5
bc:
  expert: planner
  trajectories: 1020
  envs: ["square:9", "pentagon:9", "train_random104:9", "heptagon:8", "square:8", "pentagon:8",
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6"]
  steps: 4000
  batch_size: 256
  actor_lr: 1.0e-3
  critic: false  # no PPO follows, so the critic is not pre-trained
  dagger_rounds: 16
  dagger_trajectories: 256
  dagger_steps: 2000
ppo:
  iterations: 0
eval:
  episodes: 200
  agents: [5, 6, 7, 8, 9]
