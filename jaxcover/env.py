"""The coverage environment as pure functions (gymnax/Jumanji style).

``env = CoverageEnv(EnvConfig(...))`` holds only static settings; everything that differs
between parallel environments (domain, agent count, bounds) lives in :class:`EnvParams`, a pytree
that can be stacked and vmapped. ``env.reset(key, params) -> (state, obs)`` and
``env.step(state, action, params) -> (state, obs, reward, done, info)`` are jit-able.

Agents are padded to ``max_agents``; ``agent_mask`` marks the real ones. Padded agents have zero
action, never appear in another agent's observation, and contribute nothing to rewards or Phi.

Paper references: dynamics (eqn:dynamics), potentials U_h (eqn:Vh) and U_I (eqn:VI), individual
potential Phi^i (eqn:energy-i), total potential Phi (eqn:energy-total), reward R^i
(eqn:reward-i), internal state s^i and relative observation o~^i (Sec. IV-A).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxcover import geometry
from jaxcover.geometry import Polygon

OWN_FEATURES = 8  # p (2), v (2), unit d (2), |d| (1), indicator (1)


def own_width(config: EnvConfig) -> int:
    """Width of ``Observation.own``: the 8 paper features plus ``obs_rays`` range readings."""
    return OWN_FEATURES + config.obs_rays


@dataclass(frozen=True)
class EnvConfig:
    """Static environment settings (hashable; changing them recompiles)."""

    max_agents: int = 9
    dt: float = 0.1
    max_steps: int = 300
    # Bounds on |v| and |a| (eqn:dynamics). The paper gives no values; these are the controller's
    # best setting in bench/calibrate_controller.py (see docs/results.md, Controller calibration).
    v_max: float = 2.0
    a_max: float = 2.0
    # "paper": R^i = -M outside, -Phi^i inside, M = sup{Phi : all agents inside} (closed form).
    # "released": -outside_penalty outside, -inside_scale * Phi^i inside (authors' code: 20, 0.5).
    reward: Literal["paper", "released"] = "paper"
    outside_penalty: float = 20.0
    inside_scale: float = 0.5
    # Unit vector feature: "paper" d/|d| with d = p - P(p); "inward" points into the domain.
    obs_direction: Literal["paper", "inward"] = "paper"
    # Initial line below the domain: height gap + span * r below the lowest vertex, spacing
    # l_d - 1 + 2 r (the authors' released code), plus a per-agent Gaussian offset of std
    # init_jitter.
    init_gap: float = 5.0
    init_span: float = 4.0
    init_jitter: float = 0.1
    # Beyond the paper: K > 0 appends a range sensor to s^i, the distance from the agent to the
    # boundary along K fixed world-frame directions (geometry.ray_distances), capped at
    # obs_ray_range: the actor then sees the domain's shape around it, not only P(p).
    obs_rays: int = 0
    obs_ray_range: float = 20.0

    def __post_init__(self):
        if self.max_agents < 2:
            raise ValueError(f"max_agents must be >= 2, got {self.max_agents}")
        if not (self.dt > 0 and self.max_steps > 0):
            raise ValueError("dt and max_steps must be positive")
        if not (self.a_max > 0 and self.v_max > 0):
            raise ValueError(f"a_max and v_max must be positive, got {self.a_max}, {self.v_max}")
        if self.obs_rays < 0 or not 0 < self.obs_ray_range < float("inf"):
            raise ValueError(
                f"obs_rays must be >= 0 and obs_ray_range finite and > 0, got {self.obs_rays}, "
                f"{self.obs_ray_range}"
            )
        if self.reward not in ("paper", "released"):
            raise ValueError(f"reward must be 'paper' or 'released', got {self.reward!r}")
        if self.obs_direction not in ("paper", "inward"):
            raise ValueError(
                f"obs_direction must be 'paper' or 'inward', got {self.obs_direction!r}"
            )


@struct.dataclass
class EnvParams:
    """Per-environment task: domain, agent count and the constants derived from them."""

    polygon: Polygon
    n_agents: jax.Array  # int32 scalar
    l_d: jax.Array  # sqrt(area / n)
    area: jax.Array
    outside_penalty: jax.Array  # M (paper) or the released constant
    inside_scale: jax.Array
    v_max: jax.Array
    a_max: jax.Array


@struct.dataclass
class EnvState:
    pos: jax.Array  # (A, 2)
    vel: jax.Array  # (A, 2)
    t: jax.Array  # int32 step counter
    agent_mask: jax.Array  # (A,) bool


@struct.dataclass
class Observation:
    """Per-agent local observation o^i = (s^i, o~^i), padded to max_agents."""

    own: jax.Array  # (A, 8 + obs_rays) internal state s^i (+ range sensor); 0 for padded agents
    others: jax.Array  # (A, A-1, 2) p^i - p^j sorted by descending norm, padding first
    others_mask: jax.Array  # (A, A-1) True for real entries
    agent_mask: jax.Array  # (A,)


def sup_potential(area, n):
    """M = sup{Phi : all agents inside} in closed form.

    Inside, U_h <= (l_d/2)^2 / 2 (agent on the boundary) and U_I <= l_d^2 / 2 (coincident agents);
    both bounds hold at once when all agents sit at one boundary point, so
    M = n * 2 * l_d^2/8 + n (n-1) * l_d^2/2 = area * (1/4 + (n-1)/2) with l_d^2 = area/n.
    """
    return area * (0.25 + 0.5 * (n - 1))


def make_params(
    config: EnvConfig,
    polygon: Polygon,
    n_agents: int,
    v_max: float | None = None,
    a_max: float | None = None,
) -> EnvParams:
    """Build the (unbatched) task for one domain and agent count, with validation."""
    n = int(n_agents)
    if n != n_agents:
        raise ValueError(f"wrong agent count {n_agents!r}: must be a whole number")
    if not 1 <= n <= config.max_agents:
        raise ValueError(
            f"wrong agent count {n_agents}: must be in 1..max_agents={config.max_agents}"
        )
    area = float(geometry.polygon_area(polygon))
    if not area > 0:
        raise ValueError("bad polygon: zero area")
    v_max = config.v_max if v_max is None else float(v_max)
    a_max = config.a_max if a_max is None else float(a_max)
    if not (v_max > 0 and a_max > 0):
        raise ValueError(f"v_max and a_max must be positive, got {v_max}, {a_max}")
    if config.reward == "paper":
        penalty, scale = sup_potential(area, n), 1.0
    else:
        penalty, scale = config.outside_penalty, config.inside_scale
    f = lambda x: jnp.asarray(x, jnp.float32)
    return EnvParams(
        polygon=polygon,
        n_agents=jnp.asarray(n, jnp.int32),
        l_d=f(np.sqrt(area / n)),
        area=f(area),
        outside_penalty=f(penalty),
        inside_scale=f(scale),
        v_max=f(v_max),
        a_max=f(a_max),
    )


def stack_params(params_list) -> EnvParams:
    """Stack unbatched params (same max_vertices) along a leading environment axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *params_list)


