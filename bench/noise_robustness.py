"""Success and convergence time under sensor and actuation noise (beyond the paper).

Every method runs Table 1's episodes (the same start lines per agent count as ``eval.py``, the
feasible pairs of ``--domains``) at several noise levels (:mod:`jaxcover.robustness`: stds of the
measured positions and velocities the observation is computed from, and of a disturbance on the
commanded acceleration). The levels are one vmapped axis of one compiled program per method
and agent count (the stds are traced), so a sweep costs one compile per cell, not one per level:

    python bench/noise_robustness.py [--episodes 200] [--agents 5,6,7,8,9] [--policy PATH]
        [--levels pos=0.01 pos=0.03 act=0.3 ...] [--domains train]

Prints two Markdown tables, per level, for the policy and the controller at each count and
their mean over the counts: the paper's success / mean convergence time (below 0.15 before 30 s
and staying below), and how often and how soon Phi first dips below 0.15 at all (under noise a
run can reach a subcover and be shaken out of it again).
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax.numpy as jnp
import numpy as np
from _common import sweep_parser, sweep_runner, table1_episodes

from jaxcover import metrics
from jaxcover import robustness as R
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv
from jaxcover.evalcli import load_policy_for_eval

LEVELS = (
    "pos=0",
    "pos=0.01",
    "pos=0.03",
    "pos=0.1",
    "vel=0.05",
    "vel=0.2",
    "act=0.1",
    "act=0.3",
    "act=1",
    "pos=0.03,vel=0.05,act=0.3",
)


def main(argv=None):
    ap = sweep_parser(__doc__)
    ap.add_argument("--levels", nargs="+", default=list(LEVELS), metavar="pos=S,vel=S,act=S")
    a = ap.parse_args(argv)
    levels = [R.parse_noise(s) for s in a.levels]
    stds = jnp.asarray([dataclasses.astuple(lv) for lv in levels], jnp.float32)
    policy, cfg = load_policy_for_eval(a.policy)
    methods = {"policy": policy, "controller": make_controller_policy(cfg.controller)}
    env = CoverageEnv(cfg.env)
    t0 = time.perf_counter()
    # (method, n) -> per level (success rate, mean time, share first below 0.15, mean first time)
    cells = {}
    for n, env_n, keys, params in table1_episodes(env, a.domains, a.agents, a.episodes, a.seed):
        for m, pol in methods.items():
            noisy = lambda std, pol=pol, e=env_n: R.with_noise(e, pol, std[0], std[1], std[2])
            phi = np.asarray(sweep_runner(env_n, noisy, lambda traj: traj.phi)(stds, keys, params))
            out = []
            for curves in phi:
                s = metrics.summarize(*metrics.success_and_time(curves, env.config.dt))
                below = curves[:, :-1] < metrics.PHI_THRESHOLD  # before the last sample
                first = np.argmax(below, axis=1) * env.config.dt
                reached = below.any(axis=1)
                t = float(np.mean(first[reached])) if reached.any() else float("nan")
                out.append((s["success_rate"], s["convergence_time_mean"], reached.mean(), t))
            cells[m, n] = out
    wall = time.perf_counter() - t0
    counts = sorted({n for _, n in cells})
    head = [f"n={n} {m}" for n in counts for m in methods] + [f"mean {m}" for m in methods]
    policy_name = os.path.relpath(a.policy)
    print(f"# {a.episodes} episodes per count, domains {a.domains}, policy {policy_name}")
    fmt = lambda s, t: f"{100 * s:.1f}% / " + ("-" if np.isnan(t) else f"{t:.2f}")
    for title, j in (
        ("success / mean convergence time (s), the paper's metric", 0),
        ("first below 0.15 before 30 s: share / mean first time (s)", 2),
    ):
        print(f"\n{title}\n")
        print("| noise (pos m, vel m/s, act m/s^2) | " + " | ".join(head) + " |")
        print("|---" * (len(head) + 1) + "|")
        for i, lv in enumerate(levels):
            row = [fmt(*cells[m, n][i][j : j + 2]) for n in counts for m in methods]
            for m in methods:
                s = np.mean([cells[m, n][i][j] for n in counts])
                t = [cells[m, n][i][j + 1] for n in counts]
                row.append(fmt(s, np.nan if np.all(np.isnan(t)) else np.nanmean(t)))
            print(f"| {lv.pos:g}, {lv.vel:g}, {lv.act:g} | " + " | ".join(row) + " |")
    print(f"\n({wall:.0f} s with compiles)")


if __name__ == "__main__":
    main()
