"""Scaling benchmarks: agent count, parallel environments, devices, and a 64-agent training run.

    python bench/scaling.py --quick          # a few minutes on a 2-core CPU
    python bench/scaling.py                  # fuller sweeps (longer)
    python bench/scaling.py --only agents,devices

Every measurement runs in its own subprocess (``--worker ...``), so that peak RSS
(``resource.getrusage``) is per size and emulated CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=D``) can differ between runs.

1. **agents** (5, 9, 16, 32, 64 on the square, ``max_agents`` = the count): cost per env-step of
   the environment with the classical controller in the loop, of ``sort_others`` alone (the
   argsort of the relative positions), and of a whole PPO iteration (tiny networks, few envs),
   with the fitted exponent of cost ~ agents^k (log-log least squares) and the peak RSS.
2. **envs**: throughput (env-steps/s) against the number of parallel environments, 1 to 16384,
   for the rollout (actor network in the loop, 9 agents) and for training (whole iterations).
3. **devices**: the same global batch trained and rolled out on 1, 2 and 4 emulated CPU
   devices with ``make_train(config, mesh=...)``. Emulated devices share the host's cores.
4. **big**: a 64-agent environment (``square:64``, small networks) trains for a few iterations
   (BC included); time per iteration and peak RSS.

Writes ``OUT/scaling.md`` (the tables), ``OUT/scaling.json`` and ``OUT/scaling.png``.
One env-step = one environment advancing one step with all its agents.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from env_throughput import time_call2

from jaxcover import domains as D
from jaxcover import parallel, ppo
from jaxcover.config import load_config
from jaxcover.controller import ControllerConfig, controller_action, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig, make_params, sort_others
from jaxcover.networks import NetworkConfig, init_networks, make_actor_policy

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
AGENTS = (5, 9, 16, 32, 64)
TINY_NET = [
    "network.lstm_hidden=8",
    "network.lstm_embed=8",
    "network.actor_hidden=[16, 16]",
    "network.critic_model=8",
    "network.critic_key=8",
    "network.critic_ff=16",
    "network.critic_head=16",
]


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


# --------------------------------------------------------------------------------------------
# Workers (run in subprocesses)
# --------------------------------------------------------------------------------------------


def _setup_jax():
    jnp.zeros(1).block_until_ready()


def _time(fn, *args, min_time=0.5, max_reps=20, cpu=False):
    """Median seconds per call after a warm-up call; with ``cpu``, also the median CPU seconds
    (:func:`env_throughput.time_call2`)."""
    wall, proc = time_call2(fn, *args, min_time=min_time, max_reps=max_reps)
    return (wall, proc) if cpu else wall


def _compile_update(tr, rs):
    """(compiled update, XLA's peak buffer MiB for it, rollout trajectory MiB, compile s)."""
    t0 = time.perf_counter()
    c = jax.jit(tr.update).lower(rs).compile()
    compile_s = time.perf_counter() - t0
    mem = c.memory_analysis()  # arguments + outputs + XLA's temporary buffers
    peak = None
    if mem is not None:
        fields = ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes")
        peak = sum(getattr(mem, f, 0) or 0 for f in fields)
    traj = jax.eval_shape(tr.collect, rs.actor_params, rs.key)
    traj_b = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(traj))
    return c, (peak / 2**20 if peak else float("nan")), traj_b / 2**20, compile_s


def _bcast(params, n):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), params)


