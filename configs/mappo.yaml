# The paper's pipeline (Algorithm 1) made to learn on a 2-core CPU: BC from the paper's classical
# controller (eqn:fi, unit gains, c = 0.5) on the 6-, 8- and 9-agent training environments, then
# MAPPO on the paper's 12 training environments. No planner, no layout input.
# python train.py --config configs/mappo.yaml   (~33 min; policies/mappo.msgpack, mappo_bc.msgpack)
# Changes from configs/paper.yaml (docs/results.md, "MAPPO", measures them one at a time):
#  - network.residual: the actor's mean is the controller's action plus a learned correction
#    residual_scale * tanh(.), faded out at rest (residual_gate, m/s): PPO starts from the
#    controller, not from an imitation of it that reaches half its success;
#  - network.residual_frame: controller. In world axes the largest, noisiest component of the
#    policy gradient is the output bias, a drift of the whole team in one direction; in the
#    controller's frame a constant output pushes along (or across) the controller's force;
#  - network.learn_gains + ppo.gain_noise: the base is eqn:fi with learned gains on its three
#    terms (boundary, interaction, damping). Each episode draws its log-gains once around the
#    learned ones (std 0.3) and they learn from an episodic clipped surrogate on the episode's
#    return. Per-step action noise alone moved them by less than 7% in 40 iterations;
#  - ppo.objective: time: -1 per step with Phi >= 0.15, shared by the agents, gamma 0.995, shaped
#    by log Phi (ppo.phi_shaping: 17, about the steps per e-fold of Phi) with GAE. Under the
#    paper's reward the outside penalty M is ~99.6% of all reward and the phase that decides
#    success gets no signal;
#  - ppo.fail_penalty: 150: an episode that ends at Phi >= 0.15 costs 150 steps more (without
#    it PPO trades success for time: 8 agents 56.2% -> 45.1%);
#  - std fixed at 0.3 (min = max log-std), no entropy bonus: with the learned gains it lets the
#    residual add success at 9 agents and time at 6 and 8 (at 0.15 the residual adds nothing);
#  - ppo.advantage_norm: env (per environment, as the released code); network.use_ld /
#    critic_time: the critic sees l_d and t / T (fixed 30 s horizon);
#  - BC on the training environments, not the square alone; 96 episodes per iteration, 16 Adam
#    steps per iteration on a random quarter of the samples, actor lr 1e-3, 3 critic-only
#    iterations first.
seed: 0
env:
  max_agents: 9
  reward: released
controller:
  c: 0.5
  a_h: 1.0
  a_i: 1.0
network:
  use_ld: true
  critic_time: true
  init_log_std: -1.2
  min_log_std: -1.2
  max_log_std: -1.2
  residual: true
  residual_scale: 2.0
  residual_gate: 0.5
  residual_frame: controller
  learn_gains: true
bc:
  trajectories: 400
  envs: ["square:9", "pentagon:9", "train_random104:9", "heptagon:8", "square:8", "pentagon:8",
         "train_random107:8", "train_random108:8", "pentagon:6", "hexagon:6"]
  steps: 500
  batch_size: 256
ppo:
  iterations: 200
  episodes_per_env: 8
  actor_lr: 1.0e-3
  critic_lr: 5.0e-4
  gamma: 0.995
  epochs: 4
  minibatches: 4
  subsample: 0.25
  ent_coef: 0.0
  advantage: gae
  advantage_norm: env
  objective: time
  phi_shaping: 17.0
  fail_penalty: 150.0
  gain_noise: 0.3
  actor_warmup: 3
  reward_scale: 1.0
  eval_every: 10
checkpoint_every: 10
eval:
  episodes: 1000
  agents: [5, 6, 7, 8, 9]
