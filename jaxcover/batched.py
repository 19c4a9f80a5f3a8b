"""The environment kernel: observation, step and potentials of the coverage environment, and the
classical controller, in the batch-minor layout.

This is the one implementation of the environment's maths: :class:`jaxcover.env.CoverageEnv`
calls it for one environment (its ``reset`` / ``observe`` / ``step`` / ``potential``) and for a
batch (``reset_batch`` / ``observe_batch`` / ``step_batch`` / ``potential_batch``). Every array
is (agents, *batch) with the environments' batch axes last (the fastest on CPU), one array per
feature / per slot (:mod:`jaxcover.batch_layout`), so each fused elementwise loop vectorises
over environments instead of over axes of length 2, 9 or 24; ``*batch`` may be empty (one
environment, e.g. under ``jax.vmap``). Where the general geometry (:mod:`jaxcover.geometry`)
maps a query over edges, the kernel unrolls it:

* boundary query: an unrolled running minimum over the (static number of) edges gives the
  nearest edge, with per-edge constants precomputed once in :class:`BatchParams`; the result
  equals :func:`jaxcover.geometry.boundary_features` (tolerances, on-boundary normal and the
  gradient of [[d]] included);
* sort of the others by descending norm: each slot's rank is counted by comparisons, with ties
  in index order (the order of a stable argsort);
* values with many consumers (nearest edge, ranks, the controller's force) are "pinned" so
  that XLA computes them once (see :func:`_pin`).

Padded agents (``n_agents < max_agents``) and padded polygon vertices (repeats of vertex 0)
change nothing for the real agents. Conversions ``from_env_*`` / ``to_env_*``
(:mod:`jaxcover.batch_layout`, re-exported here) map the library's pytrees (batch axes first)
to this layout and back. Params with batch size 1 broadcast over any state batch (one task for
all environments; faster, fewer loads).

    bparams = batched.from_env_params(params)                 # params: (B, ...) EnvParams
    bstate, bobs = env.reset_batch(keys, params)
    final, phi = batched.controller_rollout(env.config, ControllerConfig(), bstate, bparams)

Paper references: dynamics (eqn:dynamics), U_h (eqn:Vh), U_I (eqn:VI), Phi^i (eqn:energy-i),
Phi (eqn:energy-total), reward R^i (eqn:reward-i), internal state s^i and relative observation
o~^i (Sec. IV-A), controller (eqn:fi).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxcover import metrics
from jaxcover.batch_layout import (  # noqa: F401  (the conversions, re-exported: batched.from_env_*)
    BatchObservation,
    BatchParams,
    BatchState,
    from_env_action,
    from_env_obs,
    from_env_params,
    from_env_state,
    to_env_action,
    to_env_obs,
    to_env_params,
    to_env_state,
)
from jaxcover.controller import TIE_DIRECTION, ControllerConfig
from jaxcover.envdefs import EnvConfig, clip_norm, u_h, u_i
from jaxcover.geometry import ray_directions, safe_sqrt

_TINY = 1e-12  # as geometry._TINY


# --------------------------------------------------------------------------------------------
# Kernel pieces (component arrays (A, *batch), batch axes last)
# --------------------------------------------------------------------------------------------


@jax.custom_jvp
def _clip_norm(x, y, max_norm):
    """Scale (x, y) down to norm <= max_norm, as :func:`jaxcover.envdefs.clip_norm` (inf allowed),
    whose written-out derivative it uses (autodiff of this expression is NaN for an infinite
    bound)."""
    scale = jnp.minimum(1.0, max_norm / jnp.maximum(safe_sqrt(x * x + y * y), _TINY))
    return x * scale, y * scale


@_clip_norm.defjvp
def _clip_norm_jvp(primals, tangents):
    """The tangent of :func:`jaxcover.envdefs.clip_norm` on the stacked (..., 2) vectors; only
    differentiation pays for the stacking, the forward pass keeps the batch-minor layout."""
    x, y, max_norm = primals
    dx, dy, dm = tangents
    per_point = lambda m: jnp.broadcast_to(jnp.asarray(m, x.dtype), x.shape)[..., None]
    _, dv = jax.jvp(
        clip_norm,
        (jnp.stack([x, y], -1), per_point(max_norm)),
        (jnp.stack([dx, dy], -1), per_point(dm)),
    )
    return _clip_norm(x, y, max_norm), (dv[..., 0], dv[..., 1])


@jax.jit  # traced once per shape (an environment calls it several times per program)
def boundary_query(bparams: BatchParams, px, py):
    """Nearest boundary point (qx, qy), crossing parity and the nearest edge's outward unit
    normal (nx, ny) of points (A, *batch) (vertices are counter-clockwise,
    :func:`jaxcover.geometry.make_polygon`).

    An unrolled running minimum over the edges finds the nearest edge (strict ``<``: the first
    minimum, like argmin; a product by 1/|ab|^2 for speed). The nearest point is then computed
    on that edge with geometry's arithmetic (a division), so it equals
    :func:`jaxcover.geometry.boundary_projection` bit for bit unless two edges tie to rounding.
    """
    p = bparams
    n_edges = p.ax.shape[0]
    bound = _runtime_bound(n_edges + 1, px)
    best = jnp.full(px.shape, jnp.inf, px.dtype)
    idx = jnp.zeros(px.shape, jnp.int32)
    odd = jnp.zeros(px.shape, jnp.int32)
    for e in range(n_edges):
        dx, dy = px - p.ax[e], py - p.ay[e]
        t = jnp.clip((dx * p.abx[e] + dy * p.aby[e]) * p.inv_len2[e], 0.0, 1.0)
        d2 = jnp.square(px - (p.ax[e] + t * p.abx[e])) + jnp.square(py - (p.ay[e] + t * p.aby[e]))
        better = d2 < best
        best = jnp.where(better, d2, best)
        idx = jnp.where(better, e, idx)
        # Crossing-number rule: does the ray from p towards +x cross edge e?
        straddle = (p.ay[e] > py) != (p.by[e] > py)
        cross = straddle & (px < p.ax[e] + dy * p.abx[e] * p.inv_dy[e])
        odd = odd ^ cross.astype(jnp.int32)
    idx = _pin(idx, bound)
    # Constants of the nearest edge by a select chain (exact and vectorised, unlike a gather).
    edge = lambda e: (p.ax[e], p.ay[e], p.abx[e], p.aby[e], p.len2[e])
    ax, ay, abx, aby, len2 = edge(0)
    for e in range(1, n_edges):
        hit = idx == e
        ax, ay, abx, aby, len2 = (jnp.where(hit, new, old) for new, old in
                                  zip(edge(e), (ax, ay, abx, aby, len2), strict=True))  # fmt: skip
    t = jnp.clip(((px - ax) * abx + (py - ay) * aby) / len2, 0.0, 1.0)
    one = _runtime_one(px)
    inv = 1.0 / jnp.sqrt(len2)
    return (ax + t * abx) / one, (ay + t * aby) / one, _pin(odd, bound) == 1, aby * inv, -abx * inv


# XLA's fusion pass copies a chain of cheap elementwise ops into every consumer, so a value
# with many consumers (nearest edge, sort ranks) would be recomputed many times per step
# (optimization_barrier does not stop this on CPU). It does not duplicate "expensive" ops: an
# integer remainder or a float division by a non-constant. These identities end such chains.


def _runtime_bound(n: int, like):
    """int32 scalar equal to n that XLA cannot constant-fold."""
    return n + 0 * jnp.isnan(like.reshape(-1)[0]).astype(jnp.int32)


def _runtime_one(like):
    """float32 scalar 1.0 that XLA cannot constant-fold."""
    return 1.0 + 0.0 * jnp.isnan(like.reshape(-1)[0]).astype(jnp.float32)


def _pin(x, bound):
    """x (ints in [0, bound)) computed once: x rem bound."""
    return jax.lax.rem(x, bound)


def _other(x, s):
    """Column s of x[j_of]: agent i's s-th other (j = s if s < i else s + 1), elementwise over
    x (A, *batch)."""
    rows = jax.lax.broadcasted_iota(jnp.int32, x.shape, 0)
    return jnp.where(rows > s, x[s], x[s + 1])


def _pairs(px, py, mask):
    """Unsorted o~^i in index order: A-1 columns (A, *batch) of p^i - p^j (zero where invalid)
    and of keys |p^i - p^j|^2 (inf where invalid)."""
    xs, ys, ks = [], [], []
    for s in range(px.shape[0] - 1):
        x, y = px - _other(px, s), py - _other(py, s)
        valid = mask & _other(mask, s)
        xs.append(jnp.where(valid, x, 0.0))
        ys.append(jnp.where(valid, y, 0.0))
        ks.append(jnp.where(valid, x * x + y * y, jnp.inf))
    return xs, ys, ks


@jax.jit
def sort_others(px, py, mask):
    """o~^i: the relative positions p^i - p^j of the other real agents by descending norm, as
    A-1 columns (A, *batch) each of x, y and mask.

    Invalid entries (self, padded agents) sort first, so real entries end the sequence and the
    nearest agent is the last one an LSTM sees. Slot s goes to rank #{t < s: k_t >= k_s} +
    #{t > s: k_t > k_s} for keys k = |p^i - p^j|^2 (inf for invalid pairs): descending with ties
    in index order, i.e. exactly ``argsort(-k, stable=True)``. The keys and the ranks are
    pinned (computed once); each output slot then selects its entry.
    """
    xs, ys, ks = _pairs(px, py, mask)
    # Each key computed once: a key recomputed in every comparison that reads it may round
    # differently in each (with or without a fused multiply-add), and two slots then share a
    # rank.
    one = _runtime_one(px)
    ks = [k / one for k in ks]
    n = len(ks)
    ranks = []
    for s in range(n):
        before = [ks[t] >= ks[s] for t in range(s)] + [ks[t] > ks[s] for t in range(s + 1, n)]
        ranks.append(sum(b.astype(jnp.int32) for b in before))
    n_invalid = sum((k == jnp.inf).astype(jnp.int32) for k in ks)
    big = _runtime_bound(px.shape[0], px)
    ranks, n_invalid = [_pin(r, big) for r in ranks], _pin(n_invalid, big)
    sx, sy = [], []
    for r in range(n):
        x, y = jnp.zeros_like(px), jnp.zeros_like(py)
        for s in range(n):
            hit = ranks[s] == r
            x, y = jnp.where(hit, xs[s], x), jnp.where(hit, ys[s], y)
        sx.append(x)
        sy.append(y)
    om = [n_invalid <= r for r in range(n)]  # the invalid entries come first
    return tuple(sx), tuple(sy), tuple(om)


def _boundary(bparams: BatchParams, px, py):
    """Boundary quantities of points (A, *batch), as :func:`jaxcover.geometry.boundary_features`:
    unit vector (ux, uy), |d|, inside flags, indicator I(p) and signed distance [[d]].

    Within float32 rounding of an edge a point counts as on the boundary (outside), the
    tolerance relative to the point's and the polygon's vertices' magnitude; there the unit
    vector is the nearest edge's outward normal, and [[d]] keeps its value with the normal as its
    gradient (geometry's fix for |d|'s zero gradient at d = 0).
    """
    qx, qy, odd, nx, ny = boundary_query(bparams, px, py)
    dx, dy = px - qx, py - qy
    dist = safe_sqrt(dx * dx + dy * dy)
    vmag = jnp.max(jnp.maximum(jnp.abs(bparams.ax), jnp.abs(bparams.ay)), axis=0)  # (*batch)
    mag = jnp.maximum(jnp.maximum(jnp.abs(px), jnp.abs(py)), vmag)
    on_boundary = dist <= 1e-6 * mag
    inside = odd & ~on_boundary
    ind = jnp.where(inside, -1.0, 1.0)
    safe = jnp.where(on_boundary, 1.0, dist)
    ux, uy = jnp.where(on_boundary, nx, dx / safe), jnp.where(on_boundary, ny, dy / safe)
    sg = jax.lax.stop_gradient
    dn = dx * nx + dy * ny
    kept = jnp.where(on_boundary, sg(ind * dist), ind * dist)
    signed = kept + jnp.where(on_boundary, dn - sg(dn), 0.0)
    return ux, uy, dist, inside, ind, signed


def ray_distances(bparams: BatchParams, px, py, n_rays: int, max_range: float):
    """The range sensor as :func:`jaxcover.geometry.ray_distances`: ``n_rays`` columns
    (A, *batch), the distance along world-frame direction k to the first boundary crossing,
    capped at ``max_range``.

    Ray p + t u meets edge a + s (b - a) at t = (w x e) / (u x e), s = (w x u) / (u x e) with
    w = a - p, e = b - a; hits need t >= 0 and -1e-6 <= s <= 1 + 1e-6 (a ray through a vertex
    does not slip between its two edges). Degenerate (padding) edges and edges parallel to the
    ray never hit. Computed over (rays, edges, agents, *batch) at once and reduced over the
    edges (a few operations to compile, unlike an unrolled loop over rays and edges).
    """
    p = bparams
    dirs = ray_directions(n_rays)
    ux, uy = _expand(dirs[:, 0], px.ndim + 2), _expand(dirs[:, 1], px.ndim + 2)  # (K, 1, 1, ...)
    edge = lambda x: x[None, :, None]  # (V, *batch) -> (1, V, 1, *batch)
    ax, ay, abx, aby = edge(p.ax), edge(p.ay), edge(p.abx), edge(p.aby)
    scale = jnp.maximum(jnp.sqrt(abx * abx + aby * aby), _TINY)
    den = ux * aby - uy * abx  # (K, V, 1, *batch)
    ok = jnp.abs(den) > 1e-9 * scale
    safe = jnp.where(ok, den, 1.0)
    wx, wy = ax - px[None, None], ay - py[None, None]  # (1, V, A, *batch)
    t = (wx * aby - wy * abx) / safe
    s = (wx * uy - wy * ux) / safe
    hit = ok & (t >= 0.0) & (s >= -1e-6) & (s <= 1.0 + 1e-6)
    dist = jnp.minimum(jnp.min(jnp.where(hit, t, jnp.inf), axis=1), max_range)  # (K, A, *batch)
    return list(dist)


def _expand(x, ndim):
    """(K,) -> (K, 1, ..., 1) with ``ndim`` axes in all."""
    return x.reshape((-1,) + (1,) * (ndim - 1))


def _observe(config: EnvConfig, bparams: BatchParams, px, py, vx, vy, mask):
    """Observation (Sec. IV-A) plus inside flags and signed distance [[d]], all (A, *batch).

    s^i = (p, v, unit d, |d|, I(p)) with unit d = d / |d|, then ``config.obs_rays`` range
    readings; o~^i by :func:`sort_others`.
    """
    ux, uy, dist, inside, ind, signed = _boundary(bparams, px, py)
    own = (px, py, vx, vy, ux, uy, dist, ind)
    if config.obs_rays:
        own += tuple(ray_distances(bparams, px, py, config.obs_rays, config.obs_ray_range))
    own = tuple(jnp.where(mask, f, 0.0) for f in own)
    ox, oy, om = sort_others(px, py, mask)
    obs = BatchObservation(own=own, others_x=ox, others_y=oy, others_mask=om, agent_mask=mask)
    return obs, inside, signed


def observe(config: EnvConfig, bstate: BatchState, bparams: BatchParams) -> BatchObservation:
    """The observation of every agent of every environment (``CoverageEnv.observe``)."""
    s = bstate
    return _observe(config, bparams, s.px, s.py, s.vx, s.vy, s.agent_mask)[0]


def _phi_i(px, py, mask, signed, l_d):
    """Phi^i = 2 U_h + sum_j U_I (eqn:energy-i), summed over j in index order."""
    u = 0.0
    for x, y, k in zip(*_pairs(px, py, mask), strict=True):
        u = u + jnp.where(k < jnp.inf, u_i(safe_sqrt(x * x + y * y), l_d), 0.0)
    return jnp.where(mask, 2.0 * u_h(signed, l_d) + u, 0.0)


def potentials(bparams: BatchParams, px, py, mask):
    """Individual potentials Phi^i (A, *batch) of positions (A, *batch) (eqn:energy-i), zero for
    padded agents; Phi (eqn:energy-total) is their sum over agents. Differentiable in p."""
    signed = _boundary(bparams, px, py)[5]
    return _phi_i(px, py, mask, signed, bparams.l_d)


# --------------------------------------------------------------------------------------------
# Environment step and controller
# --------------------------------------------------------------------------------------------


def dynamics(config: EnvConfig, bparams: BatchParams, px, py, vx, vy, action, mask):
    """Bounded double integrator (eqn:dynamics) over one step dt, components (A, *batch).

    a (``action`` (2, A, *batch)) is clipped to |a| <= a_max, v' = v + a dt clipped to
    |v'| <= v_max, and p' = p + (v + v') dt / 2, which is the exact update p + v dt + a dt^2 / 2
    whenever the velocity bound is inactive. Returns (p'_x, p'_y, v'_x, v'_y).
    """
    dt = config.dt
    ax, ay = _clip_norm(action[0], action[1], bparams.a_max)
    ax, ay = jnp.where(mask, ax, 0.0), jnp.where(mask, ay, 0.0)
    vx2, vy2 = _clip_norm(vx + ax * dt, vy + ay * dt, bparams.v_max)
    return px + 0.5 * (vx + vx2) * dt, py + 0.5 * (vy + vy2) * dt, vx2, vy2


def step(config: EnvConfig, bstate: BatchState, action, bparams: BatchParams):
    """One step of every environment (``CoverageEnv.step`` / ``step_batch``).

    ``action`` is (2, A, *batch). Dynamics (eqn:dynamics): a clipped to a_max, v' = v + a dt clipped to
    v_max, p' = p + (v + v') dt / 2. Reward R^i (eqn:reward-i) from Phi^i at t+1
    (eqn:energy-i): -inside_scale Phi^i inside, -outside_penalty outside. Returns
    ``(bstate, bobs, reward (A, *batch), done (*batch), info)`` with info ``phi`` (*batch) = Phi
    (eqn:energy-total), ``phi_i`` (A, *batch) and ``inside`` (A, *batch).
    """
    s, p = bstate, bparams
    mask = s.agent_mask
    px, py, vx, vy = dynamics(config, p, s.px, s.py, s.vx, s.vy, action, mask)
    obs, inside, signed = _observe(config, p, px, py, vx, vy, mask)
    phi_i = _phi_i(px, py, mask, signed, p.l_d)
    reward = jnp.where(inside, -p.inside_scale * phi_i, -p.outside_penalty)
    reward = jnp.where(mask, reward, 0.0)
    t = s.t + 1
    new = BatchState(px=px, py=py, vx=vx, vy=vy, t=t, agent_mask=mask)
    info = {"phi": jnp.sum(phi_i, axis=0), "phi_i": phi_i, "inside": inside & mask}
    return new, obs, reward, t >= config.max_steps, info


def _coincident_ties(px, py, mask):
    """:func:`jaxcover.controller.coincident_ties` on (A, *batch) columns: sum over the real agents
    j != i at exactly agent i's position of sign(i - j)."""
    rows = jax.lax.broadcasted_iota(jnp.int32, px.shape, 0)
    tie = jnp.zeros_like(px)
    for s in range(px.shape[0] - 1):  # slot s is j = s (< i) below the diagonal, s + 1 above
        same = (px == _other(px, s)) & (py == _other(py, s)) & mask & _other(mask, s)
        tie = tie + jnp.where(same, jnp.where(rows > s, 1.0, -1.0), 0.0)
    return tie