def worker_agents(a):
    """Env-step (controller), sort_others and PPO-iteration cost at ``a.agents`` agents."""
    _setup_jax()
    base_rss = peak_rss_mb()
    n, B, T = a.agents, a.batch, a.steps
    env = CoverageEnv(EnvConfig(max_agents=n))
    params = _bcast(make_params(env.config, D.square().polygon(), n), B)
    ctrl = ControllerConfig()

    @jax.jit
    def rollout(key, params):
        state, obs = jax.vmap(env.reset)(jax.random.split(key, B), params)

        def body(carry, _):
            state, obs = carry
            act = jax.vmap(lambda o, p: controller_action(o, p, ctrl))(obs, params)
            state, obs, r, _, info = jax.vmap(env.step)(state, act, params)
            return (state, obs), info["phi"]

        (state, _), phi = jax.lax.scan(body, (state, obs), None, length=T)
        return state.pos, phi

    key = jax.random.PRNGKey(0)
    env_s, env_cpu = (t / (B * T) for t in _time(rollout, key, params, min_time=1.0, cpu=True))

    pos0 = jax.random.normal(key, (B, n, 2)) * 3.0
    mask = jnp.ones((n,), bool)

    @jax.jit
    def sorts(pos):
        def body(p, _):
            others, m = jax.vmap(lambda q: sort_others(q, mask))(p)
            return p + 1e-6 * others[:, :, -1, :].mean(1, keepdims=True), None

        return jax.lax.scan(body, pos, None, length=T)[0]

    sort_s, sort_cpu = (t / (B * T) for t in _time(sorts, pos0, min_time=1.0, cpu=True))

    cfg = load_config(
        None,
        TINY_NET
        + [
            f"env.max_agents={n}",
            f"env.max_steps={a.train_steps}",
            "bc.enabled=false",
            f"ppo.envs=[square:{n}]",
            f"ppo.episodes_per_env={a.train_envs}",
            "ppo.epochs=1",
            "ppo.minibatches=2",
        ],
    )
    tr = ppo.make_train(cfg)
    rs = jax.jit(tr.init_bc_free)(key)
    upd, xla_mb, traj_mb, compile_s = _compile_update(tr, rs)
    it_s, it_cpu = _time(lambda s: upd(s)[1], rs, min_time=1.0, max_reps=10, cpu=True)
    steps = a.train_envs * a.train_steps
    return {
        "agents": n,
        "env_batch": B,
        "env_step_us": env_s * 1e6,
        "env_step_cpu_us": env_cpu * 1e6,
        "sort_others_us": sort_s * 1e6,
        "sort_others_cpu_us": sort_cpu * 1e6,
        "train_step_cpu_us": it_cpu / (a.train_envs * a.train_steps) * 1e6,
        "train_envs": a.train_envs,
        "train_steps": a.train_steps,
        "train_iter_s": it_s,
        "train_step_us": it_s / steps * 1e6,
        "train_compile_s": compile_s,
        "train_xla_peak_mb": xla_mb,
        "train_traj_mb": traj_mb,
        "rss_base_mb": base_rss,
        "rss_peak_mb": peak_rss_mb(),
    }


