"""Batched episode rollouts (one ``lax.scan`` over time, vmapped over episodes).

A policy is any function ``policy(key, obs, params) -> action (A, 2)``: the classical controller
(:mod:`jaxcover.controller`) and a trained actor (:mod:`jaxcover.networks`) share it.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct

from jaxcover.env import CoverageEnv, EnvParams

Policy = Callable  # (key, obs, params) -> action


@struct.dataclass
class Trajectory:
    phi: jax.Array  # (T+1,) Phi at t = 0, dt, ..., T dt
    reward: jax.Array  # (T, A)
    pos: jax.Array | None = None  # (T+1, A, 2) when recorded
    agent_mask: jax.Array | None = None


def rollout(env: CoverageEnv, policy: Policy, key, params: EnvParams, record_positions=False):
    """Run one full episode; returns a :class:`Trajectory`."""
    k_reset, k_run = jax.random.split(key)
    state, obs = env.reset(k_reset, params)
    phi0 = env.potential(state, params)

    def body(carry, k):
        state, obs = carry
        action = policy(k, obs, params)
        state, obs, reward, _, info = env.step(state, action, params)
        out = (info["phi"], reward, state.pos if record_positions else None)
        return (state, obs), out

    keys = jax.random.split(k_run, env.config.max_steps)
    _, (phi, reward, pos) = jax.lax.scan(body, (state, obs), keys)
    phi = jnp.concatenate([phi0[None], phi])
    if record_positions:
        pos = jnp.concatenate([state.pos[None], pos])
    return Trajectory(phi=phi, reward=reward, pos=pos, agent_mask=state.agent_mask)


def batched_rollout(env, policy, key, params: EnvParams, record_positions=False):
    """Rollouts for a batch of params (leading axis = episodes), one key each."""
    n = jax.tree.leaves(params)[0].shape[0]
    keys = jax.random.split(key, n)
    return jax.vmap(lambda k, p: rollout(env, policy, k, p, record_positions))(keys, params)
