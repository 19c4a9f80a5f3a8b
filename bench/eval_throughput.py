"""Wall-clock of the default evaluation (episodes x agent counts x methods), split by method.

    python bench/eval_throughput.py [--policy PATH] [--episodes 1000] [--agents 5,6,7,8,9]

Prints a Markdown table: per method and agent count, compile+run seconds and episodes/s.
"""

from __future__ import annotations

import argparse
import os
import time

import jax

from jaxcover import domains as D
from jaxcover import evaluation as EV
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.evalcli import SHIPPED_POLICY, feasibility_table, load_policy_for_eval


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--policy", default=SHIPPED_POLICY if os.path.exists(SHIPPED_POLICY) else None)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--agents", default="5,6,7,8,9")
    a = ap.parse_args()
    agents = [int(x) for x in a.agents.split(",")]
    if a.policy:
        policy, cfg = load_policy_for_eval(a.policy)
        env_cfg, pols = (
            cfg.env,
            {"policy": policy, "controller": make_controller_policy(cfg.controller)},
        )
    else:
        env_cfg, pols = EnvConfig(), {"controller": make_controller_policy()}
    env = CoverageEnv(env_cfg)
    doms = D.train_domains()
    feas = feasibility_table(doms, agents, env_cfg)
    rows = []
    t_all = time.perf_counter()
    for method, pol in pols.items():
        fn = EV.make_episode_fn(env, pol)
        for n in agents:
            keep, _ = EV.feasible_domains(doms, n, feas)
            if not keep:
                continue
            t0 = time.perf_counter()
            EV.run_episodes(env, fn, jax.random.PRNGKey(n), keep, n, a.episodes)
            rows.append((method, n, time.perf_counter() - t0))
    total = time.perf_counter() - t_all
    print(f"device: {jax.devices()[0].device_kind}; episodes per agent count: {a.episodes}")
    print("| method | agents | seconds (incl. compile) | episodes/s |")
    print("|---|---|---|---|")
    for m, n, s in rows:
        print(f"| {m} | {n} | {s:.2f} | {a.episodes / s:.0f} |")
    print(f"| total | | {total:.2f} | |")


if __name__ == "__main__":
    main()
