"""The planner expert's own success and time for several tracking settings (a probe).

The cloned actor is bounded by its expert, so the expert's settings matter. For each setting
(``gain,alpha,blend,sweeps`` of :class:`jaxcover.planner.PlannerConfig`) and agent count, the
expert runs on the feasible training pairs as ``eval.py`` does (episode i on pair i mod P),
with targets for every pair it is evaluated on; the start lines come from ``PRNGKey(--seed)``
at every count (``eval.py`` folds the count into its key, so its episodes differ).

    python bench/planner_variants.py --episodes 100 --counts 5 6 7 8 9 \\
        --settings 4,0.5,0.5,3 4,0.5,0.1,3 4,0.5,0.02,3 8,0.5,0.02,3 4,0.8,0.5,3 4,0.5,0.02,0

Prints success% / mean convergence time (s) per count and setting, and the controller's.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np
from _common import success_time_cells

from jaxcover import domains, planner
from jaxcover import evaluation as EV
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.evalcli import feasibility_table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--domains", default="train")
    ap.add_argument("--counts", type=int, nargs="+", default=[6, 8, 9])
    ap.add_argument("--episodes", type=int, default=100, help="episodes per count")
    ap.add_argument("--settings", nargs="+", default=["4,0.5,0.5,3", "4,0.5,0.02,3"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    doms = domains.load_domains(args.domains)
    env = CoverageEnv(EnvConfig(max_agents=max(args.counts)))
    ctrl = ControllerConfig()
    feas = feasibility_table(doms, args.counts)
    methods = {"controller": None} | {s: s for s in args.settings}
    succ = {m: [] for m in methods}
    tconv = {m: [] for m in methods}
    groups, counts = [], []  # counts: the ones evaluated
    for n in args.counts:
        keep, _ = EV.feasible_domains(doms, n, feas)
        if not keep:  # as eval.py: a count without an l_d-subcover on these domains is skipped
            print(f"n={n}: no domain admits an l_d-subcover, skipped")
            continue
        counts.append(n)
        table = planner.make_target_table([(d, n) for d in keep], env.config.max_agents)
        for m, s in methods.items():
            if s is None:
                pol = make_controller_policy(ctrl)
            else:
                g, a, b, sw = s.split(",")
                cfg = planner.PlannerConfig(
                    gain=float(g), alpha=float(a), blend=float(b), sweeps=int(sw)
                )
                pol = planner.make_planner_policy(table, cfg, ctrl)
            res = EV.run_episodes(
                env,
                EV.make_episode_fn(env, pol),
                jax.random.PRNGKey(args.seed),
                keep,
                n,
                args.episodes,
            )
            succ[m].append(res.success)
            tconv[m].append(res.time)  # NaN where failed
        groups.append(np.full(args.episodes, n))
    groups = np.concatenate(groups)
    print(
        f"planner settings on {args.domains} (feasible pairs), {args.episodes} episodes per count"
    )
    print(
        "| method (gain,alpha,blend,sweeps) | " + " | ".join(f"n={n}" for n in counts) + " | all |"
    )
    print("|---|" + "---|" * (len(counts) + 1))
    for m in methods:
        cells, total = success_time_cells(
            np.concatenate(succ[m]), np.concatenate(tconv[m]), groups, counts, t=".2f"
        )
        print(f"| {m} | " + " | ".join(cells) + f" | {total} |")
    print(f"({time.perf_counter() - t0:.0f}s)")


if __name__ == "__main__":
    main()
