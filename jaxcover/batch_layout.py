"""The batch-minor layout of the environment kernel (:mod:`jaxcover.batched`): its pytrees, every
array (agents, *batch) with the batch axes of environments last, and the conversions from and
to the library's pytrees (batch axes first: ``jax.vmap(env.reset)``,
:func:`jaxcover.env.stack_params`, :func:`jaxcover.tasks.params_for`).

The conversions take any number of batch axes, none included: ``from_env_state`` of one
environment's :class:`EnvState` (pos (A, 2)) gives (A,) components, of a (B,) batch (A, B)
ones, and ``to_env_*`` inverts each.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxcover.envdefs import EnvParams, EnvState, Observation
from jaxcover.geometry import Polygon

_TINY = 1e-12  # as geometry._TINY


# --------------------------------------------------------------------------------------------
# Pytrees
# --------------------------------------------------------------------------------------------


@struct.dataclass
class BatchParams:
    """A batch of :class:`EnvParams` with per-edge constants, batch axes last (V: vertices).

    Edge e runs from vertex e to vertex e+1 (cyclic); padded vertices repeat vertex 0, so padded
    edges are degenerate and need no mask (see :mod:`jaxcover.geometry`).
    """

    ax: jax.Array  # (V, B) edge start = vertex x
    ay: jax.Array  # (V, B)
    by: jax.Array  # (V, B) edge end y
    abx: jax.Array  # (V, B) edge vector
    aby: jax.Array  # (V, B)
    len2: jax.Array  # (V, B) max(|ab|^2, 1e-12)
    inv_len2: jax.Array  # (V, B) 1 / len2
    inv_dy: jax.Array  # (V, B) 1 / ab_y (1 for horizontal edges)
    vertex_mask: jax.Array  # (V, B)
    n_agents: jax.Array  # (B,) int32
    l_d: jax.Array  # (B,)
    area: jax.Array
    outside_penalty: jax.Array
    inside_scale: jax.Array
    v_max: jax.Array
    a_max: jax.Array


@struct.dataclass
class BatchState:
    """A batch of :class:`EnvState`; positions and velocities per component, (A, B) each
    (B: the batch axes, any number)."""

    px: jax.Array
    py: jax.Array
    vx: jax.Array
    vy: jax.Array
    t: jax.Array  # (B,) int32
    agent_mask: jax.Array  # (A, B) bool


@struct.dataclass
class BatchObservation:
    """A batch of :class:`Observation`, one (A, B) array per feature and per slot.

    Tuples of columns instead of stacked arrays: XLA:CPU emits a concatenation of computed
    values as a scalar loop, which costs more than the whole environment step.
    """

    # 8 + obs_rays x (A, B): p_x, p_y, v_x, v_y, unit d (x, y), |d|, I(p), then the range
    # readings (EnvConfig.obs_rays); zero for padded agents
    own: tuple
    others_x: tuple  # A-1 x (A, B): slot k of o~^i, x of p^i - p^j (descending norm, invalid first)
    others_y: tuple  # A-1 x (A, B)
    others_mask: tuple  # A-1 x (A, B) bool
    agent_mask: jax.Array  # (A, B)


# --------------------------------------------------------------------------------------------
# Conversions (batch axes first <-> batch axes last)
# --------------------------------------------------------------------------------------------


# the (B,) fields that EnvParams and BatchParams share unchanged
_PER_TASK = ("n_agents", "l_d", "area", "outside_penalty", "inside_scale", "v_max", "a_max")


def _last(x):
    """(*batch, K) -> (K, *batch)."""
    return jnp.moveaxis(x, -1, 0)


def _first(x):
    """(K, *batch) -> (*batch, K)."""
    return jnp.moveaxis(x, 0, -1)


def from_env_params(params: EnvParams) -> BatchParams:
    """EnvParams (batch axes first, e.g. (B,) from stack_params, or none) -> BatchParams."""
    a = jnp.asarray(params.polygon.vertices, jnp.float32)  # (*batch, V, 2)
    b = jnp.roll(a, -1, axis=-2)
    ab = b - a
    len2 = jnp.maximum(jnp.sum(ab * ab, axis=-1), _TINY)
    inv_dy = 1.0 / jnp.where(ab[..., 1] != 0, ab[..., 1], 1.0)
    return BatchParams(
        ax=_last(a[..., 0]),
        ay=_last(a[..., 1]),
        by=_last(b[..., 1]),
        abx=_last(ab[..., 0]),
        aby=_last(ab[..., 1]),
        len2=_last(len2),
        inv_len2=_last(1.0 / len2),
        inv_dy=_last(inv_dy),
        vertex_mask=_last(params.polygon.mask),
        **{k: getattr(params, k) for k in _PER_TASK},
    )


def to_env_params(bparams: BatchParams) -> EnvParams:
    """Inverse of :func:`from_env_params`."""
    verts = jnp.stack([_first(bparams.ax), _first(bparams.ay)], axis=-1)
    return EnvParams(
        polygon=Polygon(vertices=verts, mask=_first(bparams.vertex_mask)),
        **{k: getattr(bparams, k) for k in _PER_TASK},
    )


def from_env_action(action) -> jax.Array:
    """Actions (*batch, A, 2) -> (2, A, *batch)."""
    return jnp.moveaxis(action, (-1, -2), (0, 1))


def to_env_action(action) -> jax.Array:
    """Actions (2, A, *batch) -> (*batch, A, 2)."""
    return jnp.moveaxis(action, (0, 1), (-1, -2))


def from_env_state(state: EnvState) -> BatchState:
    """EnvState (batch axes first, or none) -> :class:`BatchState`."""
    return BatchState(
        px=_last(state.pos[..., 0]),
        py=_last(state.pos[..., 1]),
        vx=_last(state.vel[..., 0]),
        vy=_last(state.vel[..., 1]),
        t=state.t,
        agent_mask=_last(state.agent_mask),
    )


def to_env_state(bstate: BatchState) -> EnvState:
    """Inverse of :func:`from_env_state`."""
    return EnvState(
        pos=jnp.stack([_first(bstate.px), _first(bstate.py)], axis=-1),
        vel=jnp.stack([_first(bstate.vx), _first(bstate.vy)], axis=-1),
        t=bstate.t,
        agent_mask=_first(bstate.agent_mask),
    )


def _columns(x):
    """(*batch, A, K) -> K columns (A, *batch)."""
    return tuple(_last(x[..., k]) for k in range(x.shape[-1]))


def _stack(cols):
    """K columns (A, *batch) -> (*batch, A, K)."""
    return jnp.moveaxis(jnp.stack(cols, axis=-1), 0, -2)


def from_env_obs(obs: Observation) -> BatchObservation:
    """Observation (batch axes first, or none) -> :class:`BatchObservation`."""
    return BatchObservation(
        own=_columns(obs.own),
        others_x=_columns(obs.others[..., 0]),
        others_y=_columns(obs.others[..., 1]),
        others_mask=_columns(obs.others_mask),
        agent_mask=_last(obs.agent_mask),
    )


def to_env_obs(bobs: BatchObservation) -> Observation:
    """Inverse of :func:`from_env_obs`."""
    others = jnp.stack([_stack(bobs.others_x), _stack(bobs.others_y)], axis=-1)
    return Observation(
        own=_stack(bobs.own),
        others=others,
        others_mask=_stack(bobs.others_mask),
        agent_mask=_first(bobs.agent_mask),
    )
