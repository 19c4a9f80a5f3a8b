"""Which basin of Phi does a count-general layout rule reach from the paper's start lines?

For every feasible (domain, n) pair, the same ``--starts`` start lines (the env's reset: agents
at rest on a line below the domain) are handed to three procedures, and the table prints the
share of starts that end below the success threshold 0.15:

* **controller**: the classical controller (eqn:fi, calibrated gains) for the full 30 s, scored
  by the paper's success criterion (:func:`jaxcover.metrics.success_and_time`);
* **descent**: kinematic Adam descent of Phi (eqn:energy-total) on the positions, started at
  the line, as in :func:`jaxcover.subcover.min_potential` (the basin the gradient field picks
  without dynamics);
* **Lloyd + descent**: ``--lloyd`` iterations of Lloyd's algorithm (each agent moves to the
  centroid of its Voronoi cell in the polygon, cells estimated from ``--samples`` uniform points
  inside it; an agent with an empty cell jumps to its nearest sample), then the same descent.
  A centroidal Voronoi layout needs no per-domain search and exists for any n, so it is the
  natural count-general candidate for the layout a zero-shot actor lacks.

Two further columns check :mod:`jaxcover.subcover`'s minimum-Phi estimate (64 uniform random
starts) against this independent family of starts: the lowest Phi Lloyd + descent reaches, and
whether it undercuts the estimate by more than 1e-4 (``LOWER``).

    python bench/layout_basins.py [--domains train] [--counts 5 6 7 8 9] [--starts 64]
        [--lloyd 60] [--samples 4000] [--all-pairs]
"""

from __future__ import annotations

import argparse
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxcover import domains as D
from jaxcover import evalcli, layout, tasks
from jaxcover import evaluation as EV
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.metrics import PHI_THRESHOLD, success_and_time
from jaxcover.rollout import batched_rollout
from jaxcover.subcover import DEFAULT_LR, DEFAULT_STEPS, descend, sample_inside


def lloyd(pos0, samples, iters: int):
    """``iters`` Lloyd steps: each agent to the centroid of the samples (all inside) nearest to it
    (:func:`jaxcover.layout.lloyd` with unit weights)."""
    n = pos0.shape[0]
    return layout.lloyd(pos0, jnp.ones((n,), bool), samples, jnp.ones(samples.shape[:1]), iters)


def _descend(params, pos, n):
    """(Phi, positions) at the end of the subcover search's descent (:func:`jaxcover.subcover.
    descend`; its final point, not the best seen)."""
    p, phi = descend(pos, jnp.ones((n,), bool), params, DEFAULT_STEPS, DEFAULT_LR)
    return phi, p


@partial(jax.jit, static_argnames=("n", "iters"))
def lloyd_layouts(params, pos0, samples, n: int, iters: int):
    """Lloyd + descent from each start (S, n, 2): (Phi (S,), layouts (S, n, 2)); agent i of a
    start ends at row i of its layout."""
    return jax.vmap(lambda p: _descend(params, lloyd(p, samples, iters), n))(pos0)


@partial(jax.jit, static_argnames=("n", "iters"))
def basins(params, pos0, samples, n: int, iters: int):
    """(Phi after descent from the line, Phi after Lloyd + descent), one per start."""
    plain, _ = jax.vmap(lambda p: _descend(params, p, n))(pos0)
    cvt, _ = lloyd_layouts(params, pos0, samples, n, iters)
    return plain, cvt


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--domains", default="train")
    ap.add_argument("--counts", type=int, nargs="+", default=[5, 6, 7, 8, 9])
    ap.add_argument("--starts", type=int, default=64, help="start lines per pair")
    ap.add_argument("--lloyd", type=int, default=60, help="Lloyd iterations")
    ap.add_argument("--samples", type=int, default=4000, help="points per polygon for the cells")
    ap.add_argument("--all-pairs", action="store_true", help="the infeasible pairs too")
    args = ap.parse_args(argv)
    if min(args.starts, args.lloyd, args.samples) < 1:
        ap.error("--starts, --lloyd and --samples must be >= 1")
    t0 = time.perf_counter()
    env_cfg, ctrl_cfg = EnvConfig(max_agents=max(args.counts)), ControllerConfig()
    domain_list = D.load_domains(args.domains)
    feas = evalcli.feasibility_table(domain_list, args.counts)
    ctrl = make_controller_policy(ctrl_cfg)
    print(
        "| pair | min Phi (subcover) | controller | descent | Lloyd + descent "
        "| lowest, Lloyd + descent | |"
    )
    print("|---|---|---|---|---|---|---|")
    rows = []
    for n in args.counts:
        keep, _ = EV.feasible_domains(domain_list, n, feas)
        pairs = domain_list if args.all_pairs else keep
        if not pairs:
            continue
        env = EV.trimmed_env(CoverageEnv(env_cfg), n)
        run_ctrl = jax.jit(
            lambda p, s, env=env: batched_rollout(env, ctrl, jax.random.PRNGKey(0), p, start=s).phi
        )
        for d in pairs:
            params = tasks.params_for(env_cfg, [(d, n)] * args.starts)
            keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(1), n), args.starts)
            start, _ = jax.vmap(env.reset)(keys, params)
            ok, _ = success_and_time(run_ctrl(params, start), env_cfg.dt)
            one = jax.tree.map(lambda x: x[0], params)
            samples = sample_inside(one.polygon, jax.random.PRNGKey(7), (args.samples,))
            plain, cvt = jax.device_get(
                basins(one, start.pos[:, :n], samples, n=n, iters=args.lloyd)
            )
            min_phi = feas[f"{d.name}:{n}"]["min_phi"]
            row = {
                "pair": f"{d.name}/{n}",
                "min_phi": min_phi,
                "controller": float(np.mean(ok)),
                "descent": float(np.mean(plain < PHI_THRESHOLD)),
                "lloyd_descent": float(np.mean(cvt < PHI_THRESHOLD)),
                "lowest_lloyd_descent": float(np.min(cvt)),
            }
            rows.append(row)
            flag = "LOWER" if row["lowest_lloyd_descent"] < min_phi - 1e-4 else ""
            print(
                f"| {row['pair']} | {min_phi:.4f} | {100 * row['controller']:.0f}% "
                f"| {100 * row['descent']:.0f}% | {100 * row['lloyd_descent']:.0f}% "
                f"| {row['lowest_lloyd_descent']:.4f} | {flag} |",
                flush=True,
            )
    print(f"({time.perf_counter() - t0:.0f} s)")
    return rows


if __name__ == "__main__":
    main()
