"""Do the evaluation's time bounds hold for the fastest method here, the planner expert?

The planner (``eval.py --policy planner``: every pair's minimum-Phi targets, assignment and
tracking) runs ``--episodes`` episodes per agent count on the feasible pairs of ``--domains``
(episode i on pair i mod P, as ``eval.py``). Per count it prints how many successful episodes
beat the issue's rest-to-rest reference time (``lower_bound``) and the strict bound
(``strict_lower_bound``), and the smallest time / bound ratio of each:

    python bench/time_bounds.py [--episodes 200] [--counts 5 6 7 8 9] [--domains train]

A strict bound is never beaten (``tests/test_planner.py`` checks that on 16 episodes); the
rest-to-rest reference is, by episodes that reach Phi < 0.15 moving or short of the
l_d/2-shrunk domain.
"""

from __future__ import annotations

import argparse
import time

import jax

from jaxcover import domains
from jaxcover import evaluation as EV
from jaxcover.controller import ControllerConfig
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.evalcli import _planner_policy, feasibility_table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--counts", type=int, nargs="+", default=[5, 6, 7, 8, 9])
    ap.add_argument("--domains", default="train")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    env_cfg = EnvConfig()
    env = CoverageEnv(env_cfg)
    dl = domains.load_domains(a.domains)
    feas = feasibility_table(dl, a.counts)
    fn = EV.make_episode_fn(env, _planner_policy(env_cfg, ControllerConfig(), a.domains, a.counts))
    print(
        "| n | successes | beat rest-to-rest | min time / rest-to-rest | beat strict "
        "| min time / strict |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for n in a.counts:
        keep, _ = EV.feasible_domains(dl, n, feas)
        if not keep:
            continue
        key = EV.count_key(jax.random.PRNGKey(0), n)
        r = EV.run_episodes(env, fn, key, keep, n, a.episodes)
        ok = r.success
        if not ok.any():
            print(f"| {n} | 0 | - | - | - | - |")
            continue
        rest = r.time[ok] / r.lower_bound[ok]
        strict = r.time[ok] / r.strict_lower_bound[ok]
        print(
            f"| {n} | {int(ok.sum())} | {int((rest < 1).sum())} | {rest.min():.3f} "
            f"| {int((strict < 1).sum())} | {strict.min():.3f} |"
        )
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
