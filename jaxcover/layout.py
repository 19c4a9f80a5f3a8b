"""Count-general target layouts: Lloyd's algorithm, then descent of Phi (beyond the paper).

The planner expert (:mod:`jaxcover.planner`) knows each training pair's minimum-Phi
configuration from a multi-start search; at an agent count or a polygon without such a table it
knows nothing. A centroidal Voronoi layout exists for any n and any polygon and needs no search:
from the agents' start positions,

1. Lloyd's algorithm, from the start positions plus fixed offsets of ``jitter`` l_d (generators
   on one line would stay on it): ``lloyd_iters`` times, every agent moves to the centroid of its Voronoi
   cell in the polygon (cells estimated on a ``grid`` x ``grid`` lattice over the polygon's
   bounding box, points outside weighted 0; an agent whose cell is empty jumps to the nearest
   inside point);
2. ``descent_steps`` of Adam on Phi (eqn:energy-total) from there, as in
   :func:`jaxcover.subcover.min_potential` (the local minimum of that basin);
   (with ``restarts`` > 1, steps 1-2 run from up to as many fixed offset draws, the first
   being restarts = 1's: a small search from the episode's own start, still without any
   per-pair table. ``select="first"`` keeps the first usable layout in draw order and draws no
   more; ``"lowest"`` draws all and keeps the lowest Phi. Both find a usable layout on exactly
   the same episodes; "first" costs ~1 draw where the first one is usable);
3. agents assigned to the layout's points: Lloyd's own pairing (agent i generated point i),
   improved by :func:`jaxcover.planner.assignment`'s pairwise swaps.

The result is a :class:`Plan`: the targets, and whether the layout is an l_d-subcover candidate
(Phi below the success threshold less ``margin``). It is a function of the start configuration
and the polygon only, so every agent can compute the same plan from its first observation.
:class:`PlannedPolicy` turns it into a policy: where the plan is usable, the action becomes the
tracking law toward the agent's target (:func:`jaxcover.planner.tracking_action`, with a linear
``settle`` profile at the end so that the sampled loop comes to rest on the target); elsewhere
the wrapped policy acts unchanged. An actor trained with ``network.obs_plan`` reads its offset
to its target instead. The settings are the ``layout`` section of the config
(:class:`jaxcover.config.TrainConfig`), recorded in every policy file.
:func:`plan_batch` plans a batch of episodes host-side, drawing restarts only where needed.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxcover import geometry, parallel
from jaxcover.config import LayoutConfig
from jaxcover.env import EnvParams
from jaxcover.networks import make_actor_policy
from jaxcover.planner import assignment, tracking_action
from jaxcover.subcover import descend


@struct.dataclass
class Plan:
    targets: jax.Array  # (A, 2): agent i's target (padded agents: their own position)
    phi: jax.Array  # () Phi of the layout
    usable: jax.Array  # () bool: phi below the success threshold less the margin
    restart: jax.Array | int = 0  # () index of the offset draw kept


def lattice(polygon: geometry.Polygon, grid: int):
    """(grid^2, 2) points over the polygon's bounding box and (grid^2,) weights: 1 inside."""
    verts = polygon.vertices  # padding repeats vertex 0: min/max unaffected
    lo, hi = jnp.min(verts, axis=0), jnp.max(verts, axis=0)
    u = (jnp.arange(grid, dtype=verts.dtype) + 0.5) / grid
    gx, gy = jnp.meshgrid(lo[0] + u * (hi[0] - lo[0]), lo[1] + u * (hi[1] - lo[1]))
    pts = jnp.stack([gx.ravel(), gy.ravel()], axis=-1)
    return pts, geometry.contains(polygon, pts).astype(verts.dtype)


