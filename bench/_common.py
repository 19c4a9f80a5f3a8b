"""Shared helpers for the benchmarks: timing and a NumPy reference environment.

* :func:`time_call2`: median wall and process-CPU seconds per call (env_throughput, scaling).
* :class:`NumpyCoverage` re-implements ``CoverageEnv.step`` + ``controller_action`` in NumPy
  with the same maths (boundary projection onto every edge + argmin, crossing-number parity,
  stable argsort of the relative positions, potentials, reward). It works on arrays with any
  leading batch shape: ``(A, ...)`` for one environment (vectorised over agents, the usual
  gym-style reference, stepped in a Python loop over environments) or ``(B, A, ...)`` for a
  fully batched NumPy step.

``bench/env_throughput.py`` times it as the ``numpy`` rows; the batch-minor JAX kernel is
:mod:`jaxcover.batched`.
"""

from __future__ import annotations

import time

import jax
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
        """Nearest boundary point (..., A, 2), strict-inside flag (..., A) and the nearest
        edge's outward unit normal (..., A, 2) (counter-clockwise vertices)."""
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
        e = self.ab[k]  # (..., A, 2)
        normal = np.stack([e[..., 1], -e[..., 0]], axis=-1) / np.sqrt(self.ab2[k])[..., None]
        return qk, odd, normal

    def observe(self, pos, vel):
        q, odd, normal = self.features(pos)
        d = pos - q
        dist = np.sqrt(np.sum(d * d, axis=-1))
        # As jaxcover.geometry: within float32 rounding of an edge counts as on the boundary.
        mag = np.maximum(np.max(np.abs(pos), axis=-1), np.max(np.abs(q), axis=-1))
        on_boundary = dist <= 1e-6 * mag
        inside = odd & ~on_boundary
        ind = np.where(inside, -1.0, 1.0).astype(self.dtype)
        # on the boundary: the outward normal, as jaxcover.geometry
        safe = np.where(on_boundary, 1.0, dist)[..., None]
        unit = np.where(on_boundary[..., None], normal, d / safe)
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
