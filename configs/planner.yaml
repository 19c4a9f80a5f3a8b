# Behaviour cloning from the planner expert (jaxcover.planner, beyond the paper), no PPO.
# The expert knows each training pair's minimum-Phi configuration, assigns agents to its points
# from their current positions and tracks them near-bang-bang, handing over to the classical
# controller within planner.blend of the target. The residual actor (controller + learned
# correction) imitates it from its own observation on the paper's training pairs (6, 8, 9
# agents), then 16 DAgger rounds on its own states: policies/residual.msgpack. The correction is
# gated by the agent's own speed only (tanh(|v| / 2 m/s)): at rest the actor is the controller,
# so it settles only at the controller's rest points. The actor also reads 16 boundary
# distances (env.obs_rays, a range sensor). docs/results.md, "The residual planner-cloned actor".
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
