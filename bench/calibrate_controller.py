"""Calibrate the classical controller's gains and the dynamics bounds under the paper's protocol.

Protocol (paper Sec. V-B and the authors' released code): episodes of 300 steps of dt = 0.1 (30 s) starting at
rest on a near-horizontal line below the domain (``CoverageEnv.reset``); success when Phi < 0.15
from some time on until the end; convergence time = the first time after which Phi stays below.
Domains: ``jaxcover.domains.train_domains()``; agent counts 5..9; at each n only the domains on
which an l_d-subcover is attainable (``jaxcover.subcover``: estimated min Phi < 0.15) are used,
episodes cycling over them.

Sweep: controller damping ``c`` x boundary gain ``a_h`` (paper 1, MATLAB 2) x interaction gain
``a_i`` (paper 1) x action noise (``ControllerConfig`` fields; c, a_h and a_i are passed traced,
so one compile per noise level) x
``a_max`` x ``v_max`` (``EnvParams`` fields, vmapped in the same call). Every setting sees the same domains and the same random
initial lines (common random numbers), so differences between settings are not sampling noise
in the start states.

    python bench/calibrate_controller.py [--episodes 100] [--noise 0 0.05] [--json PATH]
    python bench/calibrate_controller.py --c 0.5 1 2 3 --a-i 1 2 4 8 --a-h 1 2 4 8 16 \
        --a-max 2 --v-max 2   # the gain sweep (stiffer potentials, more damping)

Prints the subcover table, a Markdown table of success rate and mean convergence time per agent
count for every setting, the best setting (highest mean success rate over agent counts, ties by
the mean convergence time) and the wall-clock.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxcover import subcover
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.domains import train_domains
from jaxcover.env import CoverageEnv, EnvConfig, make_params, stack_params
from jaxcover.metrics import PHI_THRESHOLD, success_and_time
from jaxcover.rollout import rollout

UNBOUNDED = 1e6


def feasible_domains(domains, counts, cache, seed, threshold=PHI_THRESHOLD):
    table = subcover.load_or_compute_table(
        domains, counts, cache or None, seed=seed, threshold=threshold
    )
    by_n = {n: [i for i, d in enumerate(domains) if table[(d.name, n)].feasible] for n in counts}
    return table, by_n


class Protocol(NamedTuple):
    """The calibration protocol's episodes (:func:`protocol_episodes`)."""

    env: CoverageEnv
    domains: list  # the training domains (or the ones given)
    by_n: dict  # n -> indices of the domains feasible at n
    params: object  # stacked EnvParams, one per episode
    keys: jax.Array  # (E, 2)
    index: list  # per episode (bound index, n, domain index), as build_batch
    nn: np.ndarray  # (E,) agent count per episode
    counts: list  # the requested counts that have a feasible pair


def protocol_episodes(counts, episodes, seed, domains=None) -> Protocol:
    """The calibration protocol's episodes at a_max = v_max = 2 on the feasible training pairs
    (or on the feasible pairs of ``domains``, a list of Domain)."""
    env = CoverageEnv(EnvConfig(max_agents=max(counts)))
    domains = train_domains() if domains is None else list(domains)
    _, by_n = feasible_domains(domains, counts, subcover.user_cache_path(), seed)
    params, keys, index = build_batch(env, domains, by_n, counts, episodes, [(2.0, 2.0)], seed)
    nn = np.array([n for _, n, _ in index])
    return Protocol(env, domains, by_n, params, keys, index, nn, [n for n in counts if by_n[n]])


def build_batch(env, domains, by_n, counts, episodes, bounds, seed):
    """Params and keys for every (a_max, v_max) x n x episode.

    Returns (params, keys, index) with index[k] = (bound index, n, domain index) of episode k.
    """
    base = {}
    plist, keys, index = [], [], []
    root = jax.random.PRNGKey(seed)
    for bi, (a_max, v_max) in enumerate(bounds):
        for n in counts:
            doms = by_n[n]
            if not doms:
                continue
            for e in range(episodes):
                di = doms[e % len(doms)]
                if (di, n) not in base:
                    base[(di, n)] = make_params(env.config, domains[di].polygon(), n)
                p = base[(di, n)].replace(
                    a_max=jnp.asarray(a_max, jnp.float32), v_max=jnp.asarray(v_max, jnp.float32)
                )
                plist.append(p)
                keys.append(jax.random.fold_in(jax.random.fold_in(root, n), e))  # same per bound
                index.append((bi, n, di))
    return stack_params(plist), jnp.stack(keys), index


