"""Behaviour-cloning pre-training of actor and critic from the classical controller.

The expert data set D_E holds whole controller trajectories generated in JAX (vmapped
rollouts). Only states are stored (positions and velocities, plus each trajectory's task);
observations and expert actions are recomputed per minibatch, since the controller is a
deterministic function of the observation. That keeps 10,000 trajectories at ~0.5 GB.

Actor: L^BC = mean ||a_hat - mu_theta(o)||^2 (eqn:bc_loss, Algorithm 1 line 1).
Critic: MSE against the agents' individual Monte-Carlo returns (Sec. IV-E).

Optional DAgger (``bc.dagger_rounds``, beyond the paper): after the first fit, roll the actor
out (mean action) on a subset of the tasks, add the states it visits to the data set, labelled by
the expert like every other state, and fit again. Plain BC only sees the expert's states,
so small imitation errors compound into states it never saw (e.g. a steady offset near the
equilibrium); DAgger trains on the learner's own state distribution. The critic's targets for
those states are the learner's Monte-Carlo returns.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxcover import layout, losses, metrics
from jaxcover.batch_layout import from_env_action, from_env_state, to_env_obs, to_env_state
from jaxcover.controller import ControllerConfig, controller_action, make_controller_policy
from jaxcover.env import CoverageEnv, EnvParams, EnvState, own_width
from jaxcover.networks import Actor, Critic, NetworkConfig, base_action
from jaxcover.rollout import start_state


@struct.dataclass
class ExpertData:
    pos: jax.Array  # (N, T, A, 2) state before each step
    vel: jax.Array  # (N, T, A, 2)
    returns: jax.Array  # (N, T, A) individual discounted returns of scaled rewards
    task: EnvParams  # batched (N,)
    phi: jax.Array  # (N, T + 1) Phi at reset and after every step (the rollout's success)
    # each trajectory's layout plan (jaxcover.layout.Plan, batched (N,)) when the policy that
    # generated it plans (network.obs_plan); None otherwise
    plan: object = None


def discounted_returns(rewards, gamma):
    """G_t = r_t + gamma G_{t+1} along axis 0 (no bootstrap at the time limit)."""

    def body(g, r):
        g = r + gamma * g
        return g, g

    _, out = jax.lax.scan(body, jnp.zeros_like(rewards[0]), rewards, reverse=True)
    return out


def generate_data(
    env: CoverageEnv,
    policy,
    key,
    task: EnvParams,
    gamma: float,
    reward_scale: float,
    objective: str = "potential",
    plan_chunk: int = 16,
) -> ExpertData:
    """Roll ``policy(key, obs, params)`` out on every task in the batch (one trajectory each).

    A planned policy (``init_plan``, :mod:`jaxcover.layout`) plans each trajectory from its
    start state first (``plan_chunk`` episodes at a time under ``vmap``, so an episode waits
    only for its chunk's restarts) and is called as ``policy(key, obs, params, plan)``; the
    plans are kept in ``ExpertData.plan``.
    The return targets use the env's reward, or with ``objective="time"`` the time-above-
    threshold reward :func:`losses.time_reward` (``ppo.objective``)."""
    n = jax.tree.leaves(task)[0].shape[0]
    keys = jax.random.split(key, n)
    init_plan = getattr(policy, "init_plan", None)
    plans = None
    if init_plan is not None:
        starts = jax.vmap(lambda k, p: start_state(env, k, p))(keys, task)
        plans = jax.lax.map(lambda sp: init_plan(*sp), (starts, task), batch_size=plan_chunk)

    # one batch-minor env step per time step (CoverageEnv.step_batch), the policy vmapped
    k_reset, k_run = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
    bstate, bobs = env.reset_batch(k_reset, task)
    bparams = env.batch_params(task)
    phi0 = env.potential_batch(bstate, bparams)
    if plans is None:
        act = jax.vmap(policy)
    else:
        planned = jax.vmap(lambda k, o, p, pl: policy(k, o, p, plan=pl))
        act = lambda k, o, p: planned(k, o, p, plans)

    def body(carry, kk):
        bstate, bobs = carry
        state = to_env_state(bstate)
        a = act(kk, to_env_obs(bobs), task)
        bstate2, bobs2, r, _, info = env.step_batch(bstate, from_env_action(a), bparams)
        r = jnp.moveaxis(r, 0, -1)  # (B, A)
        if objective == "time":
            r = losses.time_reward(info["phi"], state.agent_mask)
        return (bstate2, bobs2), (state.pos, state.vel, r, info["phi"])

    ks = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, env.config.max_steps))(k_run), 0, 1)
    _, (pos, vel, rew, phi) = jax.lax.scan(body, (bstate, bobs), ks)  # (T, B, ...)
    ret = discounted_returns(losses.shape_reward(rew, reward_scale), gamma)
    pos, vel, ret = (jnp.swapaxes(x, 0, 1) for x in (pos, vel, ret))
    phi = jnp.concatenate([phi0[:, None], phi.T], axis=1)
    return ExpertData(pos=pos, vel=vel, returns=ret, task=task, phi=phi, plan=plans)


def generate_expert_data(
    env: CoverageEnv,
    ctrl: ControllerConfig,
    key,
    task: EnvParams,
    gamma: float,
    reward_scale: float,
    objective: str = "potential",
) -> ExpertData:
    """D_E: the classical controller rolled out on every task in the batch."""
    policy = make_controller_policy(ctrl)
    return generate_data(env, policy, key, task, gamma, reward_scale, objective)


def concat_data(a: ExpertData, b: ExpertData) -> ExpertData:
    return jax.tree.map(lambda x, y: jnp.concatenate([x, y]), a, b)


def spread_subset(task: EnvParams, k: int) -> EnvParams:
    """``k`` tasks spread evenly over the batch (which is ordered spec by spec)."""
    n = jax.tree.leaves(task)[0].shape[0]
    idx = (jnp.arange(min(k, n)) * n) // min(k, n)
    return jax.tree.map(lambda x: x[idx], task)


def sample_batch(
    env: CoverageEnv,
    ctrl: ControllerConfig,
    data: ExpertData,
    key,
    batch_size,
    expert=None,
    net: NetworkConfig | None = None,
):
    """A minibatch of states: observations, expert actions, the residual actor's base actions
    (:func:`jaxcover.networks.base_action` for ``net``; the controller's without it), return
    targets.

    ``expert(obs, params) -> action`` labels the states; None is the classical controller.
    Where ``data`` holds plans, ``expert`` is ``expert(obs, params, plan)`` and the returned observations carry
    :func:`jaxcover.layout.plan_features` after s^i (the actor's input; the base and the
    labels use the observation without them)."""
    n, t = data.pos.shape[:2]
    k1, k2 = jax.random.split(key)
    i = jax.random.randint(k1, (batch_size,), 0, n)
    j = jax.random.randint(k2, (batch_size,), 0, t)
    task = jax.tree.map(lambda x: x[i], data.task)
    pos, vel = data.pos[i, j], data.vel[i, j]
    mask = jax.vmap(env.agent_mask)(task)
    state = EnvState(pos=pos, vel=vel, t=jnp.zeros(batch_size, jnp.int32), agent_mask=mask)
    obs = to_env_obs(env.observe_batch(from_env_state(state), env.batch_params(task)))
    controller = jax.vmap(lambda o, pr: controller_action(o, pr, ctrl))
    plan = None if data.plan is None else jax.tree.map(lambda x: x[i], data.plan)
    if expert is None:
        label = controller(obs, task)
    elif plan is None:
        label = jax.vmap(expert)(obs, task)
    else:
        label = jax.vmap(expert)(obs, task, plan)
    if net is not None and net.residual:
        base = jax.vmap(lambda o, pr: base_action(net, ctrl, o, pr))(obs, task)
    else:  # the controller's: the label itself unless an expert labels the states
        base = label if expert is None else controller(obs, task)
    if plan is not None:
        extra = jax.vmap(layout.plan_features)(obs, plan)
        obs = obs.replace(own=jnp.concatenate([obs.own, extra], -1))
    return obs, label, base, data.returns[i, j], task.l_d, j / t


def make_bc_run(
    env, ctrl, net: NetworkConfig, actor_tx, critic_tx, batch_size, train_critic=True, expert=None
):
    """``run(actor_params, critic_params, data, key, steps)``: ``steps`` BC updates in a scan."""
    actor, critic = Actor(net), Critic(net)
    width = own_width(env.config)

    def run(pa, pc, data: ExpertData, key, steps):
        def step(carry, k):
            pa, pc, oa, oc = carry
            obs, label, base, ret, l_d, tfrac = sample_batch(
                env, ctrl, data, k, batch_size, expert, net
            )
            mask = obs.agent_mask

            def la(p):
                b = base if net.residual else None
                mean, _ = actor.apply(p, obs.own, obs.others, obs.others_mask, l_d[:, None], b)
                return losses.bc_loss(mean, label, mask)

            def lc(p):  # the critic reads s^i without the actor's plan features
                own = obs.own[..., :width]
                return losses.value_loss(critic.apply(p, own, mask, l_d, tfrac), ret, mask)

            loss_a, ga = jax.value_and_grad(la)(pa)
            ua, oa = actor_tx.update(ga, oa, pa)
            pa = optax.apply_updates(pa, ua)
            loss_c = jnp.zeros(())
            if train_critic:
                loss_c, gc = jax.value_and_grad(lc)(pc)
                uc, oc = critic_tx.update(gc, oc, pc)
                pc = optax.apply_updates(pc, uc)
            return (pa, pc, oa, oc), (loss_a, loss_c)

        carry = (pa, pc, actor_tx.init(pa), critic_tx.init(pc))
        (pa, pc, _, _), (loss_a, loss_c) = jax.lax.scan(step, carry, jax.random.split(key, steps))
        return pa, pc, loss_a, loss_c

    return run


def pretrain(
    env: CoverageEnv,
    ctrl: ControllerConfig,
    net: NetworkConfig,
    bc_cfg,
    task: EnvParams,
    key,
    actor_params,
    critic_params,
    gamma: float,
    reward_scale: float,
    objective: str = "potential",
    expert=None,
    log_fn=None,
    log_tag=None,
    layout_cfg: layout.LayoutConfig | None = None,
):
    """Generate D_E on ``task`` (one trajectory per entry) and fit actor and critic to it,
    then run ``bc_cfg.dagger_rounds`` DAgger rounds (module docstring).

    ``expert(obs, params) -> action`` is the demonstrator (e.g. :mod:`jaxcover.planner`);
    None is the classical controller, as in the paper. For an ``obs_plan`` actor every
    trajectory, the expert's and the learner's, is planned from its start line with
    ``layout_cfg`` (the config's ``layout`` section, required then) and the demonstrator is
    :class:`jaxcover.layout.PlannedPolicy` ``"switch"`` around ``expert``: the tracking law toward
    the target the actor reads where the layout is usable, ``expert`` elsewhere.
    Returns (actor_params, critic_params, actor_loss_curve, critic_loss_curve, learner) where
    ``learner`` holds, with DAgger, the success rate and mean convergence time of the actor's
    own rollouts (mean action, the round's tasks) after each fit: ``success_rate`` and
    ``convergence_time`` of shape (dagger_rounds + 1,), entry r after r rounds (0: plain BC;
    the last one costs one extra rollout, on the start lines the next round would use, so
    entry r is the same in runs of any length). ``log_fn(dict)`` (host callback) is called with
    them as each fit's rollout finishes (plus ``seed``: ``log_tag``, e.g. the run's seed index
    under vmap): progress from inside jit. ``learner["actor_params"]`` stacks the actor after
    each fit (leading axis dagger_rounds + 1, entry r after r rounds), so that every round can be
    evaluated afterwards (``train.py`` writes them as policy files; ``bench/time_to_bar.py``).
    Jit-able.
    """
    k_data, k_fit, k_dagger = jax.random.split(key, 3)
    if net.obs_plan:  # the demonstrator tracks the target the actor reads (mode "switch")
        if layout_cfg is None:
            raise ValueError("network.obs_plan: pretrain needs layout_cfg (the layout section)")
        inner = expert or (lambda o, p: controller_action(o, p, ctrl))
        demo = layout.PlannedPolicy("switch", layout_cfg, policy=lambda k, o, p: inner(o, p))
        expert = lambda o, p, plan: demo(None, o, p, plan)  # noqa: E731
    elif expert is None:
        demo = make_controller_policy(ctrl)
    else:
        demo = lambda k, o, p: expert(o, p)  # noqa: E731
    data = generate_data(env, demo, k_data, task, gamma, reward_scale, objective)
    run = make_bc_run(
        env,
        ctrl,
        net,
        optax.adam(bc_cfg.actor_lr),
        optax.adam(bc_cfg.critic_lr),
        bc_cfg.batch_size,
        bc_cfg.critic,
        expert,
    )
    pa, pc, loss_a, loss_c = run(actor_params, critic_params, data, k_fit, bc_cfg.steps)
    if not bc_cfg.dagger_rounds:
        return pa, pc, loss_a, loss_c, {}
    curves_a, curves_c, succ, ctime, snaps = [loss_a], [loss_c], [], [], [pa]
    dagger_task = spread_subset(task, bc_cfg.dagger_trajectories)

    def learner_rollout(pa, k):
        learner = layout.actor_policy(net, pa, ctrl_cfg=ctrl, layout_cfg=layout_cfg)
        new = generate_data(env, learner, k, dagger_task, gamma, reward_scale, objective)
        s, t = metrics.success_and_time(new.phi, env.config.dt)
        succ.append(jnp.mean(s.astype(jnp.float32)))
        ctime.append(jnp.nanmean(t))
        if log_fn is not None:
            m = {"round": len(succ) - 1, "success_rate": succ[-1], "convergence_time": ctime[-1]}
            if log_tag is not None:
                m["seed"] = log_tag
            jax.debug.callback(log_fn, m)
        return new

    for r in range(bc_cfg.dagger_rounds):  # static: each round adds states and fits again
        k_roll, k_fit_r = jax.random.split(jax.random.fold_in(k_dagger, r))
        data = concat_data(data, learner_rollout(pa, k_roll))
        pa, pc, loss_a, loss_c = run(pa, pc, data, k_fit_r, bc_cfg.dagger_steps)
        curves_a.append(loss_a)
        curves_c.append(loss_c)
        snaps.append(pa)
    # the final actor, on the start lines a next round would use
    learner_rollout(pa, jax.random.split(jax.random.fold_in(k_dagger, bc_cfg.dagger_rounds))[0])
    learner = {
        "success_rate": jnp.stack(succ),
        "convergence_time": jnp.stack(ctime),
        "actor_params": jax.tree.map(lambda *x: jnp.stack(x), *snaps),
    }
    return pa, pc, jnp.concatenate(curves_a), jnp.concatenate(curves_c), learner