def worker_envs(a):
    """Rollout (actor in the loop) and training throughput at ``a.batch`` parallel envs."""
    _setup_jax()
    B = a.batch
    T = max(2, min(a.steps, (a.steps * 4096) // B))  # keep the biggest batches affordable
    out = {"envs": B, "rollout_steps": T}
    env = CoverageEnv(EnvConfig(max_agents=9))
    params = _bcast(make_params(env.config, D.square().polygon(), 9), B)
    net = NetworkConfig()  # default (paper) sizes for the rollout
    pa, _ = init_networks(net, jax.random.PRNGKey(1), 9)

    def make_rollout(policy):
        @jax.jit
        def rollout(key, params):
            k0, k1 = jax.random.split(key)
            state, obs = jax.vmap(env.reset)(jax.random.split(k0, B), params)

            def body(carry, k):
                state, obs = carry
                act = jax.vmap(policy)(jax.random.split(k, B), obs, params)
                state, obs, r, _, info = jax.vmap(env.step)(state, act, params)
                return (state, obs), info["phi"]

            (state, _), phi = jax.lax.scan(body, (state, obs), jax.random.split(k1, T))
            return state.pos, phi

        return rollout

    for name, pol in (
        ("controller", make_controller_policy()),
        ("rollout", make_actor_policy(net, pa, deterministic=False)),
    ):
        dt = _time(make_rollout(pol), jax.random.PRNGKey(0), params, min_time=0.5, max_reps=5)
        out[f"{name}_env_steps_per_s"] = B * T / dt
    if a.train:
        cfg = load_config(
            None,
            TINY_NET
            + [
                "env.max_agents=9",
                f"env.max_steps={a.train_steps}",
                "bc.enabled=false",
                "ppo.envs=[square:9]",
                f"ppo.episodes_per_env={B}",
                "ppo.epochs=1",
                "ppo.minibatches=2",
            ],
        )
        tr = ppo.make_train(cfg)
        rs = jax.jit(tr.init_bc_free)(jax.random.PRNGKey(0))
        upd, out["train_xla_peak_mb"], _, _ = _compile_update(tr, rs)
        it = _time(lambda s: upd(s)[1], rs, min_time=0.5, max_reps=3)
        out["train_steps"] = a.train_steps
        out["train_iter_s"] = it
        out["train_env_steps_per_s"] = B * a.train_steps / it
    out["rss_peak_mb"] = peak_rss_mb()
    return out


def worker_devices(a):
    """One global batch trained / rolled out data-parallel over all visible (emulated) devices."""
    _setup_jax()
    d = jax.device_count()
    cfg = load_config(
        None,
        TINY_NET
        + [
            "env.max_agents=9",
            f"env.max_steps={a.train_steps}",
            "bc.enabled=false",
            "ppo.envs=[square:9]",
            f"ppo.episodes_per_env={a.batch}",
            "ppo.epochs=1",
            "ppo.minibatches=2",
        ],
    )
    mesh = parallel.make_mesh(d)
    tr = ppo.make_train(cfg, mesh=mesh)
    key = parallel.replicate(jax.random.PRNGKey(0), mesh)
    rs = jax.jit(tr.init_bc_free)(key)
    upd = jax.jit(tr.update)
    roll = jax.jit(tr.collect)
    it = _time(lambda s: upd(s)[1], rs, min_time=0.5, max_reps=3)
    ro = _time(lambda s: roll(s.actor_params, s.key)[1], rs, min_time=0.5, max_reps=3)
    steps = a.batch * a.train_steps
    return {
        "devices": d,
        "envs": a.batch,
        "steps": a.train_steps,
        "train_iter_s": it,
        "train_env_steps_per_s": steps / it,
        "rollout_env_steps_per_s": steps / ro,
        "rss_peak_mb": peak_rss_mb(),
    }


def worker_big(a):
    """A 64-agent environment trains a few iterations (BC included) with small networks."""
    _setup_jax()
    n = a.agents
    sets = TINY_NET + [
        f"env.max_agents={n}",
        f"env.max_steps={a.train_steps}",
        "bc.trajectories=8",
        f"bc.envs=[square:{n}]",
        "bc.steps=20",
        "bc.batch_size=32",
        f"ppo.envs=[square:{n}]",
        f"ppo.episodes_per_env={a.train_envs}",
        f"ppo.iterations={a.iterations}",
        "ppo.epochs=2",
        "ppo.minibatches=4",
    ]
    cfg = load_config(None, sets)
    tr = ppo.make_train(cfg)
    t0 = time.perf_counter()
    rs = jax.block_until_ready(jax.jit(tr.init)(jax.random.PRNGKey(0)))
    init_s = time.perf_counter() - t0
    upd, xla_mb, traj_mb, compile_s = _compile_update(tr, rs)
    times, ms = [], []
    for _ in range(a.iterations):
        t0 = time.perf_counter()
        rs, m = upd(rs)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
        ms.append({k: float(v) for k, v in m.items()})
    finite = all(
        bool(jax.numpy.all(jax.numpy.isfinite(x))) for x in jax.tree.leaves(rs.actor_params)
    )
    return {
        "agents": n,
        "envs": a.train_envs,
        "steps": a.train_steps,
        "iterations": a.iterations,
        "init_bc_s": init_s,
        "compile_s": compile_s,
        "xla_peak_mb": xla_mb,
        "traj_mb": traj_mb,
        "first_iter_s": times[0],
        "iter_s": float(sum(times[1:]) / max(1, len(times) - 1)),
        "params_finite": finite,
        "final_phi": [m["final_phi"] for m in ms],
        "rss_peak_mb": peak_rss_mb(),
    }


WORKERS = {
    "agents": worker_agents,
    "envs": worker_envs,
    "devices": worker_devices,
    "big": worker_big,
}


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def spawn(kind, args: dict, devices: int = 1, timeout=900):
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", kind]
    for k, v in args.items():
        cmd += [f"--{k.replace('_', '-')}", str(v)] if v is not True else [f"--{k}"]
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}".strip()
    env["JAX_PLATFORMS"] = env.get("JAX_PLATFORMS", "cpu")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    if r.returncode != 0:
        return {"error": (r.stderr or r.stdout)[-1500:], "args": args, "devices": devices}
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")][-1]
    out = json.loads(line[len("RESULT ") :])
    out["wall_s"] = time.perf_counter() - t0
    print(f"  {kind} {args} devices={devices}: done in {out['wall_s']:.0f}s", flush=True)
    return out


def loglog_slope(x, y):
    x, y = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    k, c = np.polyfit(x, y, 1)
    return float(k), float(c)


def md_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    ag = [r for r in results.get("agents", []) if "error" not in r]
    if ag:
        ax = axes[0, 0]
        x = np.array([r["agents"] for r in ag])
        for key, lab, c in (
            ("env_step_cpu_us", "env step + controller", "C0"),
            ("sort_others_cpu_us", "sort_others alone", "C2"),
            ("train_step_cpu_us", "PPO iteration per env-step", "C3"),
        ):
            y = np.array([r[key] for r in ag])
            k, b = loglog_slope(x, y)
            ax.loglog(x, y, "o", color=c)
            ax.loglog(x, np.exp(b) * x**k, "-", color=c, label=f"{lab}: slope {k:.2f}")
        ax.loglog(
            x, ag[0]["env_step_cpu_us"] * (x / x[0]) ** 2, ":", color="0.5", label="~ agents^2"
        )
        ax.set_xlabel("agents")
        ax.set_ylabel("CPU µs per env-step")
        ax.set_title("cost per env-step vs agent count")
        ax.legend(fontsize=8)
        ax = axes[0, 1]
        ax.plot(x, [r["rss_peak_mb"] for r in ag], "o-", label="peak RSS (whole process)")
        ax.plot(x, [r["rss_base_mb"] for r in ag], "s--", label="after importing JAX")
        ax.set_xlabel("agents")
        ax.set_ylabel("MiB")
        ax.set_title("memory per agent count (one subprocess each)")
        ax.legend(fontsize=8)
    ev = [r for r in results.get("envs", []) if "error" not in r]
    if ev:
        ax = axes[1, 0]
        x = [r["envs"] for r in ev]
        ax.loglog(x, [r["rollout_env_steps_per_s"] for r in ev], "o-", label="rollout (actor)")
        tx = [r for r in ev if "train_env_steps_per_s" in r]
        if tx:
            ax.loglog(
                [r["envs"] for r in tx],
                [r["train_env_steps_per_s"] for r in tx],
                "s-",
                label="training iteration",
            )
        ax.set_xlabel("parallel environments")
        ax.set_ylabel("env-steps / s")
        ax.set_title("throughput vs parallel environments (9 agents)")
        ax.legend(fontsize=8)
    dv = [r for r in results.get("devices", []) if "error" not in r]
    if dv:
        ax = axes[1, 1]
        x = [r["devices"] for r in dv]
        ax.plot(x, [r["train_env_steps_per_s"] for r in dv], "s-", label="training iteration")
        ax.plot(x, [r["rollout_env_steps_per_s"] for r in dv], "o-", label="rollout")
        ax.set_xticks(x)
        ax.set_xlabel("emulated CPU devices (sharing the host's cores)")
        ax.set_ylabel("env-steps / s")
        ax.set_title(f"data-parallel, same global batch ({dv[0]['envs']} envs)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="smaller sweeps (a few minutes)")
    ap.add_argument("--only", default="agents,envs,devices,big")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    # worker arguments
    ap.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    ap.add_argument("--agents", type=int, default=9, help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=64, help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=50, help=argparse.SUPPRESS)
    ap.add_argument("--train-envs", type=int, default=4, help=argparse.SUPPRESS)
    ap.add_argument("--train-steps", type=int, default=50, help=argparse.SUPPRESS)
    ap.add_argument("--iterations", type=int, default=3, help=argparse.SUPPRESS)
    ap.add_argument("--train", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        print("RESULT " + json.dumps(WORKERS[a.worker](a)), flush=True)
        return

    q = a.quick
    parts = set(a.only.split(","))
    os.makedirs(a.out, exist_ok=True)
    t_start = time.perf_counter()
    load0 = os.getloadavg()
    results = {}
    md = [
        "# Scaling benchmarks",
        "",
        f"`python bench/scaling.py{' --quick' if q else ''}` on {os.cpu_count()} CPUs "
        f"({platform.processor() or platform.machine()}), load average at start "
        f"{load0[0]:.1f} (other jobs were running: timings are indicative).",
        "",
    ]
    if "agents" in parts:
        print("agents ...", flush=True)
        batch, steps = (64, 30) if q else (256, 50)
        results["agents"] = [
            spawn(
                "agents",
                {"agents": n, "batch": batch, "steps": steps, "train_envs": 4, "train_steps": 30},
            )
            for n in AGENTS
        ]
        ok = [r for r in results["agents"] if "error" not in r]
        rows = [
            (
                r["agents"],
                f"{r['env_step_us']:.1f} / {r['env_step_cpu_us']:.1f}",
                f"{r['sort_others_us']:.1f} / {r['sort_others_cpu_us']:.1f}",
                f"{r['train_step_us']:.0f} / {r['train_step_cpu_us']:.0f}",
                f"{r['train_iter_s']:.2f}",
                f"{r['train_traj_mb']:.1f}",
                f"{r['train_xla_peak_mb']:.0f}",
                f"{r['rss_peak_mb']:.0f}",
            )
            for r in ok
        ]
        md += [
            "## Cost per env-step vs agent count",
            "",
            f"Square domain, `max_agents` = agents. Env: {batch} envs x {steps} steps with the "
            "controller in the loop; medians of repeated calls, wall clock and CPU time of the "
            "process (CPU time is less disturbed by other jobs). PPO iteration: 4 envs x 30 steps, tiny networks, 1 epoch "
            "of 2 minibatches, divided by its 120 env-steps. Trajectory: the rollout's arrays; XLA peak: "
            "`memory_analysis()` of the compiled iteration (arguments + outputs + temporaries); RSS: peak of the worker process "
            "(JAX runtime and compiler included).",
            "",
            md_table(
                [
                    "agents",
                    "env step (µs wall / CPU)",
                    "sort_others (µs wall / CPU)",
                    "PPO iteration per env-step (µs wall / CPU)",
                    "PPO iteration (s)",
                    "trajectory (MiB)",
                    "XLA peak (MiB)",
                    "peak RSS (MiB)",
                ],
                rows,
            ),
            "",
        ]
        if len(ok) >= 2:
            x = [r["agents"] for r in ok]
            fits = []
            for key, lab in (
                ("env_step_us", "env step + controller (wall)"),
                ("env_step_cpu_us", "env step + controller (CPU time)"),
                ("sort_others_us", "sort_others (wall)"),
                ("sort_others_cpu_us", "sort_others (CPU time)"),
                ("train_step_us", "PPO iteration (wall)"),
                ("train_step_cpu_us", "PPO iteration (CPU time)"),
            ):
                y = [r[key] for r in ok]
                k_all = loglog_slope(x, y)[0]
                hi = [(xx, yy) for xx, yy in zip(x, y, strict=True) if xx >= 16]
                k_hi = loglog_slope(*zip(*hi, strict=True))[0] if len(hi) >= 2 else float("nan")
                fits.append((lab, f"{k_all:.2f}", f"{k_hi:.2f}"))
                results.setdefault("exponents", {})[key] = {"all": k_all, "agents>=16": k_hi}
            md += [
                "Fitted exponent k of cost ~ agents^k (log-log least squares):",
                "",
                md_table(["cost", f"k, agents {x[0]}-{x[-1]}", "k, agents >= 16"], fits),
                "",
            ]
    if "envs" in parts:
        print("envs ...", flush=True)
        sizes = (1, 16, 256, 4096, 16384) if q else (1, 4, 16, 64, 256, 1024, 4096, 16384)
        train_max = 256 if q else 1024
        results["envs"] = [
            spawn(
                "envs",
                {"batch": b, "steps": 10 if q else 20, "train_steps": 30}
                | ({"train": True} if b <= train_max else {}),
            )
            for b in sizes
        ]
        ok = [r for r in results["envs"] if "error" not in r]
        rows = [
            (
                r["envs"],
                r["rollout_steps"],
                f"{r['controller_env_steps_per_s']:,.0f}",
                f"{r['rollout_env_steps_per_s']:,.0f}",
                f"{r['train_env_steps_per_s']:,.0f}" if "train_env_steps_per_s" in r else "-",
                f"{r['train_xla_peak_mb']:.0f}" if "train_xla_peak_mb" in r else "-",
                f"{r['rss_peak_mb']:.0f}",
            )
            for r in ok
        ]
        md += [
            "## Throughput vs parallel environments (9 agents, square)",
            "",
            "Rollouts of `steps` steps per call (fewer for the largest batches), with the "
            "classical controller (environment alone) or the actor network of the default "
            "(paper) sizes in the loop. Training: whole PPO iterations (30-step episodes, tiny "
            f"networks, 1 epoch of 2 minibatches), up to {train_max} envs.",
            "",
            md_table(
                [
                    "envs",
                    "steps",
                    "controller rollout env-steps/s",
                    "actor rollout env-steps/s",
                    "training env-steps/s",
                    "training XLA peak (MiB)",
                    "peak RSS (MiB)",
                ],
                rows,
            ),
            "",
        ]
    if "devices" in parts:
        print("devices ...", flush=True)
        batch = 16 if q else 64
        results["devices"] = [
            spawn("devices", {"batch": batch, "train_steps": 30}, devices=d) for d in (1, 2, 4)
        ]
        ok = [r for r in results["devices"] if "error" not in r]
        base = ok[0] if ok else None
        rows = [
            (
                r["devices"],
                f"{r['train_iter_s']:.2f}",
                f"{r['train_env_steps_per_s']:,.0f}",
                f"{r['train_env_steps_per_s'] / base['train_env_steps_per_s']:.2f}x",
                f"{r['rollout_env_steps_per_s']:,.0f}",
                f"{r['rollout_env_steps_per_s'] / base['rollout_env_steps_per_s']:.2f}x",
            )
            for r in ok
        ]
        md += [
            "## Data-parallel over emulated CPU devices",
            "",
            f"Same global batch ({batch} envs x 30 steps, 9 agents, tiny networks) with "
            "`make_train(config, mesh=parallel.make_mesh(D))`; devices emulated with "
            f"`XLA_FLAGS=--xla_force_host_platform_device_count=D` on {os.cpu_count()} cores, "
            "so the ideal speed-up is bounded by the core count, not D.",
            "",
            md_table(
                [
                    "devices",
                    "iteration (s)",
                    "training env-steps/s",
                    "speed-up",
                    "rollout env-steps/s",
                    "speed-up",
                ],
                rows,
            ),
            "",
        ]
    if "big" in parts:
        print("big ...", flush=True)
        envs, steps, its = (2, 300, 3) if q else (4, 300, 5)
        r = spawn(
            "big", {"agents": 64, "train_envs": envs, "train_steps": steps, "iterations": its}
        )
        results["big"] = r
        md += ["## 64 agents", ""]
        if "error" in r:
            md += ["FAILED:", "", "```", r["error"], "```", ""]
        else:
            md += [
                f"`max_agents=64`, `ppo.envs=[square:64]` x {envs} episodes of {steps} steps, "
                "tiny networks, BC (8 trajectories, 20 steps) then "
                f"{its} PPO iterations (2 epochs x 4 minibatches).",
                "",
                md_table(
                    [
                        "init + BC (s, compile incl.)",
                        "iteration compile (s)",
                        "first iteration (s)",
                        "later iterations (s)",
                        "trajectory (MiB)",
                        "XLA peak of an iteration (MiB)",
                        "params finite",
                        "final Phi per iteration",
                        "peak RSS (MiB)",
                    ],
                    [
                        (
                            f"{r['init_bc_s']:.1f}",
                            f"{r['compile_s']:.1f}",
                            f"{r['first_iter_s']:.1f}",
                            f"{r['iter_s']:.1f}",
                            f"{r['traj_mb']:.0f}",
                            f"{r['xla_peak_mb']:.0f}",
                            r["params_finite"],
                            ", ".join(f"{x:.1f}" for x in r["final_phi"]),
                            f"{r['rss_peak_mb']:.0f}",
                        )
                    ],
                ),
                "",
            ]
    wall = time.perf_counter() - t_start
    md += [f"Total {wall:.0f} s; load average at end {os.getloadavg()[0]:.1f}.", ""]
    errors = [
        r
        for v in results.values()
        for r in (v if isinstance(v, list) else [v])
        if isinstance(r, dict) and "error" in r
    ]
    for e in errors:
        md += ["Error:", "", "```", json.dumps(e)[:1500], "```", ""]
    text = "\n".join(md)
    print("\n" + text)
    with open(os.path.join(a.out, "scaling.md"), "w") as f:
        f.write(text)
    with open(os.path.join(a.out, "scaling.json"), "w") as f:
        json.dump(results, f, indent=1)
    plot(results, os.path.join(a.out, "scaling.png"))
    print(f"wrote {a.out}/scaling.md, scaling.json, scaling.png")


if __name__ == "__main__":
    main()
