"""Environment throughput: env-steps/s with the classical controller in the loop.

One env-step = one step of all agents of one environment (9 agents, a 24-vertex random polygon
from ``jaxcover.domains.random_polygon``). Implementations, all producing the same trajectory
(positions and Phi after 30 steps are compared at start-up and the differences printed; the
step-by-step agreement with the NumPy oracle is asserted in tests/test_env.py, of the
per-env and batch-minor calls in tests/test_batched.py):

* ``jax``: the environment, ``CoverageEnv.reset_batch`` / ``CoverageEnv.step_batch`` (its
  batch-minor layout), with the batch-minor controller ``jaxcover.batched.controller_action``
  in a ``lax.scan`` of ``--steps`` steps, one ``jit``, the one domain's params broadcast over
  the batch (batch-1 params from ``env.batch_params``, as when all environments share a task);
  timed after a warm-up call, with ``block_until_ready``.
* ``jax_perenv_params``: the same with one copy of the params per environment (the general
  case: mixed domains and agent counts in one batch).
* ``jax_vmap``: the per-environment calls, ``CoverageEnv.step`` + ``controller_action``,
  vmapped over the batch (the same kernel with the batch axis first).
* ``jax_sharded`` (only with several devices, e.g. the CPU's cores as
  ``XLA_FLAGS=--xla_force_host_platform_device_count=2``): ``jax`` with the batch split over
  the devices.
* ``numpy``: :class:`NumpyCoverage` below (the env and the controller re-implemented in NumPy)
  vectorised over agents, Python loop over envs.
* ``numpy_batched``: the same NumPy code applied to the whole (B, A, ...) batch at once.

``--profile`` (on by default) times the parts of one step per env under vmap and batch-minor.
The machine's load average is printed, since other work shares the CPU.

    python bench/env_throughput.py [--json PATH] [--steps 100] [--no-profile]
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python bench/env_throughput.py
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxcover import batched, geometry
from jaxcover.controller import ControllerConfig, controller_action
from jaxcover.domains import random_polygon
from jaxcover.env import CoverageEnv, EnvConfig, make_params, sort_others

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


N_AGENTS = 9
JAX_BATCHES = (1, 16, 256, 1024, 4096, 16384)
NUMPY_LOOP_BATCHES = (1, 16, 256)
NUMPY_BATCHED_BATCHES = (1, 16, 256, 1024)
JAX_IMPLS = ["jax", "jax_perenv_params", "jax_vmap"]


def setup(seed: int):
    env = CoverageEnv(EnvConfig(max_agents=N_AGENTS))
    domain = random_polygon(seed, n_vertices=24)
    params = make_params(env.config, domain.polygon(), N_AGENTS)
    return env, domain, params


def make_vmap_rollout(env, params, steps, cfg=ControllerConfig()):
    """The per-environment calls (``env.step``, ``controller_action``) vmapped over the batch:
    ``run(state, obs) -> (final positions (B, A, 2), Phi (B, steps))``."""

    @jax.jit
    def run(state, obs):
        def one(state, obs):
            def body(carry, _):
                state, obs = carry
                action = controller_action(obs, params, cfg)
                state, obs, _, _, info = env.step(state, action, params)
                return (state, obs), info["phi"]

            (state, _), phi = jax.lax.scan(body, (state, obs), None, length=steps)
            return state.pos, phi

        return jax.vmap(one)(state, obs)

    return run


def make_batch_rollout(env, params, steps, per_env=False, cfg=ControllerConfig()):
    """The environment's batch API: ``env.reset_batch`` once (outside the timed call: a rollout
    keeps its state in this layout), then ``env.step_batch`` with the batch-minor controller
    in a scan. ``run(bstate, bobs, bparams) -> (final BatchState, Phi (steps, B))``; params are
    jit arguments, not constants. ``prepare(keys)`` resets ``len(keys)`` environments."""

    @jax.jit
    def run(bstate, bobs, bparams):
        def body(carry, _):
            bstate, bobs = carry
            action = batched.controller_action(bobs, bparams, cfg)
            bstate, bobs, _, _, info = env.step_batch(bstate, action, bparams)
            return (bstate, bobs), info["phi"]

        (bstate, _), phi = jax.lax.scan(body, (bstate, bobs), None, length=steps)
        return bstate, phi

    def prepare(keys):
        b = len(keys)
        batch = lambda n: jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), params)
        bstate, bobs = jax.jit(env.reset_batch)(keys, batch(b))
        return bstate, bobs, env.batch_params(batch(b if per_env else 1))

    return run, prepare


def shard_batch_minor(bstate, bobs, bparams, devices):
    """Split the batch (last) axis of a batch-minor state and observation over ``devices``;
    params replicated (batch-1) or split (per env). The jitted rollout then runs one shard per
    device."""

    mesh = Mesh(np.asarray(devices), ("d",))
    b = bstate.px.shape[-1]

    def put(x):
        split = x.ndim > 0 and x.shape[-1] == b
        spec = PartitionSpec(*([None] * (x.ndim - 1)), "d") if split else PartitionSpec()
        return jax.device_put(x, NamedSharding(mesh, spec))

    return jax.tree.map(put, bstate), jax.tree.map(put, bobs), jax.tree.map(put, bparams)


def numpy_env(params, n_agents, cfg=ControllerConfig()):
    return NumpyCoverage(
        np.asarray(params.polygon.vertices),
        n_agents,
        N_AGENTS,
        float(params.l_d),
        float(params.outside_penalty),
        v_max=float(params.v_max),
        a_max=float(params.a_max),
        c=cfg.c,  # the controller's gains, as the JAX side uses them
        a_h=cfg.a_h,
        a_i=cfg.a_i,
    )


def reset_keys(batch, seed=0):
    return jax.random.split(jax.random.PRNGKey(seed), batch)


def reset_batch(env, params, batch, seed=0):
    """``batch`` per-env resets (vmapped), the library's layout."""
    return jax.vmap(lambda k: env.reset(k, params))(reset_keys(batch, seed))