def _agent_noise(key, shape):
    """Standard normal draws (2, A, *batch) for agents of environments of shape (A, *batch):
    ``jax.random.normal(k, (A, 2))`` with each environment's key k."""
    batch = shape[1:]
    flat = key.reshape((-1,) + key.shape[len(batch) :])  # keys (N,) typed or (N, 2) raw
    z = jax.vmap(lambda k: jax.random.normal(k, (shape[0], 2)))(flat)  # (N, A, 2)
    return jnp.moveaxis(z.reshape(batch + (shape[0], 2)), (-1, -2), (0, 1))


def controller_action(bobs: BatchObservation, bparams: BatchParams, cfg: ControllerConfig,
                      key=None):  # fmt: skip
    """The classical controller (eqn:fi) for every agent, (2, A, *batch), as
    :func:`jaxcover.controller.controller_action` for each environment:

        a^i = -a_h ([[d]] + l_d/2)_+ grad[[d]] - a_I sum_j (|p^{ij}| - l_d)_- p^{ij}/|p^{ij}| - c v^i

    norm-clipped to a_max. ``key``: one PRNG key per environment, shape (*batch) typed or
    (*batch, 2) raw, used only when ``cfg.noise > 0``; the noise equals the per-env
    controller's. The tie term and the force (fx, fy) are pinned (:func:`_pin`): otherwise
    XLA computes the force again in each of its consumers (both components, the clip's norm),
    each copy rounding on its own, at about 3x the controller's cost.
    """
    own, l_d = bobs.own, bparams.l_d
    vx, vy, ux, uy, dist, ind = own[2:8]
    nx, ny = ind * ux, ind * uy  # outward normal grad [[d]] = I * d/|d|
    g = -cfg.a_h * jax.nn.relu(ind * dist + 0.5 * l_d)
    sx = sy = 0.0
    for x, y, m in zip(bobs.others_x, bobs.others_y, bobs.others_mask, strict=True):
        r = safe_sqrt(x * x + y * y)
        coef = jnp.where(m, jax.nn.relu(l_d - r) / jnp.maximum(r, 1e-9), 0.0)
        sx, sy = sx + coef * x, sy + coef * y
    # coincident agents, told apart by index (jaxcover.controller.coincident_ties)
    one = _runtime_one(vx)
    tie = _coincident_ties(own[0], own[1], bobs.agent_mask) / one
    ex, ey = TIE_DIRECTION
    sx = jnp.where(tie != 0, sx + (l_d * tie) * ex, sx)
    sy = jnp.where(tie != 0, sy + (l_d * tie) * ey, sy)
    fx = g * nx + cfg.a_i * sx - cfg.c * vx
    fy = g * ny + cfg.a_i * sy - cfg.c * vy
    if cfg.noise > 0 and key is not None:
        z = _agent_noise(key, vx.shape)
        fx, fy = fx + cfg.noise * z[0], fy + cfg.noise * z[1]
    fx, fy = _clip_norm(fx / one, fy / one, bparams.a_max)
    m = bobs.agent_mask
    return jnp.stack([jnp.where(m, fx, 0.0), jnp.where(m, fy, 0.0)])


