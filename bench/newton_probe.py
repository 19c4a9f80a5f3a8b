"""A decentralised, count-agnostic law that settles faster than eqn:fi? A Gauss-Newton probe.

Phi^i is a sum of squared hinge residuals: (d + l_d/2)_+ for the boundary (eqn:Vh) and
(l_d - |p^{ij}|)_+ for each neighbour (eqn:VI). Holding the others where they are, agent i's
Gauss-Newton step on them needs only its own observation (the unit normal, |d| and the relative
positions, as the controller does):

    delta = (lambda I + [boundary active] n n^T + sum_{j active} u_ij u_ij^T)^{-1} f,

f the unit-gain potential force of eqn:fi and u_ij = p^{ij} / |p^{ij}|. The agent then tracks
beta * delta near-bang-bang, a = sat(k (v_ref - v)), v_ref = e/|e| min(v_max, sqrt(2 alpha a_max
|e|)) (jaxcover.planner.tracking_action), re-planned every step. beta < 1 shares an overlap
between the two agents of a pair (each would otherwise resolve all of it). No layout, no
training, the same law at every n: if it beat the controller at 6..9 agents, it would at 5 and
7 as well.

    python bench/newton_probe.py --episodes 100 --law 0.5,0.5,4,0.5 0.2,0.5,4,0.5

``--law lambda,beta,k,alpha``. Prints success rate / mean convergence time per agent count
beside the controller, on the calibration protocol's start lines (bench/calibrate_controller.py).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import success_time_cells
from calibrate_controller import protocol_episodes

from jaxcover import geometry
from jaxcover.controller import ControllerConfig, controller_action, potential_force
from jaxcover.env import CoverageEnv
from jaxcover.metrics import success_and_time
from jaxcover.planner import tracking_action


def gauss_newton_step(obs, l_d, lam):
    """(A, 2) Gauss-Newton offsets of every agent on its own residuals, others held fixed."""
    own = obs.own
    unit, dist, ind = own[:, 4:6], own[:, 6], own[:, 7]
    normal = ind[:, None] * unit  # outward normal (the paper's direction convention)
    active_h = (ind * dist + 0.5 * l_d > 0).astype(own.dtype)
    r = geometry.safe_norm(obs.others)
    u = obs.others / jnp.maximum(r, 1e-9)[..., None]
    active = (obs.others_mask & (r < l_d)).astype(own.dtype)
    outer = lambda x: x[..., :, None] * x[..., None, :]
    h = lam * jnp.eye(2) + active_h[:, None, None] * outer(normal)
    h = h + jnp.sum(active[..., None, None] * outer(u), axis=1)
    f = potential_force(obs, l_d)
    return jnp.linalg.solve(h, f[..., None])[..., 0]


def make_runner(env: CoverageEnv):
    """jit(run(keys, params, lam, beta, k, alpha, newton) -> Phi (E, T+1))."""

    def episode(key, p, lam, beta, gain, alpha, newton):
        state, obs = env.reset(jax.random.split(key)[0], p)
        phi0 = env.potential(state, p)

        def body(carry, _):
            state, obs = carry
            e = beta * gauss_newton_step(obs, p.l_d, lam)
            a_gn, _ = tracking_action(e, state.vel, p.v_max, p.a_max, gain, alpha)
            a = jnp.where(newton, a_gn, controller_action(obs, p, ControllerConfig()))
            a = jnp.where(state.agent_mask[:, None], a, 0.0)
            state, obs, _, _, info = env.step(state, a, p)
            return (state, obs), info["phi"]

        _, phi = jax.lax.scan(body, (state, obs), None, length=env.config.max_steps)
        return jnp.concatenate([phi0[None], phi])

    @jax.jit
    def run(keys, params, lam, beta, gain, alpha, newton):
        f = lambda k, p: episode(k, p, lam, beta, gain, alpha, newton)
        return jax.vmap(f)(keys, params)

    return run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100, help="episodes per agent count")
    ap.add_argument("--law", nargs="*", default=["0.5,0.5,4,0.5"], metavar="lam,beta,k,alpha")
    ap.add_argument("--counts", type=int, nargs="+", default=[5, 6, 7, 8, 9])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    pr = protocol_episodes(args.counts, args.episodes, args.seed)
    env, params, keys, nn, counts = pr.env, pr.params, pr.keys, pr.nn, pr.counts
    rows = [("controller", "eqn:fi", (1.0, 1.0, 1.0, 1.0), False)]
    for s in args.law:
        x = s.split(",")
        if len(x) != 4:
            raise SystemExit(
                f"--law takes four comma-separated numbers lam,beta,k,alpha, got {s!r}"
            )
        rows.append(("gauss-newton", s, tuple(float(v) for v in x), True))
    run = make_runner(env)
    print("| method | setting | " + " | ".join(f"n={n}" for n in counts) + " | mean | s |")
    print("|---|---|" + "---|" * (len(counts) + 2))
    for method, setting, (lam, beta, gain, alpha), newton in rows:
        t1 = time.perf_counter()
        f32 = jnp.float32
        phi = run(keys, params, f32(lam), f32(beta), f32(gain), f32(alpha), newton)
        succ, tconv = map(np.asarray, success_and_time(phi, env.config.dt))
        cells, mean = success_time_cells(succ, tconv, nn, counts, ".1f", ".2f")
        dt = time.perf_counter() - t1
        print(
            f"| {method} | {setting} | " + " | ".join(cells) + f" | {mean} | {dt:.1f} |", flush=True
        )


if __name__ == "__main__":
    main()