def check_agreement(seed, steps=30):
    """Max |difference| of positions and Phi after ``steps`` steps: jax vs jax_vmap vs numpy."""
    lines = []
    for n in (N_AGENTS, 7):
        env = CoverageEnv(EnvConfig(max_agents=N_AGENTS))
        params = make_params(env.config, random_polygon(seed, n_vertices=24).polygon(), n)
        state, obs = reset_batch(env, params, 16, seed=1)
        pos_j, phi_j = make_vmap_rollout(env, params, steps)(state, obs)
        run, prepare = make_batch_rollout(env, params, steps, per_env=True)
        final, phi_b = run(*prepare(reset_keys(16, seed=1)))
        pos_b = batched.to_env_state(final).pos
        ne = numpy_env(params, n)
        out = ne.run(*ne.reset(np.asarray(state.pos)), steps)
        pos_j, phi_j = np.asarray(pos_j), np.asarray(phi_j)
        lines.append(
            f"n={n}, {steps} steps, 16 envs: max|dpos| jax-jax_vmap "
            f"{np.abs(np.asarray(pos_b) - pos_j).max():.1e}, numpy-jax_vmap "
            f"{np.abs(out[0] - pos_j).max():.1e}; max|dPhi| jax-jax_vmap "
            f"{np.abs(np.asarray(phi_b).T - phi_j).max():.1e}, numpy-jax_vmap "
            f"{np.abs(out[5] - phi_j[:, -1]).max():.1e} (Phi at the end ~{phi_j[:, -1].mean():.2f})"
        )
    return lines


# --------------------------------------------------------------------------------------------
# Profile of the parts of one step
# --------------------------------------------------------------------------------------------


def _cpu_ns(fn, *args, work=1):
    """Process-CPU ns per unit of ``work`` for one call of ``fn(*args)`` (median, after warm-up)."""
    return time_call2(fn, *args, min_time=0.5)[1] / work * 1e9


def _time_part(fn, x0, steps, batch, consts=()):
    """CPU ns per env-step of ``fn(x, *consts) -> pytree`` iterated in a scan.

    All outputs stay live (they are carried), ``x`` is nudged by the output so nothing is
    loop-invariant, and ``consts`` are jit arguments, not closed-over constants, so XLA cannot
    constant-fold work that depends only on them.
    """

    @jax.jit
    def run(x, consts):
        def body(carry, _):
            x, _ = carry
            out = fn(x, *consts)
            first = jax.tree.leaves(out)[0]
            nudge = 1e-7 * jnp.mean(first.astype(jnp.float32))
            return (x + nudge, out), None

        (x, out), _ = jax.lax.scan(body, (x, fn(x, *consts)), None, length=steps)
        return x, out

    return _cpu_ns(run, x0, tuple(consts), work=steps * batch)


