"""A trained residual actor on a Lloyd-planner base: the layout from a count-general rule, the
correction from the actor (a probe; no retraining).

The residual actor acts as a = b + g(|v|) * correction, with b its base (the controller, eqn:fi)
and g its speed gate, which closes at rest. This probe swaps the base, per episode: where the
episode's Lloyd + descent layout (``bench/layout_basins.py``, from its own start line; no
per-pair search) is an l_d-subcover candidate, Phi < 0.15, b is the tracking law toward it
(``bench/oracle_planner.py``'s, assigned the same way), so at rest the actor holds that layout;
elsewhere b stays the controller and the actor is the one trained. Each agent could compute
the same layout from the start observation (every agent sees the whole start configuration),
but it must remember its target: this is a probe of what such a policy would do, with the
target passed in.

Rows, on the calibration protocol's episodes (``bench/oracle_planner.py``'s): the controller,
the actor, the Lloyd planner where its layout is below 0.15 and the controller elsewhere, the
actor on that base, and the Lloyd planner where its layout is below 0.15 and the actor
elsewhere (a switch between a classical planner and the trained actor).

    python bench/lloyd_base_probe.py [--policy policies/residual.msgpack] [--episodes 1000]
        [--domains train] [--track 8,0.4]
"""

from __future__ import annotations

import argparse
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from _common import success_time_cells
from calibrate_controller import protocol_episodes
from oracle_planner import assign, lloyd_targets

from jaxcover import checkpoint as ckpt
from jaxcover import domains as D
from jaxcover import evalcli, tasks
from jaxcover.env import CoverageEnv
from jaxcover.layout import LayoutConfig, Plan, PlannedPolicy
from jaxcover.metrics import PHI_THRESHOLD, success_and_time
from jaxcover.networks import make_actor_policy, make_base_policy
from jaxcover.rollout import rollout, start_state


def make_runner(env, net, ctrl_cfg, actor_params, layout_cfg):
    """jit(run(keys, params, targets, use_target, rows) -> {row: Phi (E, T+1)}); rows (static):
    0 the controller base alone, 1 the actor on it, 2 the Lloyd planner where ``use_target``
    and the controller elsewhere, 3 the actor on that base, 4 the Lloyd planner where
    ``use_target`` and the actor elsewhere (jaxcover.layout.PlannedPolicy's switch and base
    modes, with the plan passed in instead of planned by it)."""
    base = make_base_policy(net, ctrl_cfg)
    actor = make_actor_policy(net, actor_params, ctrl_cfg=ctrl_cfg)
    pols = {
        0: base,
        1: actor,
        2: PlannedPolicy("switch", layout_cfg, policy=base),
        3: PlannedPolicy("base", layout_cfg, actor=actor),
        4: PlannedPolicy("switch", layout_cfg, policy=actor),
    }

    def episode(key, p, target, use, row):
        pol = pols[row]
        if row >= 2:
            pol = partial(pol, plan=Plan(targets=target, phi=jnp.zeros(()), usable=use))
        return rollout(env, pol, key, p).phi  # its reset: the protocol's start line

    @partial(jax.jit, static_argnums=4)
    def run(keys, params, targets, use, rows):
        return {
            m: jax.vmap(lambda k, p, t, u, m=m: episode(k, p, t, u, m))(keys, params, targets, use)
            for m in rows
        }

    return run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--policy", default=evalcli.RESIDUAL_POLICY)
    ap.add_argument("--episodes", type=int, default=1000, help="episodes per agent count")
    ap.add_argument("--counts", type=int, nargs="+", default=[5, 6, 7, 8, 9])
    ap.add_argument("--domains", default="train", help="as eval.py's --domains")
    ap.add_argument("--track", default="8,0.4", metavar="k,alpha")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rows", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="rows to run")
    args = ap.parse_args(argv)
    gain, alpha = (float(x) for x in args.track.split(","))
    layout_cfg = LayoutConfig(gain=gain, alpha=alpha)  # its tracking law; the plans are given
    t0 = time.perf_counter()
    actor_params, cfg, _ = ckpt.load_policy(args.policy)
    if not cfg.network.residual:
        raise SystemExit(f"error: {args.policy} is not a residual actor (no base to swap)")
    domains = None if args.domains == "train" else D.load_domains(args.domains)
    pr = protocol_episodes(args.counts, args.episodes, args.seed, domains)
    # the policy's environment (its observation: range sensor etc.), the protocol's episodes
    env = CoverageEnv(cfg.env)
    params = tasks.params_for(cfg.env, [(pr.domains[di], n) for _, n, di in pr.index])
    params = params.replace(a_max=pr.params.a_max, v_max=pr.params.v_max)
    pos0 = np.asarray(jax.jit(jax.vmap(lambda k, p: start_state(env, k, p).pos))(pr.keys, params))
    layouts, phis = lloyd_targets(pos0, pr.index, pr.domains)
    tgt = jnp.asarray(assign(pos0, pr.index, layouts, env.config.max_agents))
    use = jnp.asarray([phis[e] < PHI_THRESHOLD for e in range(len(pr.index))])
    print(f"setup (Lloyd layouts, assignment) {time.perf_counter() - t0:.0f} s")
    nn, counts = pr.nn, pr.counts
    print(
        "layout below 0.15: "
        + ", ".join(f"n={n} {100 * np.mean(np.asarray(use)[nn == n]):.1f}%" for n in counts)
    )
    t1 = time.perf_counter()
    out = jax.device_get(
        make_runner(env, cfg.network, cfg.controller, actor_params, layout_cfg)(
            pr.keys, params, tgt, use, tuple(args.rows)
        )
    )
    print(f"rollouts {time.perf_counter() - t1:.0f} s")
    names = [
        "controller",
        "actor (controller base)",
        "Lloyd planner where its layout < 0.15, else controller",
        "actor on that base",
        "Lloyd planner where its layout < 0.15, else the actor",
    ]
    print("| method | " + " | ".join(f"n={n}" for n in counts) + " | mean |")
    print("|---|" + "---|" * (len(counts) + 1))
    rows = {}
    for m, name in enumerate(names):
        if m not in out:
            continue
        succ, tconv = map(np.asarray, success_and_time(out[m], cfg.env.dt))
        cells, mean = success_time_cells(succ, tconv, nn, counts, ".1f", ".2f")
        rows[name] = (succ, tconv)
        print(f"| {name} | " + " | ".join(cells) + f" | {mean} |")
    return rows


if __name__ == "__main__":
    main()
