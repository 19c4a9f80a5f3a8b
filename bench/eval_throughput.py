"""Wall-clock of the default evaluation (episodes x agent counts x methods), split by method.

    python bench/eval_throughput.py [--policy PATH] [--episodes 1000] [--agents 5,6,7,8,9]
                                    [--baseline] [--layout switch]

Prints a Markdown table: per method and agent count, compile+run seconds and episodes/s, for the
default evaluation path (each agent count with exactly n agent slots, the controller on the
batch-minor kernel). ``--baseline`` also times, in the same run, the plain path (every count
padded to max_agents, the controller through the vmapped env) and prints the ratio.
``--layout`` times ``eval.py --layout``'s hybrid instead of the policy (the policy file's layout
settings); its ``--baseline`` is the naive evaluation of it: the same trimmed path with the
plans made inside the jitted, vmapped rollout (so every episode computes both the tracking law
and the actor), the lowest Phi of 12 restarts and the sqrt tracking profile
alone (``restarts=12,select=lowest,settle=0``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

from jaxcover import domains as D
from jaxcover import evalcli, methods
from jaxcover import evaluation as EV
from jaxcover.config import LayoutConfig
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.methods import SHIPPED_POLICY, feasibility_table, load_policy_for_eval


def _untagged(policy):
    """The same policy without the controller tag, so evaluation takes the vmapped-env path."""
    return lambda key, obs, params: policy(key, obs, params)


class _PlanInJit:
    """A PlannedPolicy without ``make_plans``: evaluation plans inside the vmapped rollout."""

    def __init__(self, planned):
        self.planned, self.init_plan = planned, planned.init_plan

    def __call__(self, key, obs, params, plan):
        return self.planned(key, obs, params, plan)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--policy", default=SHIPPED_POLICY if os.path.exists(SHIPPED_POLICY) else None)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--agents", type=evalcli._agents, default=(5, 6, 7, 8, 9))
    ap.add_argument("--baseline", action="store_true", help="also time the plain path")
    ap.add_argument("--layout", choices=("switch",), help="time eval.py --layout's hybrid")
    a = ap.parse_args()
    agents = list(a.agents)
    lcfg = LayoutConfig()
    if a.policy:
        policy, cfg = load_policy_for_eval(a.policy)
        if a.layout and cfg.network.obs_plan:  # as eval.py
            sys.exit("--layout: this policy plans its own layout (network.obs_plan)")
        env_cfg, lcfg, pols = (
            cfg.env,
            cfg.layout,
            {"policy": policy, "controller": make_controller_policy(cfg.controller)},
        )
    else:
        env_cfg, pols = EnvConfig(), {"controller": make_controller_policy()}
    base_pols = pols
    if a.layout:
        pols = methods.with_layout(pols, lcfg)
    env = CoverageEnv(env_cfg)
    doms = D.train_domains()
    feas = feasibility_table(doms, agents)
    variants = [("default", True)] + ([("baseline", False)] if a.baseline else [])
    totals = {}
    key = jax.random.PRNGKey(0)  # eval.py's default --seed
    print(f"device: {jax.devices()[0].device_kind}; episodes per agent count: {a.episodes}")
    print("| path | method | agents | seconds (incl. compile) | episodes/s |")
    print("|---|---|---|---|---|")
    for label, fast in variants:
        t_all = time.perf_counter()
        # baseline: hide the controller tag (vmapped-env path), one padded program per method;
        # with --layout, the hybrid's plans inside the jitted rollout (trimmed as the default)
        run_pols = pols
        if not fast and a.layout:
            old = LayoutConfig(restarts=12, select="lowest", settle=0.0)  # the naive planner
            run_pols = methods.with_layout(base_pols, old)
            run_pols = {m: p if m == "controller" else _PlanInJit(p) for m, p in run_pols.items()}
            fast = True
        elif not fast:
            run_pols = {m: _untagged(p) for m, p in pols.items()}
        fns = {m: EV.make_episode_fn(env, p) for m, p in run_pols.items()}
        for n in agents:
            keep, _ = EV.feasible_domains(doms, n, feas)
            if not keep:
                continue
            for method, fn in fns.items():
                env_n = env
                if fast and method != "controller":  # as EV.evaluate: trim the padding
                    env_n = EV.trimmed_env(env, n)
                    fn = EV.make_episode_fn(env_n, run_pols[method])
                t0 = time.perf_counter()
                # eval.py's episodes (its start lines decide the hybrid's restarts and split)
                EV.run_episodes(env_n, fn, EV.count_key(key, n), keep, n, a.episodes)
                s = time.perf_counter() - t0
                print(f"| {label} | {method} | {n} | {s:.2f} | {a.episodes / s:.0f} |", flush=True)
        totals[label] = time.perf_counter() - t_all
        print(f"| {label} | total | | {totals[label]:.2f} | |", flush=True)
    if a.baseline:
        print(f"speed-up default vs baseline: {totals['baseline'] / totals['default']:.2f}x")


if __name__ == "__main__":
    main()
