"""Success, convergence time and closest approach against the separation layer's D (beyond the
paper).

Every method runs Table 1's episodes (the same start lines per agent count as ``eval.py``, the
feasible pairs of ``--domains``) with :mod:`jaxcover.safety`'s layer defending D = each of
``--distances`` (0: off). The distances are one vmapped axis of one compiled program per method
and agent count (D is traced), so a sweep costs one compile per cell, not one per distance:

    python bench/separation_sweep.py [--episodes 200] [--agents 5,6,7,8,9] [--policy PATH]
        [--distances 0 0.25 0.5 0.75 1 1.5] [--domains train]

Prints Markdown tables, per distance, for the policy and the controller at each count: the
paper's success / mean convergence time, and the closest approach of two agents over all
episodes (the minimum, and the share of episodes that come closer than the distance itself).
"""

from __future__ import annotations

import os
import time

import jax.numpy as jnp
import numpy as np
from _common import sweep_parser, sweep_runner, table1_episodes

from jaxcover import metrics
from jaxcover import safety as S
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv
from jaxcover.evalcli import load_policy_for_eval

DISTANCES = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5)


def main(argv=None):
    ap = sweep_parser(__doc__)
    ap.add_argument("--distances", type=float, nargs="+", default=list(DISTANCES), metavar="D")
    a = ap.parse_args(argv)
    if any(not (d >= 0 and np.isfinite(d)) for d in a.distances):
        ap.error(f"--distances must be finite and >= 0 (m), got {a.distances}")
    dist = jnp.asarray(a.distances, jnp.float32)
    policy, cfg = load_policy_for_eval(a.policy)
    methods = {"policy": policy, "controller": make_controller_policy(cfg.controller)}
    env = CoverageEnv(cfg.env)
    t0 = time.perf_counter()
    cells = {}  # (method, n) -> per distance (success, mean time, min approach, share closer)
    for n, env_n, keys, params in table1_episodes(env, a.domains, a.agents, a.episodes, a.seed):
        for m, pol in methods.items():
            run = sweep_runner(
                env_n,
                lambda d, pol=pol, dt=env_n.config.dt: S.with_avoidance(pol, d, dt),
                lambda traj: (traj.phi, traj.motion.min_separation),
                motion=True,
            )
            phi, sep = (np.asarray(x) for x in run(dist, keys, params))
            out = []
            for d, curves, r in zip(a.distances, phi, sep, strict=True):
                s = metrics.summarize(*metrics.success_and_time(curves, env.config.dt))
                closer = float(np.mean(r < d)) if d > 0 else float("nan")
                out.append((s["success_rate"], s["convergence_time_mean"], float(r.min()), closer))
            cells[m, n] = out
    wall = time.perf_counter() - t0
    counts = sorted({n for _, n in cells})
    head = [f"n={n} {m}" for n in counts for m in methods]
    print(
        f"# {a.episodes} episodes per count, domains {a.domains}, policy {os.path.relpath(a.policy)}"
    )
    pct = lambda x: "-" if np.isnan(x) else f"{100 * x:.1f}%"
    tables = (
        ("success / mean convergence time (s), the paper's metric",
         lambda c: f"{100 * c[0]:.1f}% / " + ("-" if np.isnan(c[1]) else f"{c[1]:.2f}")),
        ("closest approach of two agents, all episodes: minimum (m) / share closer than D",
         lambda c: f"{c[2]:.2f} / {pct(c[3])}"),
    )  # fmt: skip
    for title, cell in tables:
        print(f"\n{title}\n")
        print("| D (m) | " + " | ".join(head) + " |")
        print("|---" * (len(head) + 1) + "|")
        for i, d in enumerate(a.distances):
            row = [cell(cells[m, n][i]) for n in counts for m in methods]
            print(f"| {d:g} | " + " | ".join(row) + " |")
    print(f"\n({wall:.0f} s with compiles)")


if __name__ == "__main__":
    main()
