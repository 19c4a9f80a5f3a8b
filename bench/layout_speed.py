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
from _common import table1_episodes

from jaxcover import checkpoint as ckpt
from jaxcover import evalcli
from jaxcover.env import CoverageEnv
from jaxcover.layout import parse_layout_config, plan_batch, restarts_drawn
from jaxcover.rollout import start_state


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
    _, pcfg, _ = ckpt.load_policy(evalcli.RESIDUAL_POLICY)
    env = CoverageEnv(pcfg.env)
    print(f"# seed {args.seed}, {args.episodes} episodes per count, jax {jax.default_backend()}")
    cells = {s: [] for s in args.config}
    secs = {s: 0.0 for s in args.config}
    agents = []  # as eval.py: a count without an l_d-subcover is skipped
    per_count = table1_episodes(env, args.domains, args.agents, args.episodes, args.seed)
    for n, env_n, keys, params in per_count:  # eval.py's episodes at n
        agents.append(n)
        st = jax.jit(jax.vmap(lambda k, p, e=env_n: start_state(e, k, p)))(keys, params)
        for spec, lc in zip(args.config, cfgs, strict=True):
            jax.block_until_ready(plan_batch(st.pos, st.agent_mask, params, lc))  # compile
            t0 = time.perf_counter()
            p = jax.block_until_ready(plan_batch(st.pos, st.agent_mask, params, lc))
            dt = time.perf_counter() - t0
            usable, drawn = np.asarray(p.usable), restarts_drawn(p, lc)
            secs[spec] += dt
            cells[spec].append(f"{100 * usable.mean():.1f}% / {dt:.1f} s / {drawn.mean():.2f}")
            print(f"n={n} {spec or 'default'}: {cells[spec][-1]}", flush=True)
    skipped = [n for n in args.agents if n not in agents]
    if skipped:
        print(f"skipped (no domain admits an l_d-subcover): n={skipped}")
    print("usable plans / planning time / restarts drawn per episode:")
    print("| config | " + " | ".join(f"n={n}" for n in agents) + " | total plan time |")
    print("|---|" + "---|" * (len(agents) + 1))
    for spec in args.config:
        print(f"| {spec or 'default'} | " + " | ".join(cells[spec]) + f" | {secs[spec]:.1f} s |")


if __name__ == "__main__":
    main()
