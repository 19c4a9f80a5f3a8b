"""Can a closed loop hold a pair's minimum-Phi configuration? (a probe of the success ceiling)

Starts every feasible (domain, n) pair at rest at its minimum-Phi configuration (the multi-start
descent of :func:`jaxcover.subcover.min_potential`, the planner's targets), optionally perturbed
by Gaussian noise of ``--sigma`` metres, and runs the classical controller (eqn:fi) and a trained
actor for the full 30 s. Prints, per pair, the minimum Phi, the median Phi at the end, the
largest Phi over the last 10 s, the median of the agents' mean speed at the end, and the share
of starts that succeed by the paper's criterion (Phi below 0.15 before 30 s and staying below).

A rest point of the controller is a critical point of Phi, but the paper's U_h has a kink on the
domain's medial axis (the nearest boundary edge switches there), and minimum-Phi configurations
often put an agent on it: the discrete-time controller (dt = 0.1 s) then chatters across the
kink and Phi rises above the minimum. Where it rises above 0.15 no policy that hands over to the
controller at rest (the speed-gated residual actor) can stay below the threshold there.

With ``--settle R:K`` the actor runs with the settling base (``network.residual_settle``: the
controller's potential force f scaled by clip(K c |v| / |f|, R, 1)), and a third column runs
that base alone (the actor without its learned correction). ``--gains G ...`` adds the controller
with both potential gains set to G (the calibrated default is 8).

    python bench/hold_minimum.py [--policy policies/residual.msgpack|none] [--counts 5 6 7 8 9]
        [--sigma 0 0.01] [--starts 8] [--settle R:K] [--gains 1 2 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxcover import domains as D
from jaxcover import evalcli, subcover, tasks
from jaxcover import evaluation as EV
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.metrics import success_and_time
from jaxcover.networks import make_base_policy
from jaxcover.rollout import batched_rollout


def make_hold_fn(env: CoverageEnv, policy):
    """jit ``f(pos0 (N, A, 2), params (N, ...)) -> (phi (N, T+1), end speed (N,))``."""

    def run(pos0, params):
        start, _ = jax.vmap(env.reset_to)(pos0, params)
        tr = batched_rollout(env, policy, jax.random.PRNGKey(0), params, start=start)
        s = tr.final_state
        speed = jnp.where(s.agent_mask, jnp.linalg.norm(s.vel, axis=-1), 0.0)
        return tr.phi, jnp.sum(speed, axis=-1) / jnp.sum(s.agent_mask, axis=-1)

    return jax.jit(run)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--policy", default=evalcli.RESIDUAL_POLICY, help="policy file, or 'none'")
    ap.add_argument("--domains", default="train")
    ap.add_argument("--counts", type=int, nargs="+", default=[5, 6, 7, 8, 9])
    ap.add_argument("--sigma", type=float, nargs="+", default=[0.0, 0.01], help="start noise (m)")
    ap.add_argument("--starts", type=int, default=8, help="noisy starts per pair and sigma > 0")
    ap.add_argument("--settle", default=None, metavar="R:K", help="the actor's settling base")
    ap.add_argument(
        "--gains",
        type=float,
        nargs="*",
        default=[],
        metavar="G",
        help="also run the controller with both potential gains a_h = a_I = G",
    )
    args = ap.parse_args(argv)
    if args.starts < 1 or min(args.sigma) < 0:
        ap.error("--starts must be >= 1 and --sigma >= 0")
    t0 = time.perf_counter()
    env_cfg, ctrl_cfg = EnvConfig(max_agents=max(args.counts)), ControllerConfig()
    methods = {}
    if args.settle is not None and args.policy == "none":
        ap.error("--settle needs a residual actor (--policy)")
    if args.policy != "none":
        settle = evalcli.parse_settle(args.settle) if args.settle else None
        policy, cfg = evalcli.load_policy_for_eval(args.policy, settle=settle)
        env_cfg, ctrl_cfg = cfg.env, cfg.controller
        if max(args.counts) > env_cfg.max_agents:
            raise SystemExit(f"error: wrong agent count: the policy supports {env_cfg.max_agents}")
        methods["policy"] = policy
        if settle is not None:
            methods["settling base"] = make_base_policy(cfg.network, ctrl_cfg)
    gains = {
        f"controller, gains {g:g}": make_controller_policy(
            dataclasses.replace(ctrl_cfg, a_h=g, a_i=g)
        )
        for g in args.gains
    }
    methods = {"controller": make_controller_policy(ctrl_cfg), **gains, **methods}
    domain_list = D.load_domains(args.domains)
    feas = evalcli.feasibility_table(domain_list, args.counts)
    rng = np.random.default_rng(0)
    rows = []
    print(
        "| pair | min Phi | sigma (m) | "
        + " | ".join(f"{m}: end Phi / max Phi, last 10 s / end speed / success" for m in methods)
        + " |"
    )
    print("|" + "---|" * (3 + len(methods)))
    for n in args.counts:
        keep, _ = EV.feasible_domains(domain_list, n, feas)
        if not keep:
            continue
        env = EV.trimmed_env(CoverageEnv(env_cfg), n)
        fns = {m: make_hold_fn(env, p) for m, p in methods.items()}
        key = jax.random.fold_in(jax.random.PRNGKey(0), n)  # the planner's targets (seed 0)
        mins = [subcover.min_potential(d.polygon(), n, key, return_positions=True) for d in keep]
        for sigma in args.sigma:
            reps = 1 if sigma == 0 else args.starts
            idx = np.repeat(np.arange(len(keep)), reps)
            pos0 = np.stack([mins[i][1] for i in idx]).astype(np.float32)
            pos0 = pos0 + sigma * rng.standard_normal(pos0.shape).astype(np.float32)
            params = tasks.params_for(env_cfg, [(keep[i], n) for i in idx])
            out = {m: jax.device_get(f(jnp.asarray(pos0), params)) for m, f in fns.items()}
            for i, d in enumerate(keep):
                sel = idx == i
                row = {"pair": f"{d.name}/{n}", "min_phi": mins[i][0], "sigma": sigma}
                for m in methods:
                    phi, speed = np.asarray(out[m][0])[sel], np.asarray(out[m][1])[sel]
                    ok, _ = success_and_time(phi, env_cfg.dt)
                    row[m] = {
                        "end_phi": float(np.median(phi[:, -1])),
                        "max_phi_last_10s": float(phi[:, -int(round(10.0 / env_cfg.dt)) :].max()),
                        "end_speed": float(np.median(speed)),
                        "success_rate": float(np.mean(ok)),
                    }
                rows.append(row)
                cells = [
                    f"{r['end_phi']:.4f} / {r['max_phi_last_10s']:.4f} / {r['end_speed']:.3f} / "
                    f"{100 * r['success_rate']:.0f}%"
                    for r in (row[m] for m in methods)
                ]
                print(
                    f"| {row['pair']} | {row['min_phi']:.4f} | {sigma:g} | "
                    + " | ".join(cells)
                    + " |"
                )
    print(f"({time.perf_counter() - t0:.0f} s)")
    return rows


if __name__ == "__main__":
    main()