def profile(env, params, batch, steps):
    """Process-CPU ns per env-step of the parts of one step: per env under vmap vs batch-minor
    (the boundary query per env: jaxcover.geometry's general one, as the planner uses it)."""
    cfg = ControllerConfig()
    mask9 = jnp.ones((N_AGENTS,), bool)
    state, obs0 = reset_batch(env, params, batch)
    key = jax.random.PRNGKey(3)
    pos = state.pos + 3.0 * jax.random.normal(key, state.pos.shape)  # spread around the domain
    bp = batched.from_env_params(jax.tree.map(lambda x: x[None], params))
    xy = jnp.stack([pos[..., 0].T, pos[..., 1].T])  # (2, A, B)
    mb = jnp.ones(xy.shape[1:], bool)
    vm = lambda f: lambda p: jax.vmap(f)(p)
    rows = []
    rows.append((
        "boundary query (24 edges, 9 agents)",
        _time_part(vm(lambda p: geometry.boundary_features(params.polygon, p)), pos, steps, batch),
        _time_part(lambda p, bp: batched.boundary_query(bp, p[0], p[1]), xy, steps, batch, (bp,)),
    ))  # fmt: skip
    rows.append((
        "sort of the others",
        _time_part(vm(lambda p: sort_others(p, mask9)), pos, steps, batch),
        _time_part(lambda p: batched.sort_others(p[0], p[1], mb), xy, steps, batch),
    ))  # fmt: skip
    bobs0 = batched.from_env_obs(obs0)
    rows.append((
        "controller (observation given)",
        _time_part(
            lambda p, o0: jax.vmap(lambda o, q: controller_action(o.replace(own=o.own + q[0, 0]),
                                                                  params, cfg))(o0, p),
            pos, steps, batch, (obs0,),
        ),
        _time_part(
            lambda p, o0, bp: batched.controller_action(
                o0.replace(own=tuple(f + p[0, 0, 0] for f in o0.own)), bp, cfg),
            xy, steps, batch, (bobs0, bp),
        ),
    ))  # fmt: skip
    state_r, obs_r = reset_batch(env, params, batch)
    rsteps = 2 * steps
    w = rsteps * batch
    cur = _cpu_ns(make_vmap_rollout(env, params, rsteps), state_r, obs_r, work=w)
    run, prepare = make_batch_rollout(env, params, rsteps)
    new = _cpu_ns(run, *prepare(reset_keys(batch)), work=w)
    rows.append(("whole step in a rollout (controller + env step, scan)", cur, new))
    return rows


