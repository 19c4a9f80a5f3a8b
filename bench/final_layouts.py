"""Which layout does a closed loop end in? (a probe of zero-shot failures)

For each (domain, n) pair, runs ``--episodes`` episodes of the classical controller (eqn:fi) and
of each policy given (``--policy``, comma-separated files or run directories) and counts, at the
end of each episode, the *inner* agents: those deeper inside the domain than l_d (signed distance
below -l_d). A ring of agents along the boundary sits about l_d / 2 inside, so the count tells a
ring apart from a ring with agents in its middle. Prints, per pair and method, the success rate
(the paper's criterion), the median final Phi, and how many episodes ended with 0, 1, 2, ...
inner agents; the first column gives the inner count of the pair's minimum-Phi configuration
(:func:`jaxcover.subcover.min_potential`, the planner's targets).

Session 13 found with it why cloned actors fail on heptagon/7, which they never saw: the minimum
is a ring of six with one agent in the middle (like heptagon/8's ring of seven plus one), and the
controller ends there in most episodes, while the actor fills the ring first and leaves the
middle empty (Phi about 0.35, a rest point the controller then holds).

    python bench/final_layouts.py [--policy policies/residual.msgpack] [--pairs heptagon/7 ...]
        [--episodes 200]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import numpy as np

from jaxcover import domains as D
from jaxcover import evalcli, subcover, tasks
from jaxcover import evaluation as EV
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv
from jaxcover.geometry import signed_distance
from jaxcover.metrics import success_and_time
from jaxcover.rollout import batched_rollout

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import parse_pair  # noqa: E402


def inner_count(polygon, pos, l_d) -> np.ndarray:
    """Agents deeper inside than l_d, per configuration: pos (..., n, 2) -> (...)."""
    flat = np.asarray(pos, np.float32).reshape(-1, 2)
    sd = np.asarray(signed_distance(polygon, flat)).reshape(np.shape(pos)[:-1])
    return np.sum(sd < -l_d, axis=-1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--policy", default=evalcli.RESIDUAL_POLICY, help="policy files, comma-separated"
    )
    ap.add_argument(
        "--pairs", type=parse_pair, nargs="+", default=[("heptagon", 7), ("heptagon", 8)]
    )
    ap.add_argument("--episodes", type=int, default=200)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")
    t0 = time.perf_counter()
    methods, cfgs = {}, []
    for path in args.policy.split(","):
        methods[path], cfg = evalcli.load_policy_for_eval(path)
        cfgs.append(cfg)
    env_cfg = cfgs[0].env
    if any(c.env != env_cfg for c in cfgs):
        raise SystemExit("error: the policies were trained with different env settings")
    methods = {"controller": make_controller_policy(cfgs[0].controller), **methods}
    top = max(n for _, n in args.pairs)
    if top > env_cfg.max_agents:
        raise SystemExit(
            f"error: wrong agent count {top}: the policy supports {env_cfg.max_agents}"
        )
    rows = []
    print(
        "| pair | min Phi (inner agents) | method | success | median end Phi | end inner agents |"
    )
    print("|---|---|---|---|---|---|")
    for name, n in args.pairs:
        d = D.domain_by_name(name)
        env = EV.trimmed_env(CoverageEnv(env_cfg), n)
        params = tasks.params_for(env.config, [(d, n)] * args.episodes)
        l_d = float(np.asarray(params.l_d)[0])
        poly = d.polygon()
        key = jax.random.fold_in(jax.random.PRNGKey(0), n)
        phi_min, pos_min = subcover.min_potential(poly, n, key, return_positions=True)
        inner_min = int(inner_count(poly, pos_min, l_d))
        for m, pol in methods.items():
            run = jax.jit(lambda k, p, pol=pol, env=env: batched_rollout(env, pol, k, p))
            tr = jax.device_get(run(jax.random.PRNGKey(0), params))
            ok, _ = success_and_time(np.asarray(tr.phi), env_cfg.dt)
            inner = inner_count(poly, np.asarray(tr.final_state.pos), l_d)
            hist = np.bincount(inner, minlength=n + 1)
            row = {
                "pair": f"{d.name}/{n}",
                "min_phi": phi_min,
                "min_inner": inner_min,
                "method": m,
                "success_rate": float(np.mean(ok)),
                "end_phi_median": float(np.median(np.asarray(tr.phi)[:, -1])),
                "end_inner_histogram": hist.tolist(),
            }
            rows.append(row)
            cells = ", ".join(f"{k}: {c}" for k, c in enumerate(hist) if c)
            print(
                f"| {row['pair']} | {phi_min:.3f} ({inner_min}) | {m} | "
                f"{100 * row['success_rate']:.1f}% | {row['end_phi_median']:.3f} | {cells} |"
            )
    print(f"({time.perf_counter() - t0:.0f} s)")
    return rows


if __name__ == "__main__":
    main()
