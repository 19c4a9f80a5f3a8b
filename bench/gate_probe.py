"""A trained residual actor re-evaluated with a speed-only gate on its correction (a probe).

The gate ``tanh(|v| / g)`` (``network.residual_gate=g``, ``residual_gate_on_action=false``)
has no parameters, so any residual actor can be run under it without retraining: this shows
whether a failure comes from rest points where the correction holds the agents against the
controller's force (session 8: the ungated planner-cloned actor on pentagon/7). For each gate
and (domain, n) pair, ``--episodes`` episodes from the same start lines (key ``--seed``):

    git show c71059d:policies/residual.msgpack > /tmp/session7.msgpack
    python bench/gate_probe.py --policy /tmp/session7.msgpack --gates 0 0.2 1 2 4 \\
        --pairs pentagon/7 hexagon/7 train_random104/7 square/8 pentagon/8 square/9

Gate 0 is the policy as trained. Prints success% / mean convergence time (s) per pair, and the
controller's.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import jax
import numpy as np

from jaxcover import checkpoint, domains
from jaxcover import evaluation as EV
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv
from jaxcover.networks import make_actor_policy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import parse_pair  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--policy", default="policies/residual.msgpack")
    ap.add_argument("--gates", type=float, nargs="+", default=[0.0, 1.0, 2.0])
    ap.add_argument("--pairs", type=parse_pair, nargs="+", default=[("pentagon", 7), ("square", 8)])
    ap.add_argument("--episodes", type=int, default=100, help="episodes per pair")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    actor_params, cfg, _ = checkpoint.load_policy(args.policy)
    if not cfg.network.residual:
        raise SystemExit(f"{args.policy}: not a residual actor, there is no correction to gate")
    methods = {"controller": make_controller_policy(cfg.controller)}
    for g in args.gates:
        net = cfg.network
        if g > 0:
            net = dataclasses.replace(net, residual_gate=g, residual_gate_on_action=False)
        label = "as trained" if g == 0 else f"gate {g:g} m/s"
        methods[label] = make_actor_policy(net, actor_params, ctrl_cfg=cfg.controller)

    rows = {m: [] for m in methods}
    for name, n in args.pairs:
        dom = domains.load_domains(name)[0]
        env = EV.trimmed_env(CoverageEnv(cfg.env), n)
        for m, policy in methods.items():
            fn = EV.make_episode_fn(env, policy)
            res = EV.run_episodes(env, fn, jax.random.PRNGKey(args.seed), [dom], n, args.episodes)
            tm = f"{np.nanmean(res.time):.2f}" if res.success.any() else "-"
            rows[m].append(f"{100 * res.success.mean():.0f}% / {tm}")
    head = [f"{d}/{n}" for d, n in args.pairs]
    print(f"\n{args.policy}, {args.episodes} episodes per pair\n")
    print("| actor | " + " | ".join(head) + " |")
    print("|---|" + "---|" * len(head))
    for m, cells in rows.items():
        print(f"| {m} | " + " | ".join(cells) + " |")
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