def print_table(rows, impls, field, what):
    table = {(r["impl"], r["batch"]): r[field] for r in rows}
    batches = sorted({r["batch"] for r in rows})
    print()
    print(f"## {what}")
    print()
    print("| batch | " + " | ".join(impls) + " |")
    print("|---:|" + "---:|" * len(impls))
    for b in batches:
        cells = [f"{table[(i, b)]:,.0f}" if (i, b) in table else "-" for i in impls]
        print(f"| {b} | " + " | ".join(cells) + " |")
    best = {}
    for i in impls:
        cand = [(v, b) for (ii, b), v in table.items() if ii == i]
        if cand:
            best[i] = max(cand)
    print()
    for i in impls:
        if i in best:
            print(f"best {i}: {best[i][0]:,.0f} at batch {best[i][1]}")
    for j in JAX_IMPLS:
        for n in ("numpy", "numpy_batched"):
            if j in best and n in best:
                print(f"ratio {j}/{n} (best vs best): {best[j][0] / best[n][0]:,.1f}x")
    for j in JAX_IMPLS:
        if j in best:
            ok = "meets" if best[j][0] >= 1_000_000 else "misses"
            print(f"{j} {ok} the 1,000,000 env-steps/s target")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=100, help="scan length per jitted call")
    ap.add_argument("--numpy-steps", type=int, default=20, help="steps per timed NumPy call")
    ap.add_argument("--batches", type=int, nargs="*", default=list(JAX_BATCHES))
    ap.add_argument("--numpy-batches", type=int, nargs="*", default=list(NUMPY_LOOP_BATCHES))
    ap.add_argument(
        "--numpy-batched-batches", type=int, nargs="*", default=list(NUMPY_BATCHED_BATCHES)
    )
    ap.add_argument("--min-time", type=float, default=1.0, help="seconds of timed calls per row")
    ap.add_argument("--seed", type=int, default=0, help="random_polygon seed")
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--profile-batch", type=int, default=1024)
    ap.add_argument("--json", default=None, help="write {'rows': [...]} here")
    args = ap.parse_args(argv)

    t_start = time.perf_counter()
    env, domain, params = setup(args.seed)
    print(
        f"# env throughput: {N_AGENTS} agents, {domain.name} ({len(domain.vertices)} vertices, "
        f"area {domain.area:.1f}), classical controller in the loop"
    )
    print(
        f"# jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs "
        f"({platform.processor() or platform.machine()}), load average at start "
        f"{os.getloadavg()[0]:.2f}; scan of {args.steps} steps per call"
    )
    print("# agreement check:")
    for line in check_agreement(args.seed):
        print("#   " + line)

    rows = []
    n_dev = len(jax.devices())
    if n_dev > 1:
        JAX_IMPLS.append("jax_sharded")

    def record(impl, batch, n_steps, times):
        wall, cpu = times
        rows.append(
            {
                "impl": impl,
                "batch": int(batch),
                "env_steps_per_s": batch * n_steps / wall,
                "env_steps_per_cpu_s": batch * n_steps / max(cpu, 1e-9),
            }
        )

    mt = args.min_time
    for b in args.batches:
        for impl, per_env in (("jax", False), ("jax_perenv_params", True)):
            run_b, prepare = make_batch_rollout(env, params, args.steps, per_env=per_env)
            record(impl, b, args.steps, time_call2(run_b, *prepare(reset_keys(b)), min_time=mt))
        state, obs = reset_batch(env, params, b)
        run = make_vmap_rollout(env, params, args.steps)
        record("jax_vmap", b, args.steps, time_call2(run, state, obs, min_time=mt))
        if n_dev > 1 and b % n_dev == 0:
            run_b, prepare = make_batch_rollout(env, params, args.steps)
            sharded = shard_batch_minor(*prepare(reset_keys(b)), jax.devices())
            record("jax_sharded", b, args.steps, time_call2(run_b, *sharded, min_time=mt))
    ne = numpy_env(params, N_AGENTS)
    for b in args.numpy_batches:
        state, _ = reset_batch(env, params, b)
        starts = [ne.reset(p) for p in np.asarray(state.pos)]
        t = time_call2(ne.run_loop, starts, args.numpy_steps, min_time=mt)
        record("numpy", b, args.numpy_steps, t)
    for b in args.numpy_batched_batches:
        state, _ = reset_batch(env, params, b)
        start = ne.reset(np.asarray(state.pos))
        record("numpy_batched", b, args.numpy_steps, time_call2(ne.run, *start, args.numpy_steps,
                                                                 min_time=mt))  # fmt: skip

    impls = [*JAX_IMPLS, "numpy", "numpy_batched"]
    for field, what in (
        ("env_steps_per_s", "env-steps per wall-clock second"),
        ("env_steps_per_cpu_s", "env-steps per CPU second of this process (less sensitive to "
         "other load)"),
    ):  # fmt: skip
        print_table(rows, impls, field, what)

    if not args.no_profile:
        b = args.profile_batch
        print()
        print(
            f"## profile, batch {b}, process-CPU ns per env-step (9 agents), load {os.getloadavg()[0]:.2f}"
        )
        print()
        print("| part | per env (vmap) | batch-minor |")
        print("|---|---:|---:|")
        for part, *vals in profile(env, params, b, min(args.steps, 50)):
            cells = ["-" if not np.isfinite(v) else f"{v:,.0f}" for v in vals]
            print(f"| {part} | " + " | ".join(cells) + " |")

    wall = time.perf_counter() - t_start
    print()
    print(f"# wall-clock {wall:.1f} s, load average at end {os.getloadavg()[0]:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "wall_s": wall}, f, indent=1)


if __name__ == "__main__":
    main()
