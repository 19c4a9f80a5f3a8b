"""How fast can the team reach an l_d-subcover at all? A centralised oracle planner.

The policy bar (success >= the controller's, mean convergence time <= 0.8x the controller's)
assumes a lot of headroom over the classical controller. This bench measures it with a planner
that knows what no agent observes: the domain's best configuration and every agent's start.

- Targets: the minimum-Phi configuration of the (domain, n) pair (:func:`jaxcover.subcover.
  min_potential`, the same multi-start descent as the feasibility table).
- Assignment: at t = 0, agents to targets by the linear assignment of |p_i(0) - t_j|^4 (close to
  the bottleneck assignment that minimises the farthest trip), scipy's Hungarian solver.
- Tracking: a = sat_amax(k (v_ref - v)) with v_ref = e/|e| min(v_max, sqrt(2 alpha a_max |e|)),
  e = target - p: near-bang-bang rest-to-rest with a braking margin alpha.

With ``--lloyd``, a **Lloyd planner** row tracks, under the same law, targets that need neither
a search nor a per-pair table: each episode's own start line, moved by Lloyd's algorithm to a
centroidal Voronoi layout and descended on Phi (``bench/layout_basins.py``), assigned as above.
It uses the map and every agent's start, like the oracle, but works for any n and any polygon as
it comes.

Same episodes as the controller row (the calibration protocol's start lines: same keys, same
domains); the environment, Phi, success and time are the evaluation's. The physical lower
bound (the farthest agent's rest-to-rest time to the shrunk domain) is printed for scale.

    python bench/oracle_planner.py --episodes 200 --track 4,0.8 8,0.6 [--lloyd] [--domains train]

Prints success rate / mean convergence time per agent count for the controller and each
tracking setting (k, alpha).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import success_time_cells
from calibrate_controller import protocol_episodes
from scipy.optimize import linear_sum_assignment

from jaxcover import domains as D
from jaxcover import subcover
from jaxcover.controller import ControllerConfig, controller_action
from jaxcover.env import CoverageEnv
from jaxcover.evaluation import travel_lower_bound
from jaxcover.metrics import success_and_time
from jaxcover.planner import tracking_action
from jaxcover.rollout import start_state


def targets_for(domains, by_n, counts, seed):
    """{(domain index, n): (n, 2) minimum-Phi positions} for every feasible pair."""
    out = {}
    for n in counts:
        for di in by_n[n]:
            key = jax.random.fold_in(jax.random.PRNGKey(seed), 1000 * n + di)
            _, pos = subcover.min_potential(domains[di].polygon(), n, key, return_positions=True)
            out[(di, n)] = pos
    return out


def make_runner(env: CoverageEnv):
    """jit(run(keys, params, targets, k, alpha, law) -> (Phi (E, T+1), rest-to-rest reference (E,)))."""

    def episode(key, p, target, gain, alpha, planner):
        k_reset, _ = jax.random.split(key)
        state, obs = env.reset(k_reset, p)
        lb = travel_lower_bound(state.pos, state.agent_mask, p)
        phi0 = env.potential(state, p)

        def body(carry, _):
            state, obs = carry
            e = target - state.pos
            a_plan, _ = tracking_action(e, state.vel, p.v_max, p.a_max, gain, alpha)
            a = jnp.where(planner, a_plan, controller_action(obs, p, ControllerConfig()))
            a = jnp.where(state.agent_mask[:, None], a, 0.0)
            state, obs, _, _, info = env.step(state, a, p)
            return (state, obs), info["phi"]

        _, phi = jax.lax.scan(body, (state, obs), None, length=env.config.max_steps)
        return jnp.concatenate([phi0[None], phi]), lb

    @jax.jit
    def run(keys, params, targets, gain, alpha, planner):
        f = lambda k, p, t: episode(k, p, t, gain, alpha, planner)
        return jax.vmap(f)(keys, params, targets)

    @jax.jit
    def starts(keys, params):
        return jax.vmap(lambda k, p: start_state(env, k, p).pos)(keys, params)

    return run, starts


def lloyd_targets(pos0, index, domains, iters: int = 60, samples: int = 4000):
    """({episode: (n, 2) layout}, {episode: Phi of its layout}): Lloyd + descent from the
    episode's own start line (``bench/layout_basins.py``): no search over starts and no per-pair
    table, any n."""
    from layout_basins import lloyd_layouts

    from jaxcover.env import EnvConfig, make_params
    from jaxcover.subcover import sample_inside

    out, phis, groups = {}, {}, {}
    for e, (_, n, di) in enumerate(index):
        groups.setdefault((di, n), []).append(e)
    for (di, n), eps in groups.items():
        p = make_params(EnvConfig(max_agents=n), domains[di].polygon(), n)
        pts = sample_inside(p.polygon, jax.random.PRNGKey(7), (samples,))
        phi, lay = lloyd_layouts(p, jnp.asarray(pos0[eps, :n]), pts, n=n, iters=iters)
        out.update(zip(eps, np.asarray(lay), strict=True))
        phis.update(zip(eps, np.asarray(phi).tolist(), strict=True))
    return out, phis


def assign(pos0, index, targets, max_agents):
    """Per episode, (max_agents, 2) targets: real agent i gets its assigned target; padded
    slots keep their start (they are inert anyway). ``targets`` is keyed by (domain index, n),
    or by episode."""
    out = np.array(pos0, dtype=np.float32)
    for e, (_, n, di) in enumerate(index):
        t = targets[e] if e in targets else targets[(di, n)]
        cost = np.sum((pos0[e, :n, None, :] - t[None, :, :]) ** 2, axis=-1) ** 2
        rows, cols = linear_sum_assignment(cost)
        out[e, rows] = t[cols]
    assert out.shape[1] == max_agents
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200, help="episodes per agent count")
    ap.add_argument("--track", nargs="*", default=["4,0.8"], metavar="k,alpha")
    ap.add_argument("--counts", type=int, nargs="+", default=[5, 6, 7, 8, 9])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--domains", default="train", help="as eval.py's --domains")
    ap.add_argument(
        "--lloyd",
        action="store_true",
        help="also track each episode's Lloyd + descent layout from its own start line "
        "(count-general, no per-pair search; bench/layout_basins.py)",
    )
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    domains = None if args.domains == "train" else D.load_domains(args.domains)
    pr = protocol_episodes(args.counts, args.episodes, args.seed, domains)
    env, params, keys, index, nn, counts = pr.env, pr.params, pr.keys, pr.index, pr.nn, pr.counts
    targets = targets_for(pr.domains, pr.by_n, args.counts, args.seed)
    run, starts = make_runner(env)
    pos0 = np.asarray(starts(keys, params))
    tgt = jnp.asarray(assign(pos0, index, targets, env.config.max_agents))
    if args.lloyd:
        lloyd, _ = lloyd_targets(pos0, index, pr.domains)
        tgt_lloyd = jnp.asarray(assign(pos0, index, lloyd, env.config.max_agents))
    print(
        f"setup (targets, assignment, compile of the start positions) {time.perf_counter() - t0:.0f} s"
    )
    print("| method | setting | " + " | ".join(f"n={n}" for n in counts) + " | mean | s |")
    print("|---|---|" + "---|" * (len(counts) + 2))
    rows = [("controller", "eqn:fi", 0.0, 0.0, False, tgt)]
    for s in args.track:
        x = s.split(",")
        if len(x) != 2:
            raise SystemExit(f"--track takes two comma-separated numbers k,alpha, got {s!r}")
        rows.append(("oracle planner", s, float(x[0]), float(x[1]), True, tgt))
        if args.lloyd:
            rows.append(("Lloyd planner", s, float(x[0]), float(x[1]), True, tgt_lloyd))
    lb = None
    for method, setting, gain, alpha, planner, t in rows:
        t1 = time.perf_counter()
        phi, lb = run(keys, params, t, jnp.float32(gain), jnp.float32(alpha), planner)
        succ, tconv = map(np.asarray, success_and_time(phi, env.config.dt))
        cells, mean = success_time_cells(succ, tconv, nn, counts, ".1f", ".2f")
        dt = time.perf_counter() - t1
        print(f"| {method} | {setting} | " + " | ".join(cells) + f" | {mean} | {dt:.1f} |")
    lb = np.asarray(lb)
    cells = [f"{lb[nn == n].mean():.2f}" for n in counts]
    print(
        "| rest-to-rest reference (s) | farthest agent to the shrunk domain | "
        + " | ".join(cells)
        + f" | {lb.mean():.2f} | |"
    )


if __name__ == "__main__":
    main()