@jax.custom_jvp
def clip_norm(x, max_norm):
    """Scale rows of x (..., 2) down to norm <= max_norm (inf allowed: no clipping).

    The derivative is written out (:func:`_clip_norm_jvp`): autodiff of this expression gives
    NaN for an infinite bound (0 * inf in the branch the minimum does not take).
    """
    n = geometry.safe_norm(x, keepdims=True)
    scale = jnp.minimum(1.0, max_norm / jnp.maximum(n, 1e-12))
    return x * scale


@clip_norm.defjvp
def _clip_norm_jvp(primals, tangents):
    """Where clipped, y = m x / |x|: dy = (m / |x|)(dx - u (u . dx)) + u dm with u = x / |x|;
    elsewhere dy = dx."""
    x, max_norm = primals
    dx, dm = tangents
    n = geometry.safe_norm(x, keepdims=True)
    m = jnp.broadcast_to(jnp.asarray(max_norm, x.dtype), n.shape)
    clipped = n > m  # never for an infinite bound
    u = x / jnp.where(clipped, n, 1.0)
    ratio = jnp.where(clipped, m, 1.0) / jnp.where(clipped, n, 1.0)
    dm = jnp.broadcast_to(jnp.asarray(dm, x.dtype), n.shape)
    d_clip = ratio * (dx - u * jnp.sum(u * dx, axis=-1, keepdims=True)) + u * dm
    return clip_norm(x, max_norm), jnp.where(clipped, d_clip, dx)


# --------------------------------------------------------------------------------------------
# Potentials (eqn:Vh, eqn:VI, eqn:energy-i, eqn:energy-total)
# --------------------------------------------------------------------------------------------


def u_h(signed, l_d):
    """U_h = (1/2) ([[d]] + l_d/2)^2 where [[d]] > -l_d/2, else 0 (eqn:Vh)."""
    return 0.5 * jnp.square(jax.nn.relu(signed + 0.5 * l_d))


def u_i(r, l_d):
    """U_I = (1/2) (|p^{ij}| - l_d)^2 where |p^{ij}| < l_d, else 0 (eqn:VI)."""
    return 0.5 * jnp.square(jax.nn.relu(l_d - r))


def pair_mask(agent_mask):
    a = agent_mask.shape[-1]
    return agent_mask[:, None] & agent_mask[None, :] & ~jnp.eye(a, dtype=bool)