def make_runner(env, noise: float):
    """jit(run(keys, params, c, a_h, a_i) -> Phi curves (episodes, T+1)).

    ``c``, ``a_h`` and ``a_i`` enter the controller only through arithmetic, so they are passed as traced
    scalars inside a ``ControllerConfig`` built under the trace: one compile serves every (c, a_h, a_i).
    ``noise`` is static (it switches the noise branch).
    """

    @jax.jit
    def run(keys, params, c, a_h, a_i):
        policy = make_controller_policy(ControllerConfig(c=c, a_h=a_h, a_i=a_i, noise=noise))
        return jax.vmap(lambda k, p: rollout(env, policy, k, p).phi)(keys, params)

    return run


def fmt_pct(x):
    return "-" if not np.isfinite(x) else f"{100 * x:.0f}%"


def fmt_t(x):
    return "-" if not np.isfinite(x) else f"{x:.1f}"


def fmt_v(v):
    return "inf" if v >= UNBOUNDED else f"{v:g}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100, help="episodes per (setting, n)")
    ap.add_argument("--c", type=float, nargs="+", default=[0.2, 0.5, 1.0, 2.0])
    ap.add_argument("--a-max", type=float, nargs="+", default=[1.0, 2.0, 3.0])
    ap.add_argument("--v-max", type=float, nargs="+", default=[2.0, 5.0, UNBOUNDED])
    ap.add_argument("--a-h", type=float, nargs="+", default=[1.0, 2.0])
    ap.add_argument("--a-i", type=float, nargs="+", default=[1.0], help="interaction gain a_I")
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0])
    ap.add_argument("--counts", type=int, nargs="+", default=[5, 6, 7, 8, 9])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--subcover-cache", default=subcover.user_cache_path(), help="'' disables the cache"
    )
    ap.add_argument(
        "--feasible-below",
        type=float,
        default=PHI_THRESHOLD,
        help="a (domain, n) pair is used when its min Phi is below this (default: the success "
        "threshold 0.15; a smaller value drops pairs whose optimum is barely below it)",
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    env = CoverageEnv(EnvConfig(max_agents=max(args.counts)))
    domains = train_domains()
    table, by_n = feasible_domains(
        domains, args.counts, args.subcover_cache, args.seed, args.feasible_below
    )
    t_sub = time.perf_counter() - t0

    print(f"# subcover: estimated min Phi per (domain, n); * = feasible (< {args.feasible_below})")
    print()
    print("| domain | area | " + " | ".join(f"n={n}" for n in args.counts) + " |")
    print("|---|---:|" + "---:|" * len(args.counts))
    for d in domains:
        cells = []
        for n in args.counts:
            e = table[(d.name, n)]
            cells.append(f"{e.min_phi:.3f}{'*' if e.feasible else ''}")
        print(f"| {d.name} | {d.area:.1f} | " + " | ".join(cells) + " |")
    print()
    for n in args.counts:
        names = ", ".join(domains[i].name for i in by_n[n]) or "none"
        print(f"# n={n}: {len(by_n[n])} feasible domains ({names})")
    print(f"# subcover table: {t_sub:.1f} s")
    sys.stdout.flush()

    bounds = list(itertools.product(args.a_max, args.v_max))
    params, keys, index = build_batch(
        env, domains, by_n, args.counts, args.episodes, bounds, args.seed
    )
    counts = [n for n in args.counts if by_n[n]]
    results = []
    n_eps = 0
    t_sweep = time.perf_counter()
    runners = {noise: make_runner(env, noise) for noise in args.noise}
    for noise, c, a_h, a_i in itertools.product(args.noise, args.c, args.a_h, args.a_i):
        phi = runners[noise](keys, params, jnp.float32(c), jnp.float32(a_h), jnp.float32(a_i))
        succ, tconv = success_and_time(phi, env.config.dt)
        succ, tconv = np.asarray(succ), np.asarray(tconv)
        n_eps += len(succ)
        idx = np.array([bi for bi, _, _ in index])
        nn = np.array([n for _, n, _ in index])
        dd = np.array([di for _, _, di in index])
        for bi, (a_max, v_max) in enumerate(bounds):
            per_n = {}
            for n in counts:
                sel = (idx == bi) & (nn == n)
                s = succ[sel]
                t = tconv[sel][s]
                per_n[n] = {
                    "episodes": int(sel.sum()),
                    "success_rate": float(s.mean()),
                    "convergence_time_mean": float(t.mean()) if len(t) else float("nan"),
                }
            per_domain = {}
            for n in counts:
                for di in by_n[n]:
                    sel = (idx == bi) & (nn == n) & (dd == di)
                    per_domain[f"{domains[di].name}|{n}"] = {
                        "episodes": int(sel.sum()),
                        "success_rate": float(succ[sel].mean()),
                    }
            rates = [per_n[n]["success_rate"] for n in counts]
            # Binomial standard error of the mean of the per-n rates.
            se = np.sqrt(
                sum(p * (1 - p) / per_n[n]["episodes"] for p, n in zip(rates, counts, strict=True))
            )
            se /= len(counts)
            times = [per_n[n]["convergence_time_mean"] for n in counts]
            results.append(
                {
                    "c": c,
                    "a_max": a_max,
                    "v_max": v_max,
                    "a_h": a_h,
                    "a_i": a_i,
                    "noise": noise,
                    "per_n": per_n,
                    "per_domain": per_domain,
                    "mean_success": float(np.mean(rates)),
                    "mean_success_se": float(se),
                    "mean_time": float(np.nanmean(times)) if np.any(np.isfinite(times)) else
                    float("inf"),
                }
            )  # fmt: skip
        print(
            f"# done c={c} a_h={a_h} a_i={a_i} noise={noise} ({time.perf_counter() - t_sweep:.0f} s)"
        )
        sys.stdout.flush()
    t_sweep = time.perf_counter() - t_sweep

    order = sorted(results, key=lambda r: (-r["mean_success"], r["mean_time"]))
    best = order[0]
    print()
    print(
        f"## controller sweep: {args.episodes} episodes per (setting, n), 300 steps of dt 0.1, "
        "success = Phi < 0.15 to the end (30 s); time = mean convergence time (s) over successes"
    )
    print()
    head = "| c | a_max | v_max | a_h | a_i | noise | "
    head += " | ".join(f"succ n={n}" for n in counts) + " | "
    head += " | ".join(f"time n={n}" for n in counts) + " | mean succ | se | mean time |"
    print(head)
    print("|" + "---:|" * (6 + 2 * len(counts) + 3))
    for r in order:
        cells = [f"{r['c']:g}", f"{r['a_max']:g}", fmt_v(r["v_max"]), f"{r['a_h']:g}",
                 f"{r['a_i']:g}", f"{r['noise']:g}"]  # fmt: skip
        cells += [fmt_pct(r["per_n"][n]["success_rate"]) for n in counts]
        cells += [fmt_t(r["per_n"][n]["convergence_time_mean"]) for n in counts]
        cells += [fmt_pct(r["mean_success"]), f"{100 * r['mean_success_se']:.1f}%",
                  fmt_t(r["mean_time"])]  # fmt: skip
        print("| " + " | ".join(cells) + " |")
    print()
    print(
        f"best setting: c={best['c']:g}, a_max={best['a_max']:g}, v_max={fmt_v(best['v_max'])}, "
        f"a_h={best['a_h']:g}, a_i={best['a_i']:g}, noise={best['noise']:g}: mean success "
        f"{100 * best['mean_success']:.1f}% (se {100 * best['mean_success_se']:.1f}%), "
        f"mean convergence time {best['mean_time']:.2f} s"
    )
    close = [r for r in order[1:] if best["mean_success"] - r["mean_success"]
             < 2 * np.hypot(best["mean_success_se"], r["mean_success_se"])]  # fmt: skip
    print(f"# {len(close)} other settings are within 2 standard errors of the best")
    print()
    print("## best setting, success rate per (domain, n); blank = not feasible")
    print()
    print("| domain | " + " | ".join(f"n={n}" for n in counts) + " |")
    print("|---|" + "---:|" * len(counts))
    for d in domains:
        cells = []
        for n in counts:
            e = best["per_domain"].get(f"{d.name}|{n}")
            cells.append("" if e is None else f"{fmt_pct(e['success_rate'])} ({e['episodes']})")
        if any(cells):
            print(f"| {d.name} | " + " | ".join(cells) + " |")
    wall = time.perf_counter() - t0
    print(
        f"# {len(results)} settings, {n_eps} episodes ({n_eps * env.config.max_steps:,} env-steps)"
        f" in {t_sweep:.1f} s sweep, {wall:.1f} s total wall-clock"
        f" ({n_eps * env.config.max_steps / t_sweep:,.0f} env-steps/s incl. compiles)"
    )
    if args.json:
        out = {
            "protocol": {"steps": env.config.max_steps, "dt": env.config.dt,
                         "threshold": PHI_THRESHOLD, "feasible_below": args.feasible_below,
                         "episodes": args.episodes,
                         "counts": counts, "seed": args.seed},
            "subcover": subcover.table_to_json(table),
            "feasible": {str(n): [domains[i].name for i in by_n[n]] for n in args.counts},
            "results": order,
            "best": best,
            "wall_s": wall,
        }  # fmt: skip
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=float)


if __name__ == "__main__":
    main()