def lloyd(pos, agent_mask, points, weights, iters: int):
    """``iters`` Lloyd steps: each real agent to the weighted centroid of the points nearest to
    it among the real agents; padded agents stay.

    One pass over the points per agent (a running nearest-agent minimum; first index on ties,
    as ``argmin``) instead of a (points, agents) distance matrix: the same cells, and on a CPU
    2-3x faster, since the matrix and its one-hot owners are memory traffic.
    """
    big = jnp.asarray(1e30, pos.dtype)
    points, weights = jnp.asarray(points), jnp.asarray(weights)
    x, y = points[:, 0], points[:, 1]
    inside = weights > 0
    iota = jnp.arange(x.shape[0], dtype=jnp.int32)

    def first_min(d):  # argmin as two plain min reductions: the same index, ~2x faster on a CPU
        return jnp.min(jnp.where(d == jnp.min(d), iota, x.shape[0]))

    def body(p, _):
        best, owner, nearest = jnp.full_like(x, big), jnp.zeros(x.shape, jnp.int32), []
        for a in range(p.shape[0]):
            d2 = jnp.where(agent_mask[a], jnp.square(x - p[a, 0]) + jnp.square(y - p[a, 1]), big)
            closer = d2 < best
            best, owner = jnp.where(closer, d2, best), jnp.where(closer, a, owner)
            # for an empty cell: the nearest inside point
            nearest.append(points[first_min(jnp.where(inside, d2, big))])
        new = []
        for a in range(p.shape[0]):
            w = jnp.where(owner == a, weights, 0.0)
            mass = jnp.sum(w)
            centroid = jnp.stack([w @ x, w @ y]) / jnp.maximum(mass, 1e-9)
            new.append(jnp.where(mass > 0, centroid, nearest[a]))
        return jnp.where(agent_mask[:, None], jnp.stack(new), p), None

    p, _ = jax.lax.scan(body, pos, None, length=iters)
    return p


def plan_restart(pos0, agent_mask, params: EnvParams, cfg: LayoutConfig, k, lattice_=None):
    """Restart ``k``'s layout (steps 1-2 of the module docstring): (positions (A, 2), Phi).

    Generators on one line keep Voronoi cells that are strips, and Lloyd keeps them on a line
    (the env's start line is nearly one): fixed offsets, draw ``k`` the same in every episode.
    """
    points, weights = lattice(params.polygon, cfg.grid) if lattice_ is None else lattice_
    offsets = jax.random.normal(jax.random.PRNGKey(k), pos0.shape, pos0.dtype)
    start = pos0 + cfg.jitter * params.l_d * offsets
    lay = lloyd(start, agent_mask, points, weights, cfg.lloyd_iters)
    return descend(lay, agent_mask, params, cfg.descent_steps, cfg.lr)


def finish_plan(pos0, agent_mask, layout, phi, restart, cfg: LayoutConfig) -> Plan:
    """Step 3: the chosen layout's points assigned to the agents, from Lloyd's own pairing
    (agent i generated point i) improved by pairwise swaps."""
    perm = assignment(pos0, layout, agent_mask, cfg.sweeps, perm=jnp.arange(pos0.shape[0]))
    targets = jnp.where(agent_mask[:, None], layout[perm], pos0)
    return Plan(targets=targets, phi=phi, usable=phi < cfg.usable_below, restart=restart)


def make_plan(pos0, agent_mask, params: EnvParams, cfg: LayoutConfig) -> Plan:
    """The plan from start positions (A, 2) (module docstring), for one episode.

    :func:`plan_batch` computes the same plans for a batch without running every episode for
    as many restarts as the batch's hardest one (``select="first"`` under ``vmap`` would).
    """
    lat = lattice(params.polygon, cfg.grid)
    one = lambda k: plan_restart(pos0, agent_mask, params, cfg, k, lat)
    if cfg.select == "lowest":
        layouts, phis = jax.lax.map(one, jnp.arange(cfg.restarts))
        best = jnp.argmin(phis)
        layout, phi = layouts[best], phis[best]
    else:  # restarts in draw order until one is usable; if none is, the lowest Phi

        def body(carry):
            k, kept, lay_kept, phi_kept = carry
            lay, phi = one(k)
            better = phi < phi_kept
            keep = lambda new, old: jnp.where(better, new, old)
            return k + 1, keep(k, kept), keep(lay, lay_kept), keep(phi, phi_kept)

        cond = lambda c: (c[0] < cfg.restarts) & (c[3] >= cfg.usable_below)
        k0 = jnp.zeros((), jnp.int32)
        init = (k0, k0, pos0, jnp.asarray(jnp.inf, pos0.dtype))
        _, best, layout, phi = jax.lax.while_loop(cond, body, init)
    return finish_plan(pos0, agent_mask, layout, phi, best, cfg)


