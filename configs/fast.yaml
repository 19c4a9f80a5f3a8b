# Fast setting: the bar of the trainer issue (success >= the controller's and >= 90%, mean
# convergence time <= 0.8x the controller's at 6, 8 and 9 agents) within 30 minutes on a 2-core
# CPU. Behaviour cloning from the planner expert plus DAgger (configs/planner.yaml, the shipped
# policy's setting) with two changes: the 6-agent pairs get twice the share of the expert and
# DAgger trajectories (every DAgger round evaluated with bench/time_to_bar.py: n = 6's time is
# the last part of the bar to be met), and 18 DAgger rounds. No PPO (configs/mappo.yaml is the
# paper's BC -> MAPPO pipeline). Both seeds tried meet the bar after 18 DAgger rounds
# (docs/results.md, "Time to the bar").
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
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6",
         "pentagon:6", "hexagon:6"]  # the 6-agent pairs twice: n = 6's time is what binds
  steps: 4000
  batch_size: 256
  actor_lr: 1.0e-3
  critic: false  # no PPO follows, so the critic is not pre-trained
  dagger_rounds: 18
  dagger_trajectories: 256
  dagger_steps: 2000
ppo:
  iterations: 0
eval:
  episodes: 200
  agents: [5, 6, 7, 8, 9]
