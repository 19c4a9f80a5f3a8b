"""Shared helpers for the benchmarks: timing, a NumPy reference environment, and a JAX prototype.

* :class:`NumpyCoverage` re-implements ``CoverageEnv.step`` + ``controller_action`` in NumPy
  with the same maths (boundary projection onto every edge + argmin, crossing-number parity,
  stable argsort of the relative positions, potentials, reward). It works on arrays with any
  leading batch shape: ``(A, ...)`` for one environment (vectorised over agents, the usual
  gym-style reference, stepped in a Python loop over environments) or ``(B, A, ...)`` for a
  fully batched NumPy step.
* :func:`proto_rollout` is a prototype of a faster JAX environment step (same outputs as
  ``CoverageEnv.step`` with the controller in the loop, checked in :func:`check_proto`). It differs
  from ``jaxcover.env`` / ``jaxcover.geometry`` in three ways, each measured by
  ``bench/env_throughput.py --profile``:

  1. batch-minor layout: every array is ``(agents, ..., batch)`` with the batch as the fastest
     axis, so each fused elementwise loop vectorises over environments (the vmapped env has
     minor axes of length 2, 9 or 24, which XLA:CPU vectorises poorly);
  2. the boundary query is an unrolled running minimum over the (static) edges, carrying the best
     squared distance and nearest point, instead of a vmap over edges + argmin + gather, and the
     crossing test uses precomputed per-edge reciprocals instead of a division per (agent, edge);
  3. the descending sort of the relative positions is a Batcher sorting network (19 comparators
     for 8 others) with an index tie-break, so it reproduces ``argsort(..., stable=True)``
     exactly, instead of ``argsort`` + ``take_along_axis``.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------


def time_call2(fn, *args, min_time: float = 0.3, max_reps: int = 50) -> tuple[float, float]:
    """Median (wall seconds, process CPU seconds) per call of ``fn(*args)`` after one warm-up
    (compile) call.

    ``fn`` must return something ``jax.block_until_ready`` accepts (NumPy arrays pass through).
    Repeats until ``min_time`` seconds have been spent (at least 3 calls) or ``max_reps`` calls.
    The CPU time counts every thread of this process; for single-threaded work on a shared
    machine it is close to the wall time the call would take on an idle one.
    """
    jax.block_until_ready(fn(*args))
    walls, cpus = [], []
    t_start = time.perf_counter()
    while len(walls) < max_reps and (time.perf_counter() - t_start < min_time or len(walls) < 3):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(*args))
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return float(np.median(walls)), float(np.median(cpus))


def time_call(fn, *args, min_time: float = 0.3, max_reps: int = 50) -> float:
    """Median wall seconds per call (see :func:`time_call2`)."""
    return time_call2(fn, *args, min_time=min_time, max_reps=max_reps)[0]


# --------------------------------------------------------------------------------------------
# NumPy reference
# --------------------------------------------------------------------------------------------


def _np_clip_norm(x, max_norm):
    n = np.sqrt(np.sum(x * x, axis=-1, keepdims=True))
    return x * np.minimum(1.0, max_norm / np.maximum(n, 1e-12))


class NumpyCoverage:
    """``CoverageEnv`` (paper reward, paper direction) + classical controller in NumPy.

    ``vertices`` (V, 2) padded like :class:`jaxcover.geometry.Polygon`; agents padded to
    ``max_agents`` with the first ``n_agents`` real. All arrays float32 by default.
    """

    def __init__(
        self,
        vertices,
        n_agents,
        max_agents,
        l_d,
        penalty,
        dt=0.1,
        v_max=5.0,
        a_max=3.0,
        c=0.5,
        a_h=1.0,
        a_i=1.0,
        dtype=np.float32,
    ):
        self.dtype = dtype
        self.a = np.asarray(vertices, dtype)
        self.b = np.roll(self.a, -1, axis=0)
        self.ab = self.b - self.a
        self.ab2 = np.maximum(np.sum(self.ab * self.ab, axis=-1), 1e-12).astype(dtype)
        self.mask = np.arange(max_agents) < n_agents
        self.pmask = self.mask[:, None] & self.mask[None, :] & ~np.eye(max_agents, dtype=bool)
        self.l_d, self.penalty, self.dt = dtype(l_d), dtype(penalty), dtype(dt)
        self.v_max, self.a_max = dtype(v_max), dtype(a_max)
        self.c, self.a_h, self.a_i = dtype(c), dtype(a_h), dtype(a_i)

    def features(self, pos):
        """Nearest boundary point (..., A, 2) and strict-inside flag (..., A)."""
        rel = pos[..., :, None, :] - self.a  # (..., A, V, 2)
        t = np.clip(np.sum(rel * self.ab, axis=-1) / self.ab2, 0.0, 1.0)
        q = self.a + t[..., None] * self.ab
        d2 = np.sum((q - pos[..., :, None, :]) ** 2, axis=-1)
        k = np.argmin(d2, axis=-1)
        qk = np.take_along_axis(q, k[..., None, None], axis=-2)[..., 0, :]
        py, px = pos[..., 1:2], pos[..., 0:1]
        ay, by = self.a[:, 1], self.b[:, 1]
        straddle = (ay > py) != (by > py)
        dy = np.where(straddle, by - ay, 1.0)
        x_int = self.a[:, 0] + (py - ay) * (self.b[:, 0] - self.a[:, 0]) / dy
        odd = np.sum(straddle & (px < x_int), axis=-1) % 2 == 1
        return qk, odd

    def observe(self, pos, vel):
        q, odd = self.features(pos)
        d = pos - q
        dist = np.sqrt(np.sum(d * d, axis=-1))
        # As jaxcover.geometry: within float32 rounding of an edge counts as on the boundary.
        inside = odd & ~(dist <= 1e-6 * (1.0 + np.max(np.abs(pos), axis=-1)))
        ind = np.where(inside, -1.0, 1.0).astype(self.dtype)
        unit = d / np.where(dist > 0, dist, 1.0)[..., None]
        own = np.concatenate([pos, vel, unit, dist[..., None], ind[..., None]], axis=-1)
        own = np.where(self.mask[:, None], own, 0.0).astype(self.dtype)
        # Sorted relative positions, descending norm, invalid first (stable), self dropped.
        rel = pos[..., :, None, :] - pos[..., None, :, :]
        key = np.where(self.pmask, np.sum(rel * rel, axis=-1), np.inf)
        order = np.argsort(-key, axis=-1, kind="stable")[..., 1:]
        others = np.take_along_axis(rel, order[..., None], axis=-2)
        omask = np.take_along_axis(np.broadcast_to(self.pmask, key.shape), order, axis=-1)
        others = np.where(omask[..., None], others, 0.0).astype(self.dtype)
        return own, others, omask, inside, ind * dist

    def controller(self, own, others, omask):
        vel, unit, dist, ind = own[..., 2:4], own[..., 4:6], own[..., 6], own[..., 7]
        signed = ind * dist
        normal = ind[..., None] * unit
        f_h = -self.a_h * np.maximum(signed + 0.5 * self.l_d, 0.0)[..., None] * normal
        r = np.sqrt(np.sum(others * others, axis=-1))
        coef = np.where(omask, np.maximum(self.l_d - r, 0.0) / np.maximum(r, 1e-9), 0.0)
        f_i = self.a_i * np.sum(coef[..., None] * others, axis=-2)
        a = _np_clip_norm(f_h + f_i - self.c * vel, self.a_max)
        return np.where(self.mask[:, None], a, 0.0).astype(self.dtype)

    def reset(self, pos):
        pos = np.where(self.mask[:, None], np.asarray(pos, self.dtype), 0.0).astype(self.dtype)
        vel = np.zeros_like(pos)
        own, others, omask, _, _ = self.observe(pos, vel)
        return pos, vel, own, others, omask

    def step(self, pos, vel, action):
        """One env step; returns (pos, vel, own, others, omask, reward, phi)."""
        a = np.where(self.mask[:, None], _np_clip_norm(action, self.a_max), 0.0)
        v_new = _np_clip_norm(vel + a * self.dt, self.v_max)
        p_new = (pos + 0.5 * (vel + v_new) * self.dt).astype(self.dtype)
        v_new = v_new.astype(self.dtype)
        own, others, omask, inside, signed = self.observe(p_new, v_new)
        r = np.sqrt(np.sum(others * others, axis=-1))
        ui = np.where(omask, 0.5 * np.maximum(self.l_d - r, 0.0) ** 2, 0.0)
        phi_i = 2.0 * 0.5 * np.maximum(signed + 0.5 * self.l_d, 0.0) ** 2 + np.sum(ui, axis=-1)
        phi_i = np.where(self.mask, phi_i, 0.0)
        reward = np.where(self.mask, np.where(inside, -phi_i, -self.penalty), 0.0)
        return p_new, v_new, own, others, omask, reward, np.sum(phi_i, axis=-1)

    def run(self, pos, vel, own, others, omask, steps):
        """``steps`` controller-in-the-loop steps (any leading batch shape)."""
        phi = None
        for _ in range(steps):
            act = self.controller(own, others, omask)
            pos, vel, own, others, omask, _, phi = self.step(pos, vel, act)
        return pos, vel, own, others, omask, phi

    def run_loop(self, states, steps):
        """Python loop over environments, each stepped with (A, ...) arrays."""
        return [self.run(*s, steps) for s in states]


# --------------------------------------------------------------------------------------------
# JAX prototype: batch-minor layout, running-min boundary query, sorting network
# --------------------------------------------------------------------------------------------


def batcher_pairs(n: int) -> list[tuple[int, int]]:
    """Comparators of Batcher's odd-even merge sort for n inputs (pruned from a power of 2)."""
    p2 = 1
    while p2 < n:
        p2 *= 2
    pairs = []
    p = 1
    while p < p2:
        k = p
        while k >= 1:
            for j in range(k % p, p2 - k, 2 * k):
                for i in range(min(k, p2 - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return [(a, b) for a, b in pairs if b < n]


def _clip_norm2(x, y, max_norm):
    n2 = x * x + y * y
    n = jnp.where(n2 > 0, jnp.sqrt(jnp.where(n2 > 0, n2, 1.0)), 0.0)
    s = jnp.minimum(1.0, max_norm / jnp.maximum(n, 1e-12))
    return x * s, y * s


def edge_table(vertices):
    """Per-edge constants of a padded polygon (V, 2): a, ab, 1/|ab|^2, 1/ab_y (0 for flat)."""
    a = jnp.asarray(vertices, jnp.float32)
    b = jnp.roll(a, -1, axis=0)
    ab = b - a
    inv_len2 = 1.0 / jnp.maximum(jnp.sum(ab * ab, axis=-1), 1e-12)
    inv_dy = 1.0 / jnp.where(ab[:, 1] != 0, ab[:, 1], 1.0)
    return dict(ax=a[:, 0], ay=a[:, 1], bx=b[:, 0], by=b[:, 1], abx=ab[:, 0], aby=ab[:, 1],
                inv_len2=inv_len2, inv_dy=inv_dy)  # fmt: skip


def proto_boundary(edges, px, py):
    """Nearest boundary point and crossing parity for points px, py (any shape), unrolled."""
    n_edges = edges["ax"].shape[0]
    best = jnp.full(px.shape, jnp.inf, px.dtype)
    qx = jnp.zeros_like(px)
    qy = jnp.zeros_like(px)
    odd = jnp.zeros(px.shape, bool)
    for e in range(n_edges):
        ax, ay, abx, aby = edges["ax"][e], edges["ay"][e], edges["abx"][e], edges["aby"][e]
        dx, dy = px - ax, py - ay
        t = jnp.clip((dx * abx + dy * aby) * edges["inv_len2"][e], 0.0, 1.0)
        cx, cy = ax + t * abx, ay + t * aby
        d2 = (px - cx) ** 2 + (py - cy) ** 2
        better = d2 < best  # strict: first minimum wins, like argmin
        best = jnp.where(better, d2, best)
        qx = jnp.where(better, cx, qx)
        qy = jnp.where(better, cy, qy)
        straddle = (ay > py) != (edges["by"][e] > py)
        x_int = ax + dy * abx * edges["inv_dy"][e]
        odd = odd ^ (straddle & (px < x_int))
    return qx, qy, best, odd


def proto_sort(px, py, mask, tie_break: bool = True):
    """Relative positions p_i - p_j of the others, descending norm, invalid first.

    px, py, mask: (A, B). Returns ox, oy, omask of shape (A, A-1, B), identical to
    ``jaxcover.env.sort_others`` (with ``tie_break``; without it, equal norms may come out in a
    different order).
    """
    a = px.shape[0]
    rows = np.arange(a)[:, None]
    slots = np.arange(a - 1)[None, :]
    j_of = np.where(slots < rows, slots, slots + 1)  # (A, A-1) static: slot -> other agent
    ox = px[:, None, :] - px[j_of]  # (A, A-1, B)
    oy = py[:, None, :] - py[j_of]
    valid = mask[:, None, :] & mask[j_of]
    key = jnp.where(valid, ox * ox + oy * oy, jnp.inf)
    cols = {
        "k": [key[:, s] for s in range(a - 1)],
        "x": [ox[:, s] for s in range(a - 1)],
        "y": [oy[:, s] for s in range(a - 1)],
        "m": [valid[:, s] for s in range(a - 1)],
        "i": [jnp.broadcast_to(jnp.asarray(j_of[:, s, None], jnp.int32), px.shape)
              for s in range(a - 1)],
    }  # fmt: skip
    for lo, hi in batcher_pairs(a - 1):
        k_lo, k_hi = cols["k"][lo], cols["k"][hi]
        swap = k_hi > k_lo  # hi should come first (descending)
        if tie_break:
            swap = swap | ((k_hi == k_lo) & (cols["i"][hi] < cols["i"][lo]))
        for name in cols if tie_break else ("k", "x", "y", "m"):
            u, v = cols[name][lo], cols[name][hi]
            cols[name][lo] = jnp.where(swap, v, u)
            cols[name][hi] = jnp.where(swap, u, v)
    om = jnp.stack(cols["m"], axis=1)
    ox = jnp.where(om, jnp.stack(cols["x"], axis=1), 0.0)
    oy = jnp.where(om, jnp.stack(cols["y"], axis=1), 0.0)
    return ox, oy, om


def proto_observe(edges, px, py, vx, vy, mask, tie_break=True):
    qx, qy, d2, odd = proto_boundary(edges, px, py)
    dxx, dyy = px - qx, py - qy
    dist = jnp.where(d2 > 0, jnp.sqrt(jnp.where(d2 > 0, d2, 1.0)), 0.0)
    inside = odd & ~(dist <= 1e-6 * (1.0 + jnp.maximum(jnp.abs(px), jnp.abs(py))))
    ind = jnp.where(inside, -1.0, 1.0)
    inv = 1.0 / jnp.where(dist > 0, dist, 1.0)
    z = lambda x: jnp.where(mask, x, 0.0)
    own = (z(px), z(py), z(vx), z(vy), z(dxx * inv), z(dyy * inv), z(dist), z(ind))
    ox, oy, om = proto_sort(px, py, mask, tie_break)
    return own, (ox, oy, om), inside, ind * dist


def proto_controller(own, others, mask, l_d, a_max, c=0.5, a_h=1.0, a_i=1.0):
    _, _, vx, vy, ux, uy, dist, ind = own
    ox, oy, om = others
    signed = ind * dist
    g = -a_h * jax.nn.relu(signed + 0.5 * l_d) * ind
    r2 = ox * ox + oy * oy
    r = jnp.where(r2 > 0, jnp.sqrt(jnp.where(r2 > 0, r2, 1.0)), 0.0)
    coef = jnp.where(om, jax.nn.relu(l_d - r) / jnp.maximum(r, 1e-9), 0.0)
    fx = g * ux + a_i * jnp.sum(coef * ox, axis=1) - c * vx
    fy = g * uy + a_i * jnp.sum(coef * oy, axis=1) - c * vy
    fx, fy = _clip_norm2(fx, fy, a_max)
    return jnp.where(mask, fx, 0.0), jnp.where(mask, fy, 0.0)


def proto_step(edges, state, obs, mask, l_d, penalty, a_max, v_max, dt=0.1, tie_break=True):
    """``CoverageEnv.step`` with the controller's action, batch-minor (A, B) arrays."""
    px, py, vx, vy = state
    own, others = obs
    axx, ayy = proto_controller(own, others, mask, l_d, a_max)
    axx, ayy = _clip_norm2(axx, ayy, a_max)  # the env clips again, as env.dynamics does
    axx, ayy = jnp.where(mask, axx, 0.0), jnp.where(mask, ayy, 0.0)
    nvx, nvy = _clip_norm2(vx + axx * dt, vy + ayy * dt, v_max)
    px, py = px + 0.5 * (vx + nvx) * dt, py + 0.5 * (vy + nvy) * dt
    own, others, inside, signed = proto_observe(edges, px, py, nvx, nvy, mask, tie_break)
    ox, oy, om = others
    r2 = ox * ox + oy * oy
    r = jnp.where(r2 > 0, jnp.sqrt(jnp.where(r2 > 0, r2, 1.0)), 0.0)
    ui = jnp.where(om, 0.5 * jnp.square(jax.nn.relu(l_d - r)), 0.0)
    phi_i = jnp.square(jax.nn.relu(signed + 0.5 * l_d)) + jnp.sum(ui, axis=1)
    phi_i = jnp.where(mask, phi_i, 0.0)
    reward = jnp.where(mask, jnp.where(inside, -phi_i, -penalty), 0.0)
    return (px, py, nvx, nvy), (own, others), reward, jnp.sum(phi_i, axis=0)


def proto_rollout(edges, pos, mask, l_d, penalty, a_max, v_max, steps, tie_break=True):
    """``steps`` controller-in-the-loop steps from rest at ``pos`` (B, A, 2).

    Returns the final positions (B, A, 2) and Phi (steps, B). Call under ``jax.jit``.
    """
    px, py = pos[..., 0].T, pos[..., 1].T
    m = jnp.broadcast_to(mask[:, None], px.shape)
    vx, vy = jnp.zeros_like(px), jnp.zeros_like(py)
    obs = proto_observe(edges, px, py, vx, vy, m, tie_break)[:2]

    def body(carry, _):
        state, obs = carry
        state, obs, _, phi = proto_step(
            edges, state, obs, m, l_d, penalty, a_max, v_max, tie_break=tie_break
        )
        return (state, obs), phi

    (state, _), phi = jax.lax.scan(body, ((px, py, vx, vy), obs), None, length=steps)
    return jnp.stack([state[0].T, state[1].T], axis=-1), phi


def to_env_layout(state, obs):
    """Batch-minor prototype state/obs -> the env's (B, A, ...) arrays (pos, vel, own, others,
    others_mask)."""
    px, py, vx, vy = state
    own, (ox, oy, om) = obs
    pos = jnp.stack([px.T, py.T], axis=-1)
    vel = jnp.stack([vx.T, vy.T], axis=-1)
    own = jnp.stack([f.T for f in own], axis=-1)  # (B, A, 8)
    others = jnp.stack([jnp.moveaxis(ox, -1, 0), jnp.moveaxis(oy, -1, 0)], axis=-1)
    return pos, vel, own, others, jnp.moveaxis(om, -1, 0)


def from_env_layout(pos, vel, own, others, omask):
    state = (pos[..., 0].T, pos[..., 1].T, vel[..., 0].T, vel[..., 1].T)
    own_t = tuple(own[..., k].T for k in range(own.shape[-1]))
    oth = (jnp.moveaxis(others[..., 0], 0, -1), jnp.moveaxis(others[..., 1], 0, -1),
           jnp.moveaxis(omask, 0, -1))  # fmt: skip
    return state, (own_t, oth)


def proto_rollout_env_layout(edges, pos, mask, l_d, penalty, a_max, v_max, steps):
    """Like :func:`proto_rollout`, but state and observation are carried between steps in the
    env's (B, A, ...) layout, transposed to batch-minor and back inside every step: the cost of a
    drop-in batched ``step`` that keeps ``jaxcover.env``'s array layout."""
    px, py = pos[..., 0].T, pos[..., 1].T
    m = jnp.broadcast_to(mask[:, None], px.shape)
    z = jnp.zeros_like(px)
    obs = proto_observe(edges, px, py, z, z, m)[:2]
    carry = to_env_layout((px, py, z, z), obs)

    def body(carry, _):
        state, obs = from_env_layout(*carry)
        state, obs, _, phi = proto_step(edges, state, obs, m, l_d, penalty, a_max, v_max)
        return to_env_layout(state, obs), phi

    carry, phi = jax.lax.scan(body, carry, None, length=steps)
    return carry[0], phi