@functools.lru_cache(maxsize=8)
def _batch_fns(cfg: LayoutConfig, mesh=None):
    """jit-compiled (lattices of polygons, restarts on gathered lanes, finish over the batch) for
    one config, the lanes split over ``mesh``'s devices if given."""
    split = lambda fn: parallel.split_gathered(jax.vmap(fn), mesh)
    # the lanes' own inputs (gathered on the host): one program per chunk shape, whatever
    # the batch size
    lanes = split(lambda p, m, prm, lat, k: plan_restart(p, m, prm, cfg, k, lat))
    return (
        jax.jit(jax.vmap(lambda poly: lattice(poly, cfg.grid))),
        jax.jit(lanes),
        jax.jit(split(lambda p, m, lay, phi, k: finish_plan(p, m, lay, phi, k, cfg))),
        jax.jit(split(lambda p, m, prm: make_plan(p, m, prm, cfg))),
    )


def plan_batch(
    pos0, agent_mask, params: EnvParams, cfg: LayoutConfig, chunk: int = 256, mesh=None
) -> Plan:
    """``vmap(make_plan)`` over a batch of episodes (leading axes), computed host-side in
    fixed-size chunks of (episode, restart) lanes: only the episodes still without a usable
    layout draw further restarts. While fewer than ``chunk`` episodes remain, each takes several
    of its next draws at once (lanes that would idle otherwise; draws after its first usable
    one are discarded). Every draw is a pure function of the episode and its index, so
    ``chunk`` changes the plans only by float rounding: on a multi-threaded CPU device batch
    shapes round differently (on Table 1's 1000 n = 7 start lines, chunks of 256 and 512 kept
    the same usable plans and restarts, but 31 assignments differed: a flat Phi = 0 layout moved
    by ~1 mm sends the swap search to another local optimum of nearly the same cost). One
    compile per batch shape and config. With ``select="lowest"`` every episode draws every
    restart, so the batch is one vmapped :func:`make_plan` instead (``chunk`` unused). ``mesh``
    (:func:`jaxcover.parallel.make_mesh`; several processes too) splits each chunk over its
    devices. Returns the plans as host (NumPy) arrays.
    """
    if chunk < 1:
        raise ValueError(f"plan_batch needs chunk >= 1, got {chunk}")
    devices = parallel.mesh_size(mesh)
    chunk += -chunk % devices  # lanes split evenly over the devices
    lattice_fn, lanes_fn, finish_fn, whole_fn = _batch_fns(cfg, mesh)
    # host values in, host values out (several processes: every process has the same ones)
    put, get = parallel.host_io(mesh)
    pos0, agent_mask, params = get((pos0, agent_mask, params))
    n, r = pos0.shape[0], cfg.restarts
    # padded (the last episode repeated) to a multiple of the devices
    rows = np.pad(np.arange(n), (0, -n % devices), mode="edge")
    take = lambda x: x[rows]
    if cfg.select == "lowest":  # every episode draws every restart: one vmapped program
        plans = whole_fn(*put((take(pos0), take(agent_mask), jax.tree.map(take, params))))
        return jax.tree.map(lambda x: x[:n], get(plans))
    # one lattice per distinct polygon (a batch holds a few domains), not one per lane
    flat = np.concatenate([np.reshape(x, (n, -1)) for x in jax.tree.leaves(params.polygon)], 1)
    _, first, polygon = np.unique(flat, axis=0, return_index=True, return_inverse=True)
    lattices = get(lattice_fn(*put((jax.tree.map(lambda x: x[first], params.polygon),))))
    polygon = polygon.reshape(-1)
    phis = np.full((n, r), np.inf, np.float32)
    layouts = np.zeros((n, r, *pos0.shape[1:]), np.float32)
    drawn = np.zeros(n, np.int64)  # restarts drawn so far per episode
    done = np.zeros(n, bool)
    while not done.all():
        todo = np.flatnonzero(~done)
        m = max(1, chunk // todo.size)
        count = np.minimum(r, drawn[todo] + m) - drawn[todo]  # draws this round, per episode
        ep = np.repeat(todo, count)
        first = np.repeat(np.cumsum(count) - count, count)  # each episode's first lane
        kk = np.repeat(drawn[todo], count) + np.arange(ep.size) - first
        drawn[todo] += count
        for i in range(0, ep.size, chunk):
            e, k = ep[i : i + chunk], kk[i : i + chunk]
            pad = chunk - e.size  # the last chunk: repeat its last lane
            ee = np.pad(e, (0, pad), mode="edge")
            kk_ = np.pad(k, (0, pad), mode="edge").astype(np.int32)
            lat = jax.tree.map(lambda x, ee=ee: x[polygon[ee]], lattices)
            lane_in = jax.tree.map(lambda x, ee=ee: x[ee], (pos0, agent_mask, params))
            lay, phi = get(lanes_fn(*put((*lane_in, lat, kk_))))
            layouts[e, k] = lay[: e.size]
            phis[e, k] = phi[: e.size]
        done = (drawn >= r) | (phis < cfg.usable_below).any(axis=1)
    # the first usable draw, else the lowest Phi (all were drawn; first index on ties)
    usable = phis < cfg.usable_below
    best = np.where(usable.any(axis=1), np.argmax(usable, axis=1), np.argmin(phis, axis=1))
    best = best[rows].astype(np.int32)
    batch = (take(pos0), take(agent_mask), layouts[rows, best], phis[rows, best], best)
    return jax.tree.map(lambda x: x[:n], get(finish_fn(*put(batch))))


def restarts_drawn(plans: Plan, cfg: LayoutConfig) -> np.ndarray:
    """Per episode, the restarts a plan took: "first" up to the kept one (all of them where none
    was usable), "lowest" always all. Draws ahead that :func:`plan_batch` discards are free
    lanes, not counted."""
    usable, kept = np.asarray(plans.usable), np.asarray(plans.restart)
    if cfg.select == "lowest":
        return np.full(usable.shape, cfg.restarts)
    return np.where(usable, kept + 1, cfg.restarts)


PLAN_MODES = ("switch", "observe")


def plan_features(obs, plan: Plan):
    """(A, 2) each agent's offset to its target, target - p (0 for padded agents): what an
    ``obs_plan`` actor (:class:`jaxcover.networks.NetworkConfig`) reads beside s^i."""
    return jnp.where(obs.agent_mask[:, None], plan.targets - obs.own[:, 0:2], 0.0)


def plan_observing(actor, cfg: LayoutConfig) -> PlannedPolicy:
    """An ``obs_plan`` actor (:func:`jaxcover.networks.make_actor_policy`) as a planned policy:
    each episode planned from its start line with ``cfg`` (the config's ``layout`` section),
    the actor reading its offset to its target."""
    return PlannedPolicy("observe", cfg, actor=actor)


def actor_policy(
    net, actor_params, ctrl_cfg=None, deterministic: bool = True, layout_cfg=None, flat_vmap=False
):
    """A trained actor as a policy (:func:`jaxcover.networks.make_actor_policy`, with its
    ``flat_vmap``), planned (:func:`plan_observing`) with ``layout_cfg``
    (:class:`LayoutConfig`, the config's ``layout`` section) when it reads its layout target
    (``net.obs_plan``)."""
    policy = make_actor_policy(net, actor_params, deterministic, ctrl_cfg, flat_vmap)
    if not net.obs_plan:
        return policy
    if layout_cfg is None:
        raise ValueError(
            "network.obs_plan: the actor reads its layout target; pass layout_cfg, the "
            "config's layout section it was trained with"
        )
    return plan_observing(policy, layout_cfg)


class PlannedPolicy:
    """A policy with a plan made once per episode, at its start.

    ``init_plan(state, params) -> Plan`` is called by :func:`jaxcover.rollout.rollout` after the
    reset, and the policy is then called as ``policy(key, obs, params, plan)``. Modes:

    * ``"switch"``: where the plan is usable, the tracking law toward the agent's target; else
      the wrapped policy's action.
    * ``"observe"``: an actor trained with ``network.obs_plan``, which reads its offset to its
      target (:func:`plan_features`) and acts on every episode, usable plan or not
      (:func:`plan_observing`).
    """

    def __init__(self, mode: str, cfg: LayoutConfig, policy=None, actor=None):
        if mode not in PLAN_MODES:
            raise ValueError(f"unknown plan mode {mode!r}: expected one of {PLAN_MODES}")
        if (mode == "switch") == (policy is None) or (mode != "switch") == (actor is None):
            raise ValueError("plan mode 'switch' wraps a policy, 'observe' an actor")
        self.mode, self.cfg, self.policy, self.actor = mode, cfg, policy, actor

    def init_plan(self, state, params: EnvParams) -> Plan:
        return make_plan(state.pos, state.agent_mask, params, self.cfg)

    def make_plans(self, states, params: EnvParams, chunk: int = 256, mesh=None) -> Plan:
        """``init_plan`` over a batch of start states (:func:`plan_batch`: the same plans)."""
        return plan_batch(states.pos, states.agent_mask, params, self.cfg, chunk, mesh)

    def track(self, key, obs, params: EnvParams, plan: Plan):
        """The tracking law alone, as a planned policy: ``switch``'s action where the plan is
        usable (so an evaluation can run those episodes without the wrapped policy)."""
        return jnp.where(obs.agent_mask[:, None], self.tracking(obs, params, plan), 0.0)

    def tracking(self, obs, params: EnvParams, plan: Plan):
        p, v = obs.own[:, 0:2], obs.own[:, 2:4]
        c = self.cfg
        a, _ = tracking_action(
            plan.targets - p, v, params.v_max, params.a_max, c.gain, c.alpha, c.settle
        )
        return a

    def __call__(self, key, obs, params: EnvParams, plan: Plan):
        if self.mode == "observe":
            return self.actor(key, obs, params, own_extra=plan_features(obs, plan))
        track = self.tracking(obs, params, plan)
        a = jnp.where(plan.usable, track, self.policy(key, obs, params))
        return jnp.where(obs.agent_mask[:, None], a, 0.0)


class WrappedPlanned:
    """A :class:`PlannedPolicy` with every action passed through ``wrap`` (a function of a
    policy ``fn(key, obs, params, *plan)`` returning one, e.g. a noise model or a separation
    layer): the same plans, and ``track``, the fallback ``policy`` and the whole call wrapped
    alike, so an evaluation that runs the parts separately
    (:func:`jaxcover.evaluation.make_episode_fn`) gets the whole call's episodes."""

    def __init__(self, planned, wrap):
        self.mode, self.cfg = planned.mode, planned.cfg
        self.init_plan, self.make_plans = planned.init_plan, planned.make_plans
        self.track = wrap(planned.track)
        self.policy = None if planned.policy is None else wrap(planned.policy)
        self._act = wrap(planned)

    def __call__(self, key, obs, params: EnvParams, plan: Plan):
        return self._act(key, obs, params, plan)


def wrap_policy(policy, wrap):
    """``wrap(policy)``, or for a planned policy a :class:`WrappedPlanned`."""
    if getattr(policy, "init_plan", None) is not None:
        return WrappedPlanned(policy, wrap)
    return wrap(policy)
