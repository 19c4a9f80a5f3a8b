"""Variants of the classical controller's settling law, under the calibration protocol.

The calibrated controller (eqn:fi with c = 2, a_h = a_I = 8) is a cascade: a = c (K f - v) with
f the potential force (unit gains) and K = a_I / c = 4, norm-clipped to a_max. Two families that
nest it, each row one setting on the same episodes (common random start lines):

- ``--cascade K,c,vsat,p``: a = c (sat_vsat(K f |f|^-p) - v). p = 0, vsat = inf is eqn:fi;
  vsat caps the velocity set-point; p in (0, 1) gives a finite-time-like set-point.
- ``--shake sigma,kappa,tstop,vrest``: eqn:fi plus Gaussian noise of std sigma Phi^i/(Phi^i +
  kappa) on agents inside the domain that move slower than vrest, before t = tstop (annealed
  symmetry breaking for agents stuck in a local minimum of Phi).

    python bench/controller_variants.py --episodes 100 \\
        --cascade 4,2,1e6,0 4,2,2,0 8,4,1e6,0 4,2,1e6,0.5 --shake 1,0.5,20,0.3 2,0.2,20,0.5

Prints success rate / mean convergence time per agent count and the mean over counts.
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
from jaxcover.env import CoverageEnv, clip_norm
from jaxcover.metrics import success_and_time
from jaxcover.networks import own_potential


def make_runner(env: CoverageEnv, law: str):
    """jit(run(keys, params, x0..x3) -> Phi (episodes, T + 1), from t = 0); the four numbers
    are traced."""

    def action(k, t, obs, p, x):
        if law == "cascade":
            gain, c, vsat, power = x
            f = potential_force(obs, p.l_d, obs_direction=env.config.obs_direction)
            nf = jnp.maximum(geometry.safe_norm(f), 1e-6)[:, None]
            a = c * (clip_norm(gain * f * nf ** (-power), vsat) - obs.own[:, 2:4])
        else:
            sigma, kappa, tstop, vrest = x
            a = controller_action(obs, p, ControllerConfig())
            phi_i = own_potential(obs.own, obs.others, obs.others_mask, p.l_d)
            slow = geometry.safe_norm(obs.own[:, 2:4]) < vrest
            g = phi_i / (phi_i + kappa) * slow * (obs.own[:, 7] < 0) * (t < tstop)
            a = a + sigma * g[:, None] * jax.random.normal(k, a.shape)
        a = clip_norm(a, p.a_max)
        return jnp.where(obs.agent_mask[:, None], a, 0.0)

    @jax.jit
    def run(keys, params, *x):
        def episode(key, p):
            k_reset, k_run = jax.random.split(key)
            state, obs = env.reset(k_reset, p)

            def body(carry, kt):
                state, obs = carry
                k, t = kt
                state, obs, _, _, info = env.step(state, action(k, t, obs, p, x), p)
                return (state, obs), info["phi"]

            steps = env.config.max_steps
            ts = jnp.arange(steps) * env.config.dt
            _, phi = jax.lax.scan(body, (state, obs), (jax.random.split(k_run, steps), ts))
            # sample k at t = k dt, as metrics.success_and_time assumes (t = 0 included)
            return jnp.concatenate([env.potential(state, p)[None], phi])

        return jax.vmap(episode)(keys, params)

    return run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100, help="episodes per agent count")
    ap.add_argument("--cascade", nargs="*", default=["4,2,1e6,0"], metavar="K,c,vsat,p")
    ap.add_argument("--shake", nargs="*", default=[], metavar="sigma,kappa,tstop,vrest")
    ap.add_argument("--counts", type=int, nargs="+", default=[5, 6, 7, 8, 9])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    pr = protocol_episodes(args.counts, args.episodes, args.seed)
    env, params, keys, nn, counts = pr.env, pr.params, pr.keys, pr.nn, pr.counts
    print("| law | setting | " + " | ".join(f"n={n}" for n in counts) + " | mean | s |")
    print("|---|---|" + "---|" * (len(counts) + 2))
    for law, settings in (("cascade", args.cascade), ("shake", args.shake)):
        run = make_runner(env, law)
        for setting in settings:
            x = [jnp.float32(v) for v in setting.split(",")]
            if len(x) != 4:
                raise SystemExit(f"--{law} takes four comma-separated numbers, got {setting!r}")
            t0 = time.perf_counter()
            succ, tconv = map(np.asarray, success_and_time(run(keys, params, *x), env.config.dt))
            cells, mean = success_time_cells(succ, tconv, nn, counts, ".0f", ".1f")
            dt = time.perf_counter() - t0
            print(f"| {law} | {setting} | " + " | ".join(cells) + f" | {mean} | {dt:.1f} |")


if __name__ == "__main__":
    main()
