"""The batch-minor layout of :mod:`jaxcover.batched`: its pytrees, every array (agents, batch)
with the batch of environments last, and the conversions from and to the library's batched
pytrees (leading batch axis: ``jax.vmap(env.reset)``, :func:`jaxcover.env.stack_params`,
:func:`jaxcover.tasks.params_for`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxcover.env import OWN_FEATURES, EnvParams, EnvState, Observation
from jaxcover.geometry import Polygon

_TINY = 1e-12  # as geometry._TINY


# --------------------------------------------------------------------------------------------
# Pytrees
# --------------------------------------------------------------------------------------------


@struct.dataclass
class BatchParams:
    """A batch of :class:`EnvParams` with per-edge constants, batch last.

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
    """A batch of :class:`EnvState`; positions and velocities per component, (A, B) each."""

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

    own: tuple  # 8 x (A, B): p_x, p_y, v_x, v_y, unit d (x, y), |d|, I(p); zero for padded agents
    others_x: tuple  # A-1 x (A, B): slot k of o~^i, x of p^i - p^j (descending norm, invalid first)
    others_y: tuple  # A-1 x (A, B)
    others_mask: tuple  # A-1 x (A, B) bool
    agent_mask: jax.Array  # (A, B)


# --------------------------------------------------------------------------------------------
# Conversions (leading batch axis <-> batch last)
# --------------------------------------------------------------------------------------------


# the (B,) fields that EnvParams and BatchParams share unchanged
_PER_TASK = ("n_agents", "l_d", "area", "outside_penalty", "inside_scale", "v_max", "a_max")


def from_env_params(params: EnvParams) -> BatchParams:
    """Batched EnvParams (leading axis B) -> :class:`BatchParams`."""
    a = jnp.asarray(params.polygon.vertices, jnp.float32)  # (B, V, 2)
    b = jnp.roll(a, -1, axis=-2)
    ab = b - a
    len2 = jnp.maximum(jnp.sum(ab * ab, axis=-1), _TINY)
    inv_dy = 1.0 / jnp.where(ab[..., 1] != 0, ab[..., 1], 1.0)
    t = lambda x: jnp.moveaxis(x, 0, -1)
    return BatchParams(
        ax=t(a[..., 0]),
        ay=t(a[..., 1]),
        by=t(b[..., 1]),
        abx=t(ab[..., 0]),
        aby=t(ab[..., 1]),
        len2=t(len2),
        inv_len2=t(1.0 / len2),
        inv_dy=t(inv_dy),
        vertex_mask=t(params.polygon.mask),
        **{k: getattr(params, k) for k in _PER_TASK},
    )


def to_env_params(bparams: BatchParams) -> EnvParams:
    """Inverse of :func:`from_env_params`."""
    verts = jnp.stack([bparams.ax.T, bparams.ay.T], axis=-1)
    return EnvParams(
        polygon=Polygon(vertices=verts, mask=bparams.vertex_mask.T),
        **{k: getattr(bparams, k) for k in _PER_TASK},
    )


def from_env_action(action) -> jax.Array:
    """Actions (B, A, 2) -> (2, A, B)."""
    return jnp.transpose(action, (2, 1, 0))


def to_env_action(action) -> jax.Array:
    """Actions (2, A, B) -> (B, A, 2)."""
    return jnp.transpose(action, (2, 1, 0))


def from_env_state(state: EnvState) -> BatchState:
    """Batched EnvState (leading axis B) -> :class:`BatchState`."""
    return BatchState(
        px=state.pos[..., 0].T,
        py=state.pos[..., 1].T,
        vx=state.vel[..., 0].T,
        vy=state.vel[..., 1].T,
        t=state.t,
        agent_mask=state.agent_mask.T,
    )


def to_env_state(bstate: BatchState) -> EnvState:
    """Inverse of :func:`from_env_state`."""
    return EnvState(
        pos=jnp.stack([bstate.px.T, bstate.py.T], axis=-1),
        vel=jnp.stack([bstate.vx.T, bstate.vy.T], axis=-1),
        t=bstate.t,
        agent_mask=bstate.agent_mask.T,
    )


def from_env_obs(obs: Observation) -> BatchObservation:
    """Batched Observation (leading axis B) -> :class:`BatchObservation` (the paper's 8 own
    features: a range sensor, ``EnvConfig.obs_rays``, is not carried by the kernel)."""
    cols = lambda x: tuple(x[:, :, k].T for k in range(x.shape[2]))
    return BatchObservation(
        own=cols(obs.own[..., :OWN_FEATURES]),
        others_x=cols(obs.others[..., 0]),
        others_y=cols(obs.others[..., 1]),
        others_mask=cols(obs.others_mask),
        agent_mask=obs.agent_mask.T,
    )


def to_env_obs(bobs: BatchObservation) -> Observation:
    """Inverse of :func:`from_env_obs`."""
    stack = lambda cols: jnp.stack(cols, axis=-1).transpose(1, 0, 2)  # (B, A, K)
    others = jnp.stack([stack(bobs.others_x), stack(bobs.others_y)], axis=-1)
    return Observation(
        own=stack(bobs.own),
        others=others,
        others_mask=stack(bobs.others_mask),
        agent_mask=bobs.agent_mask.T,
    )