def potentials(pos, agent_mask, signed, l_d):
    """Individual potentials Phi^i (A,) (eqn:energy-i); Phi = sum(Phi^i) (eqn:energy-total)."""
    rel = pos[:, None, :] - pos[None, :, :]
    r = geometry.safe_norm(rel)
    ui = jnp.where(pair_mask(agent_mask), u_i(r, l_d), 0.0)
    phi_i = 2.0 * u_h(signed, l_d) + jnp.sum(ui, axis=-1)
    return jnp.where(agent_mask, phi_i, 0.0)


def total_potential(pos, agent_mask, params: EnvParams):
    """Phi for positions (A, 2) under one task (differentiable in pos)."""
    signed = geometry.signed_distance(params.polygon, pos)
    return jnp.sum(potentials(pos, agent_mask, signed, params.l_d))


# --------------------------------------------------------------------------------------------
# Observation
# --------------------------------------------------------------------------------------------


def sort_others(pos, agent_mask):
    """o~^i: relative positions p^i - p^j of the other real agents, descending norm.

    Invalid entries (self, padded agents) sort first, so real entries end the sequence and the
    nearest agent is the last one an LSTM sees. Returns (A, A-1, 2) and a mask (A, A-1).
    """
    rel = pos[:, None, :] - pos[None, :, :]  # rel[i, j] = p^i - p^j
    valid = pair_mask(agent_mask)
    key = jnp.where(valid, jnp.sum(rel * rel, axis=-1), jnp.inf)
    order = jnp.argsort(-key, axis=-1, stable=True)[:, 1:]  # drop one invalid (self)
    others = jnp.take_along_axis(rel, order[..., None], axis=1)
    mask = jnp.take_along_axis(valid, order, axis=1)
    others = jnp.where(mask[..., None], others, 0.0)
    return others, mask


def own_features(pos, vel, feats: geometry.BoundaryFeatures, agent_mask, obs_direction: str):
    """s^i = (p, v, unit d, |d|, I(p)) (Sec. IV-A)."""
    unit = feats.unit if obs_direction == "paper" else -feats.indicator[:, None] * feats.unit
    own = jnp.concatenate([pos, vel, unit, feats.dist[:, None], feats.indicator[:, None]], axis=-1)
    return jnp.where(agent_mask[:, None], own, 0.0)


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

    def _observe(self, pos, vel, mask, params: EnvParams):
        feats = geometry.boundary_features(params.polygon, pos)
        own = own_features(pos, vel, feats, mask, self.config.obs_direction)
        if self.config.obs_rays:
            rays = geometry.ray_distances(
                params.polygon, pos, self.config.obs_rays, self.config.obs_ray_range
            )
            own = jnp.concatenate([own, jnp.where(mask[:, None], rays, 0.0)], axis=-1)
        others, omask = sort_others(pos, mask)
        obs = Observation(own=own, others=others, others_mask=omask, agent_mask=mask)
        return obs, feats

    def observe(self, state: EnvState, params: EnvParams) -> Observation:
        return self._observe(state.pos, state.vel, state.agent_mask, params)[0]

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

    def reset(self, key, params: EnvParams):
        mask = self.agent_mask(params)
        pos = self.initial_positions(key, params)
        vel = jnp.zeros_like(pos)
        state = EnvState(pos=pos, vel=vel, t=jnp.zeros((), jnp.int32), agent_mask=mask)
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
        """Bounded double integrator (eqn:dynamics) over one step dt.

        a is clipped to |a| <= a_max, v' = v + a dt clipped to |v'| <= v_max, and
        p' = p + (v + v') dt / 2, which is the exact update p + v dt + a dt^2 / 2 whenever
        the velocity bound is inactive.
        """
        dt = self.config.dt
        a = jnp.where(mask[:, None], clip_norm(action, params.a_max), 0.0)
        v_new = clip_norm(vel + a * dt, params.v_max)
        p_new = pos + 0.5 * (vel + v_new) * dt
        return p_new, v_new

    def step(self, state: EnvState, action, params: EnvParams):
        """One step for all agents; reward R^i (eqn:reward-i) uses Phi^i at t+1."""
        mask = state.agent_mask
        pos, vel = self.dynamics(state.pos, state.vel, action, mask, params)
        obs, feats = self._observe(pos, vel, mask, params)
        phi_i = potentials(pos, mask, feats.signed, params.l_d)
        reward = jnp.where(feats.inside, -params.inside_scale * phi_i, -params.outside_penalty)
        reward = jnp.where(mask, reward, 0.0)
        t = state.t + 1
        new_state = EnvState(pos=pos, vel=vel, t=t, agent_mask=mask)
        done = t >= self.config.max_steps
        info = {"phi": jnp.sum(phi_i), "phi_i": phi_i, "inside": feats.inside & mask}
        return new_state, obs, reward, done, info

    def potential(self, state: EnvState, params: EnvParams):
        return total_potential(state.pos, state.agent_mask, params)
