"""Definitions of the coverage environment: its static settings (:class:`EnvConfig`), the
per-environment task (:class:`EnvParams`), state (:class:`EnvState`) and observation
(:class:`Observation`) pytrees, and the elementary maths that the environment kernel
(:mod:`jaxcover.batched`), the controller and the metrics share: the norm clip of the bounded
dynamics and the potentials' terms U_h (eqn:Vh) and U_I (eqn:VI).

:mod:`jaxcover.env` re-exports every name; import from there.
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
    """Stack unbatched params (same max_vertices) along a leading environment axis (on the
    host: an eager device stack would compile a program per shape)."""
    return jax.tree.map(
        lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *params_list
    )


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
# Potential terms (eqn:Vh, eqn:VI)
# --------------------------------------------------------------------------------------------


def u_h(signed, l_d):
    """U_h = (1/2) ([[d]] + l_d/2)^2 where [[d]] > -l_d/2, else 0 (eqn:Vh)."""
    return 0.5 * jnp.square(jax.nn.relu(signed + 0.5 * l_d))


def u_i(r, l_d):
    """U_I = (1/2) (|p^{ij}| - l_d)^2 where |p^{ij}| < l_d, else 0 (eqn:VI)."""
    return 0.5 * jnp.square(jax.nn.relu(l_d - r))


def pair_mask(agent_mask):
    """(A, A) True for the pairs (i, j) of distinct real agents."""
    a = agent_mask.shape[-1]
    return agent_mask[:, None] & agent_mask[None, :] & ~jnp.eye(a, dtype=bool)