def _per_env(bstate: BatchState):
    """Positions and velocities environment-first, (B, A, 2) each, for per-env functions."""
    xy = lambda x, y: jnp.stack([x.T, y.T], axis=-1)
    return xy(bstate.px, bstate.py), xy(bstate.vx, bstate.vy)


def controller_rollout(
    config: EnvConfig,
    cfg: ControllerConfig,
    bstate: BatchState,
    bparams: BatchParams,
    steps: int | None = None,
    key=None,
    bobs: BatchObservation | None = None,
    motion=False,
):
    """``steps`` (default ``config.max_steps``) controller-in-the-loop steps of every
    environment in one ``lax.scan``; returns ``(final BatchState, Phi (steps, B))`` with Phi
    (eqn:energy-total) after each step; with ``motion`` also the episodes'
    :class:`jaxcover.metrics.Motion` (means, leaves (B,)), as ``jaxcover.rollout.rollout``'s.

    ``key`` (one per environment, (B,)) drives the controller noise; it is split into ``steps``
    keys per environment exactly as :func:`jaxcover.rollout.rollout` splits its ``k_run``.
    ``bobs`` is the observation of ``bstate`` (computed when not given).
    """
    steps = config.max_steps if steps is None else steps
    if bobs is None:
        bobs = observe(config, bstate, bparams)
    if key is not None and cfg.noise > 0:
        keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, steps))(key), 0, 1)
    else:
        keys = None

    mask = bstate.agent_mask
    step_motion = jax.vmap(metrics.motion_step, in_axes=(0,) * 7 + (None,))  # over envs

    def body(carry, k):
        s, o, m = carry
        new, o, _, _, info = step(config, s, controller_action(o, bparams, cfg, k), bparams)
        if motion:
            m = step_motion(m, *_per_env(s), *_per_env(new), info["inside"].T, mask.T, config.dt)
        return (new, o, m), info["phi"]

    m0 = jax.vmap(metrics.motion_start)(_per_env(bstate)[0], mask.T) if motion else None
    (bstate, _, m), phi = jax.lax.scan(body, (bstate, bobs, m0), keys, length=steps)
    if not motion:
        return bstate, phi
    return bstate, phi, metrics.motion_means(m, jnp.sum(mask, axis=0), steps)
