"""Ensembles of residual actors whose correction is damped where the members disagree (a probe).

Each member k gives a correction c_k = a_k - a_ctrl on top of the controller's action (its own
speed gate included). The ensemble acts with

    a = a_ctrl + w * mean_k(c_k),    w = 1 / (1 + (d / sigma)^2),
    d = sqrt(mean_k |c_k - mean_k(c_k)|^2)  (per agent and step, m/s^2),

so where the seeds agree (the layouts they all cloned) it is their mean action, and where they
disagree (a count none of them saw, session 13: seeds are a lottery at zero-shot n = 7) it falls
back towards the controller. ``sigma`` 0 means no damping (the plain mean). No retraining; the
members must share the env, controller and network settings. Table 1 protocol (``eval.py``'s
evaluation over the feasible training pairs, ``--episodes`` per agent count, the controller
beside it):

    python train.py --config configs/planner.yaml --set seed=1 --out runs/p-seed1  # ~20 min
    python bench/ensemble_probe.py --members policies/residual.msgpack,runs/p-seed1 \\
        --sigmas 0 0.5 0.15 --episodes 1000

(``bench/results/ensemble_probe.txt``; the shipped policy is the same config's seed 0.)

Prints success%, mean convergence time, the ratio to the controller's mean and the paired ratio
(the episodes both solve) per ensemble and agent count.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from jaxcover import checkpoint, evalcli
from jaxcover.controller import make_controller_policy
from jaxcover.networks import Actor, base_action


def make_ensemble_policy(net_cfg, ctrl_cfg, member_params, sigma: float):
    """``policy(key, obs, env_params) -> action``: the damped mean of the members' corrections."""
    actor = Actor(net_cfg)

    def policy(key, obs, params):
        base = base_action(net_cfg, ctrl_cfg, obs, params)
        corr = jnp.stack(
            [
                actor.apply(p, obs.own, obs.others, obs.others_mask, params.l_d, base)[0] - base
                for p in member_params
            ]
        )  # (K, A, 2)
        mean = corr.mean(axis=0)
        if sigma > 0:
            spread = jnp.sqrt(jnp.mean(jnp.sum((corr - mean) ** 2, axis=-1), axis=0))
            mean = mean / (1.0 + (spread / sigma) ** 2)[..., None]
        return jnp.where(obs.agent_mask[:, None], base + mean, 0.0)

    return policy


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--members", required=True, help="comma-separated residual policy files/dirs")
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.5])
    ap.add_argument("--agents", type=evalcli._agents, default=(5, 6, 7, 8, 9))
    ap.add_argument("--episodes", type=int, default=200, help="episodes per agent count")
    ap.add_argument("--domains", default="train")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    paths = args.members.split(",")
    loaded = [checkpoint.load_policy(p) for p in paths]
    cfg = loaded[0][1]
    for p, (_, c, _) in zip(paths, loaded, strict=True):
        if not c.network.residual:
            raise SystemExit(f"{p}: not a residual actor (no correction to combine)")
        if (c.env, c.controller, c.network) != (cfg.env, cfg.controller, cfg.network):
            raise SystemExit(f"{p}: other env/controller/network settings than {paths[0]}")
    params = [p for p, _, _ in loaded]
    methods = {
        f"sigma {s:g}": make_ensemble_policy(cfg.network, cfg.controller, params, s)
        for s in args.sigmas
    }
    methods["controller"] = make_controller_policy(cfg.controller)
    rows, _ = evalcli.evaluate_methods(
        methods, cfg.env, args.domains, args.agents, args.episodes, args.seed
    )
    ctrl = {r["agents"]: r for r in rows if r["method"] == "controller"}
    print(
        f"members: {', '.join(paths)}; {args.episodes} episodes per count ({jax.default_backend()})"
    )
    print("| ensemble | n | success | mean time (s) | ratio | paired ratio |")
    print("|---|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: (r["method"] == "controller", r["method"], r["agents"])):
        c = ctrl[r["agents"]]
        ratio = r["convergence_time_mean"] / c["convergence_time_mean"]
        paired = r.get("paired_time_ratio", float("nan"))
        print(
            f"| {r['method']} | {r['agents']} | {100 * r['success_rate']:.1f}% | "
            f"{r['convergence_time_mean']:.2f} | {ratio:.3f} | {paired:.3f} |"
        )
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
