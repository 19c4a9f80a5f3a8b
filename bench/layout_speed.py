"""The Lloyd layout planner's cost and quality per setting (jaxcover.layout).

For each ``--config`` (LayoutConfig fields as ``eval.py --layout-config`` reads them; "" is the
default) it plans every episode of ``eval.py``'s protocol at each agent count (its start lines for
``--seed``, the feasible training domains, 1000 episodes per count) as the evaluation does
(:func:`jaxcover.layout.plan_batch`), and prints the share of usable plans (Phi < 0.15), the
share that bounds the hybrid's success, the planning time (the second call: no compile) and the
mean number of restarts drawn per episode. Choose settings on a seed other than 0 (Table 1's
start lines), then evaluate them on seed 0.

    python bench/layout_speed.py --seed 1 --config "" "restarts=8" "grid=64,lloyd_iters=60,descent_steps=2000,restarts=1"
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from jaxcover import checkpoint as ckpt
from jaxcover import domains as D
from jaxcover import evalcli
from jaxcover import evaluation as EV
from jaxcover.env import CoverageEnv
from jaxcover.layout import parse_layout_config, plan_batch, restarts_drawn
from jaxcover.rollout import start_state


def start_states(env_cfg, domain_list, n, episodes, seed):
    """eval.py's episodes at n: (reset states, params), as EV.evaluate draws them; None where no
    domain admits an l_d-subcover at n."""
    feas = evalcli.feasibility_table(domain_list, [n])
    keep, _ = EV.feasible_domains(domain_list, n, feas)
    if not keep:
        return None
    env = EV.trimmed_env(CoverageEnv(env_cfg), n)
    keys = jax.random.split(EV.count_key(jax.random.PRNGKey(seed), n), episodes)
    params = EV.episode_params(env.config, keep, n, episodes)
    reset = jax.jit(jax.vmap(lambda k, p: start_state(env, k, p)))
    return reset(keys, params), params


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", nargs="+", default=[""], help="LayoutConfig overrides, one per row")
    ap.add_argument("--agents", type=int, nargs="+", default=[5, 6, 7, 8, 9])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--domains", default="train")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    try:
        cfgs = [parse_layout_config(s) for s in args.config]
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    _, pcfg, _ = ckpt.load_policy(evalcli.SHIPPED_POLICY)
    domain_list = D.load_domains(args.domains)
    print(f"# seed {args.seed}, {args.episodes} episodes per count, jax {jax.default_backend()}")
    cells = {s: [] for s in args.config}
    secs = {s: 0.0 for s in args.config}
    agents = []
    for n in args.agents:
        drawn = start_states(pcfg.env, domain_list, n, args.episodes, args.seed)
        if drawn is None:  # as eval.py: a count without an l_d-subcover is skipped
            print(f"n={n}: no domain admits an l_d-subcover, skipped")
            continue
        agents.append(n)
        st, params = drawn
        for spec, lc in zip(args.config, cfgs, strict=True):
            jax.block_until_ready(plan_batch(st.pos, st.agent_mask, params, lc))  # compile
            t0 = time.perf_counter()
            p = jax.block_until_ready(plan_batch(st.pos, st.agent_mask, params, lc))
            dt = time.perf_counter() - t0
            usable, drawn = np.asarray(p.usable), restarts_drawn(p, lc)
            secs[spec] += dt
            cells[spec].append(f"{100 * usable.mean():.1f}% / {dt:.1f} s / {drawn.mean():.2f}")
            print(f"n={n} {spec or 'default'}: {cells[spec][-1]}", flush=True)
    print("usable plans / planning time / restarts drawn per episode:")
    print("| config | " + " | ".join(f"n={n}" for n in agents) + " | total plan time |")
    print("|---|" + "---|" * (len(agents) + 1))
    for spec in args.config:
        print(f"| {spec or 'default'} | " + " | ".join(cells[spec]) + f" | {secs[spec]:.1f} s |")


if __name__ == "__main__":
    main()
