"""A target-assignment planner: a faster expert for behaviour cloning (beyond the paper).

The classical controller (eqn:fi) settles into whichever local minimum of Phi its start line
leads to, often one above the 0.15 threshold; imitating it caps the actor at the controller.
This expert knows the domain's minimum-Phi configuration for n agents (the targets, from
:func:`jaxcover.subcover.min_potential`) and, at every step, from the agents' current positions
(all observable: each agent sees its own position and the others' relative positions):

1. assigns agents to targets: agents and targets matched by rank in x, then improved by
   ``sweeps * A`` steps of the best pairwise swap of the cost |p_i - t_j|^4 (a step where no
   swap helps changes nothing, so this ends in a 2-opt local optimum when it converges in that
   many steps; the cost is close to the bottleneck one, the farthest trip);
2. tracks the target with near-bang-bang rest-to-rest control,
   a = sat_amax(k (v_ref - v)),  v_ref = e/|e| min(v_max, sqrt(2 alpha a_max |e|)),  e = t - p;
3. hands over to the controller within ``blend`` metres of the target: there both descend the
   same Phi, whose local minimum is the target configuration itself.

The targets are looked up in a :class:`TargetTable` by the domain's signature (first vertex,
mean squared vertex radius, vertex count) and the agent count, so one jit-compiled expert serves
a batch of mixed tasks. A (domain, n) pair missing from the table (an unseen domain, an agent
count without targets) gets the classical controller's action.
``python eval.py --policy planner`` evaluates it beside the controller.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxcover import subcover
from jaxcover.config import PlannerConfig, TrainConfig
from jaxcover.controller import ControllerConfig, controller_action
from jaxcover.domains import unique_domains
from jaxcover.env import Observation, clip_norm
from jaxcover.geometry import Polygon

SIGNATURE_TOL = 1e-3  # L1 distance below which two signatures name the same domain


@struct.dataclass
class TargetTable:
    signatures: jax.Array  # (D, 4) signature of each domain (polygon_signature)
    targets: jax.Array  # (D, max_agents + 1, max_agents, 2); [d, n, :n] are domain d's n targets
    known: jax.Array  # (D, max_agents + 1) bool: targets exist for (d, n)


def polygon_signature(polygon: Polygon) -> jax.Array:
    """(4,) first vertex, mean squared vertex radius, vertex count: tells the domains of one
    table apart in jit. (The centroid alone does not: generated polygons are all centred at the
    origin.) Independent of the vertex padding."""
    m = polygon.mask
    v = polygon.vertices
    r2 = jnp.sum(jnp.where(m, jnp.sum(v * v, axis=-1), 0.0)) / jnp.sum(m)
    return jnp.concatenate([v[0], r2[None], jnp.sum(m, keepdims=True).astype(v.dtype)])


def make_target_table(pairs, max_agents: int, seed: int = 0) -> TargetTable:
    """Targets for (Domain, n) pairs: each pair's minimum-Phi configuration (host-side)."""
    # e.g. two user files' 'user0', or a user polygon named 'square', are refused
    by_name = {d.name: d for d in unique_domains([d for d, _ in pairs], "planner targets")}
    names = list(by_name)
    sigs = np.stack([np.asarray(polygon_signature(by_name[k].polygon())) for k in names])
    dist = np.abs(sigs[:, None] - sigs[None]).sum(-1) + np.eye(len(names)) * 1e9
    if len(names) > 1 and dist.min() < SIGNATURE_TOL:
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        raise ValueError(
            f"domains {names[i]!r} and {names[j]!r} have the same signature (same first vertex, "
            "radius and vertex count): the planner cannot tell them apart"
        )
    todo = sorted({(d.name, int(n)) for d, n in pairs})
    for _, n in todo:  # before any target is computed
        if not 1 <= n <= max_agents:
            raise ValueError(f"wrong agent count {n}: must be in 1..max_agents={max_agents}")
    table = np.zeros((len(names), max_agents + 1, max_agents, 2), np.float32)
    known = np.zeros((len(names), max_agents + 1), bool)
    for name, n in todo:
        key = jax.random.fold_in(jax.random.PRNGKey(seed), n)
        _, pos = subcover.min_potential(by_name[name].polygon(), n, key, return_positions=True)
        table[names.index(name), n, :n] = pos
        known[names.index(name), n] = True
    return TargetTable(
        signatures=jnp.asarray(sigs), targets=jnp.asarray(table), known=jnp.asarray(known)
    )


