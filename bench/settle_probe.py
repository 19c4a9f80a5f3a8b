"""The settling base, with and without a learned correction (an ablation, no retraining).

``network.residual_settle`` r and ``residual_settle_ratio`` k scale the potential force f of a
residual actor's base controller by clip(k c |v| / |f|, r, 1) (:func:`jaxcover.networks.
settle_scale`). This probe evaluates, beside the classical controller and on Table 1's episodes
(``eval.py``'s protocol: the feasible pairs of ``--domains``, ``--episodes`` per agent count):

* ``policy``: the residual actor as trained;
* ``policy+settle R:K``: the same weights on the settling base;
* ``base R:K``: the settling base alone (the controller with the force cut; no correction).

    python bench/settle_probe.py [--policy policies/residual.msgpack] [--settle 0.125:4 ...]
        [--agents 5,6,7,8,9] [--episodes 1000] [--domains train|heldout_large|...]

Prints success%, mean convergence time, the paired time ratio to the controller and per-pair
success / mean time, one line per method and agent count.
"""

from __future__ import annotations

import argparse
import time

from jaxcover import evalcli
from jaxcover.controller import make_controller_policy
from jaxcover.networks import make_base_policy


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--policy", default=evalcli.RESIDUAL_POLICY, help="a residual actor")
    ap.add_argument("--settle", nargs="+", default=["0.125:4"], metavar="R:K")
    ap.add_argument("--agents", default="5,6,7,8,9")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--domains", default="train")
    ap.add_argument("--no-policy", action="store_true", help="only the controller and the bases")
    args = ap.parse_args(argv)
    agents = tuple(int(x) for x in args.agents.split(","))
    try:
        settles = [evalcli.parse_settle(s) for s in args.settle]
        policy, cfg = evalcli.load_policy_for_eval(args.policy)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    if not cfg.network.residual:
        raise SystemExit(f"error: {args.policy!r} is not a residual actor")
    pols = {"controller": make_controller_policy(cfg.controller)}
    if not args.no_policy:
        pols["policy"] = policy
    for spec, settle in zip(args.settle, settles, strict=True):
        if not args.no_policy:
            pols[f"policy+settle {spec}"] = evalcli.load_policy_for_eval(
                args.policy, settle=settle
            )[0]
        net = evalcli.with_settle(cfg.network, settle)
        pols[f"base {spec}"] = make_base_policy(net, cfg.controller)
    t0 = time.perf_counter()
    rows, _ = evalcli.evaluate_methods(pols, cfg.env, args.domains, agents, args.episodes)
    width = max(len(m) for m in pols)
    for r in rows:
        pairs = " ".join(
            f"{name}={100 * e['success_rate']:.0f}%/{e['convergence_time_mean']:.1f}"
            for name, e in r["per_domain"].items()
        )
        print(
            f"n={r['agents']} {r['method']:<{width}} {100 * r['success_rate']:5.1f}% "
            f"{r['convergence_time_mean']:6.2f} s  paired {r['paired_time_ratio']:.2f} | {pairs}"
        )
    print(f"({time.perf_counter() - t0:.0f} s)")
    return rows


if __name__ == "__main__":
    main()
