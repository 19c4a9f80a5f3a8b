"""The coverage environment as pure functions (gymnax/Jumanji style).

``env = CoverageEnv(EnvConfig(...))`` holds only static settings; everything that differs
between parallel environments (domain, agent count, bounds) lives in :class:`EnvParams`, a pytree
that can be stacked and vmapped. ``env.reset(key, params) -> (state, obs)`` and
``env.step(state, action, params) -> (state, obs, reward, done, info)`` are jit-able.

Agents are padded to ``max_agents``; ``agent_mask`` marks the real ones. Padded agents have zero
action, never appear in another agent's observation, and contribute nothing to rewards or Phi.

The maths is the environment kernel :mod:`jaxcover.batched`, run here for one environment (the
arrays of :class:`EnvState` and :class:`Observation`, converted by :mod:`jaxcover.batch_layout`)
or for a batch in the kernel's batch-minor layout: ``reset_batch``, ``observe_batch``,
``step_batch`` and ``potential_batch`` take and return :class:`BatchState` /
:class:`BatchObservation` (every array (agents, batch)), the fast form of
``jax.vmap(env.reset / observe / step / potential)``, equal to float32 rounding.

Paper references: dynamics (eqn:dynamics), potentials U_h (eqn:Vh) and U_I (eqn:VI), individual
potential Phi^i (eqn:energy-i), total potential Phi (eqn:energy-total), reward R^i
(eqn:reward-i), internal state s^i and relative observation o~^i (Sec. IV-A).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxcover import batched
from jaxcover.batch_layout import (
    BatchObservation,
    BatchParams,
    BatchState,
    from_env_action,
    from_env_params,
    from_env_state,
    to_env_obs,
    to_env_state,
)
from jaxcover.envdefs import (  # noqa: F401  (re-exported: the environment's public names)
    OWN_FEATURES,
    EnvConfig,
    EnvParams,
    EnvState,
    Observation,
    clip_norm,
    make_params,
    own_width,
    pair_mask,
    stack_params,
    sup_potential,
    u_h,
    u_i,
)


def _xy(pos):
    """(..., A, 2) -> components (A, ...)."""
    return jnp.moveaxis(pos[..., 0], -1, 0), jnp.moveaxis(pos[..., 1], -1, 0)


def potentials(pos, agent_mask, params: EnvParams):
    """Individual potentials Phi^i (A,) of positions (A, 2) under one task (eqn:energy-i);
    Phi = sum(Phi^i) (eqn:energy-total)."""
    return batched.potentials(from_env_params(params), *_xy(pos), agent_mask)


def total_potential(pos, agent_mask, params: EnvParams):
    """Phi for positions (A, 2) under one task (differentiable in pos)."""
    return jnp.sum(potentials(pos, agent_mask, params))


def sort_others(pos, agent_mask):
    """o~^i of positions (A, 2): relative positions p^i - p^j of the other real agents by
    descending norm, invalid entries (self, padded agents) first; (A, A-1, 2) and a mask
    (A, A-1) (:func:`jaxcover.batched.sort_others`)."""
    ox, oy, om = batched.sort_others(*_xy(pos), agent_mask)
    stack = lambda cols: jnp.stack(cols, axis=-1)
    return jnp.stack([stack(ox), stack(oy)], axis=-1), stack(om)


class CoverageEnv:
    """Multi-agent coverage with double-integrator agents in a polygon domain."""

    def __init__(self, config: EnvConfig | None = None):
        self.config = config or EnvConfig()

    # The object is a static argument for jit: hash/eq by config.
    def __hash__(self):
        return hash(self.config)

    def __eq__(self, other):
        return isinstance(other, CoverageEnv) and other.config == self.config

    @property
    def num_agents(self) -> int:
        return self.config.max_agents

    def agent_mask(self, params: EnvParams):
        return jnp.arange(self.config.max_agents) < params.n_agents

    def observe(self, state: EnvState, params: EnvParams) -> Observation:
        """o^i = (s^i, o~^i) of every agent (Sec. IV-A), padded to max_agents."""
        bstate, bparams = from_env_state(state), from_env_params(params)
        return to_env_obs(batched.observe(self.config, bstate, bparams))

    def initial_positions(self, key, params: EnvParams):
        """Agents on a near-horizontal line below the domain, at rest (as the authors' code)."""
        c = self.config
        a = c.max_agents
        k_r, k_j = jax.random.split(key)
        r = jax.random.uniform(k_r)
        verts = params.polygon.vertices
        y0 = jnp.min(verts[:, 1]) - c.init_gap - c.init_span * r
        cx = 0.5 * (jnp.min(verts[:, 0]) + jnp.max(verts[:, 0]))
        spacing = params.l_d - 1.0 + 2.0 * r
        idx = jnp.arange(a, dtype=jnp.float32)
        n = params.n_agents.astype(jnp.float32)
        x = cx + (idx - 0.5 * (n - 1.0)) * spacing
        pos = jnp.stack([x, jnp.full((a,), y0)], axis=-1)
        # With JAX's (default) partitionable threefry the first n rows of this draw do not
        # depend on a = max_agents, so evaluation may trim the padding (tests/test_evaluation).
        pos = pos + c.init_jitter * jax.random.normal(k_j, (a, 2))
        mask = self.agent_mask(params)
        return jnp.where(mask[:, None], pos, 0.0)

    def start(self, key, params: EnvParams) -> EnvState:
        """The state :meth:`reset` returns, without the observation."""
        pos = self.initial_positions(key, params)
        mask = self.agent_mask(params)
        return EnvState(
            pos=pos, vel=jnp.zeros_like(pos), t=jnp.zeros((), jnp.int32), agent_mask=mask
        )

    def reset(self, key, params: EnvParams):
        state = self.start(key, params)
        return state, self.observe(state, params)

    def reset_to(self, pos, params: EnvParams, vel=None):
        """Start from given positions (A, 2) (padded rows ignored) or (n, 2), the real agents
        only (zero-padded to A rows); ``vel`` likewise (default: at rest)."""
        mask = self.agent_mask(params)
        a = self.config.max_agents

        def rows(x, name):
            x = jnp.asarray(x, jnp.float32)
            if x.ndim != 2 or x.shape[1] != 2 or x.shape[0] > a:
                raise ValueError(
                    f"reset_to: {name} must have shape (n, 2) for the n real agents or "
                    f"(max_agents={a}, 2), got {tuple(x.shape)}"
                )
            if x.shape[0] < a:
                try:  # the count is known unless the task is traced (then: padded unchecked)
                    n = int(params.n_agents)
                except jax.errors.ConcretizationTypeError:
                    n = x.shape[0]
                if x.shape[0] != n:
                    raise ValueError(
                        f"reset_to: {name} has {x.shape[0]} rows, but the task has {n} agents "
                        f"(and max_agents={a})"
                    )
                x = jnp.pad(x, ((0, a - x.shape[0]), (0, 0)))
            return jnp.where(mask[:, None], x, 0.0)

        pos = rows(pos, "pos")
        vel = jnp.zeros_like(pos) if vel is None else rows(vel, "vel")
        state = EnvState(pos=pos, vel=vel, t=jnp.zeros((), jnp.int32), agent_mask=mask)
        return state, self.observe(state, params)

    def dynamics(self, pos, vel, action, mask, params: EnvParams):
        """Bounded double integrator (eqn:dynamics) over one step dt for positions,
        velocities and actions (A, 2) (:func:`jaxcover.batched.dynamics`): a clipped to
        |a| <= a_max, v' = v + a dt clipped to |v'| <= v_max, p' = p + (v + v') dt / 2."""
        px, py = _xy(pos)
        vx, vy = _xy(vel)
        out = batched.dynamics(
            self.config, from_env_params(params), px, py, vx, vy, from_env_action(action), mask
        )
        xy = lambda x, y: jnp.stack([jnp.moveaxis(x, 0, -1), jnp.moveaxis(y, 0, -1)], axis=-1)
        return xy(*out[:2]), xy(*out[2:])

    def step(self, state: EnvState, action, params: EnvParams):
        """One step for all agents; reward R^i (eqn:reward-i) uses Phi^i at t+1. Returns
        ``(state, obs, reward (A,), done, info)`` with info ``phi`` = Phi, ``phi_i`` (A,) and
        ``inside`` (A,)."""
        out = self.step_batch(
            from_env_state(state), from_env_action(action), from_env_params(params)
        )
        new, obs, reward, done, info = out
        return to_env_state(new), to_env_obs(obs), reward, done, info

    def potential(self, state: EnvState, params: EnvParams):
        """Phi (eqn:energy-total) of the state."""
        return total_potential(state.pos, state.agent_mask, params)

    # ------------------------------------------------------------------ batch-minor batch API

    def batch_params(self, params: EnvParams) -> BatchParams:
        """Params with a leading batch axis (:func:`stack_params`) in the kernel's layout;
        a batch of 1 serves any batch of states (one task for all)."""
        return from_env_params(params)

    def reset_batch(self, keys, params: EnvParams):
        """``jax.vmap(env.reset)(keys, params)`` in the batch-minor layout: one key per
        environment, params with the same leading axis; returns (BatchState, BatchObservation)."""
        pos = jax.vmap(self.initial_positions)(keys, params)
        mask = jax.vmap(self.agent_mask)(params)
        state = EnvState(
            pos=pos, vel=jnp.zeros_like(pos), t=jnp.zeros(pos.shape[:1], jnp.int32), agent_mask=mask
        )
        bstate = from_env_state(state)
        return bstate, self.observe_batch(bstate, from_env_params(params))

    def observe_batch(self, bstate: BatchState, bparams: BatchParams) -> BatchObservation:
        """``jax.vmap(env.observe)`` in the batch-minor layout."""
        return batched.observe(self.config, bstate, bparams)

    def step_batch(self, bstate: BatchState, action, bparams: BatchParams):
        """``jax.vmap(env.step)`` in the batch-minor layout: ``action`` (2, A, B); returns
        ``(bstate, bobs, reward (A, B), done (B,), info)`` (:func:`jaxcover.batched.step`)."""
        return batched.step(self.config, bstate, action, bparams)

    def potential_batch(self, bstate: BatchState, bparams: BatchParams):
        """Phi (B,) of every environment."""
        phi_i = batched.potentials(bparams, bstate.px, bstate.py, bstate.agent_mask)
        return jnp.sum(phi_i, axis=0)