def assignment(pos, targets, mask, sweeps: int = 3, perm=None):
    """perm (A,): real agent i goes to targets[perm[i]]; padded agents keep padded slots.

    Rank matching in x (or the given ``perm``), then ``sweeps * A`` best-pairwise-swap steps on
    |p_i - t_j|^4. Real agents and targets are the first n slots (the env's agent mask).
    """
    a = pos.shape[0]
    big = jnp.asarray(1e9, pos.dtype)
    if perm is None:
        rank = jnp.argsort(jnp.argsort(jnp.where(mask, pos[:, 0], big)))
        perm = jnp.argsort(jnp.where(mask, targets[:, 0], big))[rank]
    d2 = jnp.sum(jnp.square(pos[:, None, :] - targets[None, :, :]), axis=-1)
    cost = jnp.where(
        mask[:, None] & mask[None, :],
        d2 * d2,
        jnp.where(mask[:, None] | mask[None, :], big, 0.0),
    )

    def body(perm, _):
        cs = cost[:, perm]  # cs[i, k]: agent i on agent k's target
        cur = jnp.diagonal(cs)
        gain = cs + cs.T - cur[:, None] - cur[None, :]
        i, k = jnp.divmod(jnp.argmin(gain), a)
        swapped = perm.at[i].set(perm[k]).at[k].set(perm[i])
        return jnp.where(gain[i, k] < -1e-9 * (1.0 + cur[i] + cur[k]), swapped, perm), None

    perm, _ = jax.lax.scan(body, perm, None, length=sweeps * a)
    return perm


def tracking_action(e, vel, v_max, a_max, gain, alpha, settle: float = 0.0):
    """Near-bang-bang rest-to-rest tracking of offsets e = target - p (A, 2):
    a = sat_amax(k (v_ref - v)), v_ref = e/|e| min(v_max, sqrt(2 alpha a_max |e|)).

    With ``settle`` = s > 0 also v_ref <= s |e|: near the target the sqrt profile's infinite
    slope makes a sampled loop (dt = 0.1 s) chatter around it by a few mm; the linear profile
    there settles exponentially at rate s (with k = 8, s = 6: damping 0.58).
    Returns (accelerations (A, 2), distances |e| (A, 1))."""
    dist = jnp.sqrt(jnp.sum(e * e, axis=-1, keepdims=True) + 1e-12)
    speed = jnp.minimum(v_max, jnp.sqrt(2.0 * alpha * a_max * dist))
    if settle > 0:
        speed = jnp.minimum(speed, settle * dist)
    return clip_norm(gain * (e / dist * speed - vel), a_max), dist


def planner_action(
    obs: Observation,
    params,
    table: TargetTable,
    cfg: PlannerConfig,
    ctrl: ControllerConfig,
):
    """The expert's (A, 2) accelerations for one environment (module docstring)."""
    p, v, mask = obs.own[:, 0:2], obs.own[:, 2:4], obs.agent_mask
    diff = jnp.sum(jnp.abs(table.signatures - polygon_signature(params.polygon)), axis=-1)
    d_idx = jnp.argmin(diff)
    if p.shape[0] > table.targets.shape[2]:
        raise ValueError(
            f"wrong agent count: the env pads to {p.shape[0]} agents, the planner's target "
            f"table to {table.targets.shape[2]} (make_target_table's max_agents)"
        )
    t = table.targets[d_idx, params.n_agents, : p.shape[0]]  # real targets are the first n
    known = (diff[d_idx] < SIGNATURE_TOL) & table.known[d_idx, params.n_agents]
    e = t[assignment(p, t, mask, cfg.sweeps)] - p
    a_plan, dist = tracking_action(e, v, params.v_max, params.a_max, cfg.gain, cfg.alpha)
    w = jnp.where(known, jnp.clip(dist / cfg.blend, 0.0, 1.0), 0.0)
    a = w * a_plan + (1.0 - w) * controller_action(obs, params, ctrl)
    return jnp.where(mask[:, None], clip_norm(a, params.a_max), 0.0)


def make_planner_expert(table: TargetTable, cfg: PlannerConfig, ctrl: ControllerConfig):
    """``expert(obs, params) -> action``, the form :func:`jaxcover.bc.pretrain` takes."""
    return lambda obs, params: planner_action(obs, params, table, cfg, ctrl)


def make_planner_policy(table: TargetTable, cfg: PlannerConfig, ctrl: ControllerConfig):
    """The expert as ``policy(key, obs, params) -> action`` (rollouts, evaluation)."""
    expert = make_planner_expert(table, cfg, ctrl)
    return lambda key, obs, params: expert(obs, params)


def make_bc_expert(config: TrainConfig, bc_pairs):
    """The demonstrator of ``bc.expert`` as ``expert(obs, params) -> action``, or None for the
    plain classical controller (:func:`jaxcover.bc.pretrain`'s default). ``bc_pairs``: the
    (domain, n) pairs that get trajectories (the planner's targets are computed for them, on
    the host)."""
    if config.bc.expert != "planner":
        return None
    table = make_target_table(bc_pairs, config.env.max_agents, config.planner.seed)
    return make_planner_expert(table, config.planner, config.controller)
