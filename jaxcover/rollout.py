"""Batched episode rollouts (one ``lax.scan`` over time, vmapped over episodes).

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
    return env.reset(jax.random.split(key)[0], params)[0]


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


def batched_rollout(
    env, policy, key, params: EnvParams, record_positions=False, start: EnvState | None = None
):
    """Rollouts for a batch of params (leading axis = episodes), one key each.

    ``start``, if given, is a batch of start states with the same leading axis.
    """
    n = jax.tree.leaves(params)[0].shape[0]
    keys = jax.random.split(key, n)
    # start=None is an empty pytree, so one vmap serves both cases
    return jax.vmap(lambda k, p, s: rollout(env, policy, k, p, record_positions, s))(
        keys, params, start
    )
