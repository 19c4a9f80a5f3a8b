"""Behaviour cloning from a planner expert instead of the classical controller (a probe).

Imitating the controller caps the actor at the controller. ``bench/oracle_planner.py`` shows a
centralised planner (minimum-Phi targets, assignment, near-bang-bang tracking) reaching every
feasible subcover far faster. Here the expert is :mod:`jaxcover.planner`, a version of it that
needs only what the agents observe besides the targets of the (domain, n) pair: it re-assigns
agents to targets from their current positions at every step and hands over to the controller
near the target. The residual actor (controller + learned correction) is fitted to it with
:func:`jaxcover.bc.pretrain` (BC on the expert's states, then DAgger rounds on its own), the
same code as ``python train.py --config configs/planner.yaml``, without the run directory.

    python bench/planner_bc.py --domains square --counts 8 9 --trajectories 512 --steps 3000
    python bench/planner_bc.py --domains train --counts 6 8 9 --eval-counts 5 6 7 8 9 \\
        --trajectories 1024 --steps 4000 --dagger-trajectories 256 --dagger-steps 2000

Prints success / mean convergence time per count for the controller, the planner expert and
the cloned actor on the same episodes.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import numpy as np

from jaxcover import bc, domains, planner, tasks
from jaxcover import evaluation as EV
from jaxcover.config import BCConfig
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig, own_width
from jaxcover.evalcli import feasibility_table
from jaxcover.networks import NetworkConfig, init_networks, make_actor_policy


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--domains", default="square", help="a domain spec, as eval.py --domains")
    ap.add_argument("--counts", type=int, nargs="+", default=[8, 9], help="training counts")
    ap.add_argument("--eval-counts", type=int, nargs="+", default=None)
    ap.add_argument("--trajectories", type=int, default=512)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--dagger-rounds", type=int, default=2)
    ap.add_argument("--dagger-trajectories", type=int, default=128)
    ap.add_argument("--dagger-steps", type=int, default=1500)
    ap.add_argument("--episodes", type=int, default=200, help="evaluation episodes per count")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--residual-scale", type=float, default=4.0)
    ap.add_argument("--track", default="4,0.5,0.5", help="planner gain k, alpha, blend (m)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    gain, alpha, blend = (float(x) for x in args.track.split(","))

    t0 = time.perf_counter()
    doms = domains.load_domains(args.domains)
    counts = sorted(set(args.counts) | set(args.eval_counts or args.counts))
    env = CoverageEnv(EnvConfig(max_agents=max(counts)))
    ctrl = ControllerConfig()
    feas = feasibility_table(doms, counts)
    keep = {n: EV.feasible_domains(doms, n, feas)[0] for n in counts}
    none = [n for n in counts if not keep[n]]  # checked before the training, not after it
    if none:
        sys.exit(f"error: no domain of --domains {args.domains} admits an l_d-subcover at n={none}")
    pairs = [(d, n) for n in counts for d in keep[n]]
    table = planner.make_target_table(pairs, env.config.max_agents, args.seed)
    pcfg = planner.PlannerConfig(gain=gain, alpha=alpha, blend=blend, seed=args.seed)
    expert = planner.make_planner_expert(table, pcfg, ctrl)
    net = NetworkConfig(residual=True, residual_scale=args.residual_scale)
    bc_cfg = BCConfig(
        trajectories=args.trajectories,
        steps=args.steps,
        batch_size=args.batch_size,
        actor_lr=args.lr,
        critic=False,
        dagger_rounds=args.dagger_rounds,
        dagger_trajectories=args.dagger_trajectories,
        dagger_steps=args.dagger_steps,
    )
    key = jax.random.PRNGKey(args.seed)
    k_init, k_bc, k_eval = jax.random.split(key, 3)
    pa, pc = init_networks(net, k_init, env.config.max_agents, own_width(env.config))
    train_pairs = [(d, n) for n in args.counts for d in keep[n]]
    per = max(1, args.trajectories // len(train_pairs))
    task = tasks.params_for(env.config, [p for p in train_pairs for _ in range(per)])
    fit = jax.jit(
        lambda pa, pc, k: bc.pretrain(
            env, ctrl, net, bc_cfg, task, k, pa, pc, 0.99, 0.01, expert=expert
        )
    )
    pa, _, curve, _, _ = fit(pa, pc, k_bc)
    # BC's steps, then dagger_steps per round: split points between the pieces only
    cuts = np.cumsum([args.steps] + [args.dagger_steps] * args.dagger_rounds)[:-1]
    c = np.split(np.asarray(curve), cuts)
    for name, x in zip(
        ["BC"] + [f"DAgger {r + 1}" for r in range(args.dagger_rounds)], c, strict=True
    ):
        print(f"{name}: loss {x[:50].mean():.4f} -> {x[-50:].mean():.4f}")
    print(
        f"{task.n_agents.shape[0]} expert trajectories, BC + DAgger {time.perf_counter() - t0:.0f} s"
    )

    methods = {
        "controller": make_controller_policy(ctrl),
        "planner expert": planner.make_planner_policy(table, pcfg, ctrl),
        "cloned actor": make_actor_policy(net, pa, deterministic=True, ctrl_cfg=ctrl),
    }
    eval_counts = args.eval_counts or args.counts
    print("| method | " + " | ".join(f"n={n}" for n in eval_counts) + " |")
    print("|---|" + "---|" * len(eval_counts))
    for name, pol in methods.items():
        fn = EV.make_episode_fn(env, pol)
        cells = []
        for n in eval_counts:
            res = EV.run_episodes(env, fn, jax.random.fold_in(k_eval, n), keep[n], n, args.episodes)
            ok = res.success
            t = float(np.mean(res.time[ok])) if ok.any() else float("nan")
            cells.append(f"{100 * ok.mean():.1f}% / {t:.2f} s")
        print(f"| {name} | " + " | ".join(cells) + " |")
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
