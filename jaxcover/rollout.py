"""Episode rollouts (one ``lax.scan`` over time): one episode (:func:`rollout`) or a batch
(:func:`rollout_batch`, :func:`batched_rollout`: the environment stepped in the batch-minor
layout, ``CoverageEnv.step_batch``, the policy vmapped over the episodes).

A policy is any function ``policy(key, obs, params) -> action (A, 2)``: the classical controller
(:mod:`jaxcover.controller`) and a trained actor (:mod:`jaxcover.networks`) share it. A policy
with an ``init_plan(state, params)`` method is called as ``policy(key, obs, params, plan)`` with
the plan it made from the episode's start state (:class:`jaxcover.layout.PlannedPolicy`).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
from flax import struct

from jaxcover import metrics
from jaxcover.batch_layout import from_env_action, from_env_state, to_env_obs, to_env_state
from jaxcover.env import CoverageEnv, EnvParams, EnvState

Policy = Callable  # (key, obs, params) -> action


@struct.dataclass
class Trajectory:
    phi: jax.Array  # (T+1,) Phi at t = 0, dt, ..., T dt
    reward: jax.Array  # (T, A)
    pos: jax.Array | None = None  # (T+1, A, 2) when recorded
    agent_mask: jax.Array | None = None
    final_state: EnvState | None = None  # the state after the last step
    motion: metrics.Motion | None = None  # with motion=True: separation, path, effort, outside


def start_state(env: CoverageEnv, key, params: EnvParams) -> EnvState:
    """The start state that :func:`rollout` with ``key`` runs from (``env.reset`` with the first
    half of ``key``): for planning or bounding episodes outside the rollout."""
    return env.start(jax.random.split(key)[0], params)


def rollout(
    env: CoverageEnv,
    policy: Policy,
    key,
    params: EnvParams,
    record_positions=False,
    start: EnvState | None = None,
    plan=None,
    motion=False,
):
    """Run one full episode of ``env.config.max_steps`` steps; returns a :class:`Trajectory`.

    ``start`` (e.g. from ``env.reset_to``) replaces the random start line of ``env.reset``; the
    policy's keys are the same either way. ``plan``, if given, is passed to the policy as made
    beforehand (e.g. by :func:`jaxcover.layout.plan_batch`) instead of its ``init_plan``.
    ``Trajectory.final_state`` is the state at the end. With ``motion`` the scan also sums
    :class:`jaxcover.metrics.Motion` (``Trajectory.motion``, per-episode means).
    """
    k_reset, k_run = jax.random.split(key)
    if start is None:
        state, obs = env.reset(k_reset, params)
    else:
        state, obs = start, env.observe(start, params)
    phi0 = env.potential(state, params)
    # a policy that plans once per episode (jaxcover.layout.PlannedPolicy) plans here
    init_plan = getattr(policy, "init_plan", None)
    if plan is None and init_plan is not None:
        plan = init_plan(state, params)
    act = policy if plan is None else partial(policy, plan=plan)

    mask, dt = state.agent_mask, env.config.dt

    def body(carry, k):
        state, obs, m = carry
        action = act(k, obs, params)
        new, obs, reward, _, info = env.step(state, action, params)
        if motion:
            m = metrics.motion_step(
                m, state.pos, state.vel, new.pos, new.vel, info["inside"], mask, dt
            )
        out = (info["phi"], reward, new.pos if record_positions else None)
        return (new, obs, m), out

    keys = jax.random.split(k_run, env.config.max_steps)
    m0 = metrics.motion_start(state.pos, mask) if motion else None
    (final, _, m), (phi, reward, pos) = jax.lax.scan(body, (state, obs, m0), keys)
    phi = jnp.concatenate([phi0[None], phi])
    if record_positions:
        pos = jnp.concatenate([state.pos[None], pos])
    if motion:
        m = metrics.motion_means(m, jnp.sum(mask), env.config.max_steps)
    return Trajectory(phi=phi, reward=reward, pos=pos, agent_mask=mask, final_state=final, motion=m)


def rollout_batch(
    env: CoverageEnv,
    policy: Policy,
    keys,
    params: EnvParams,
    record_positions=False,
    start: EnvState | None = None,
    plan=None,
    motion=False,
):
    """``jax.vmap(rollout)`` over episodes (leading axis of ``keys``, ``params`` and, if given,
    ``start`` and ``plan``), the same results to float32 rounding: the environment runs as one
    batch-minor step per time step (``CoverageEnv.step_batch``), the policy vmapped over the
    episodes on the library's observation (B, A, ...). Returns a :class:`Trajectory` with a
    leading episode axis; the keys are split as :func:`rollout` splits its key."""
    k_reset, k_run = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
    bparams = env.batch_params(params)
    if start is None:
        bstate, bobs = env.reset_batch(k_reset, params)
    else:
        bstate = from_env_state(start)
        bobs = env.observe_batch(bstate, bparams)
    phi0 = env.potential_batch(bstate, bparams)
    state0 = to_env_state(bstate)
    init_plan = getattr(policy, "init_plan", None)
    if plan is None and init_plan is not None:
        plan = jax.vmap(init_plan)(state0, params)
    if plan is None:
        act = jax.vmap(policy)
    else:
        planned = jax.vmap(lambda k, o, p, pl: policy(k, o, p, plan=pl))
        act = lambda k, o, p: planned(k, o, p, plan)

    t_max, dt = env.config.max_steps, env.config.dt
    mask = state0.agent_mask  # (B, A)
    step_motion = jax.vmap(metrics.motion_step, in_axes=(0,) * 7 + (None,))

    def body(carry, k):
        bstate, bobs, m = carry
        action = act(k, to_env_obs(bobs), params)  # (B, A, 2)
        new, bobs, reward, _, info = env.step_batch(bstate, from_env_action(action), bparams)
        pos = None
        if motion or record_positions:
            old, cur = to_env_state(bstate), to_env_state(new)
            pos = cur.pos if record_positions else None
        if motion:
            inside = jnp.moveaxis(info["inside"], 0, -1)
            m = step_motion(m, old.pos, old.vel, cur.pos, cur.vel, inside, mask, dt)
        return (new, bobs, m), (info["phi"], jnp.moveaxis(reward, 0, -1), pos)

    run_keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, t_max))(k_run), 0, 1)
    m0 = jax.vmap(metrics.motion_start)(state0.pos, mask) if motion else None
    (final, _, m), (phi, reward, pos) = jax.lax.scan(body, (bstate, bobs, m0), run_keys)
    phi = jnp.concatenate([phi0[:, None], phi.T], axis=1)
    if record_positions:
        pos = jnp.concatenate([state0.pos[:, None], jnp.swapaxes(pos, 0, 1)], axis=1)
    if motion:
        m = metrics.motion_means(m, jnp.sum(mask, axis=-1), t_max)
    return Trajectory(
        phi=phi,
        reward=jnp.swapaxes(reward, 0, 1),
        pos=pos,
        agent_mask=mask,
        final_state=to_env_state(final),
        motion=m,
    )


def batched_rollout(
    env, policy, key, params: EnvParams, record_positions=False, start: EnvState | None = None
):
    """Rollouts for a batch of params (leading axis = episodes), one key each, split from
    ``key`` (:func:`rollout_batch`).

    ``start``, if given, is a batch of start states with the same leading axis.
    """
    n = jax.tree.leaves(params)[0].shape[0]
    return rollout_batch(env, policy, jax.random.split(key, n), params, record_positions, start)
