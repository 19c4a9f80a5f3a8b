"""Training-loop throughput: env-steps/s of rollout + update, and the split between them.

    python bench/train_throughput.py [--config configs/paper.yaml] [--iters 3] [--set k=v ...]
                                     [--frozen-actor]

One env-step = one environment advancing one step with all its agents. Prints a Markdown table.
``--frozen-actor`` adds, for each config, a row with every iteration inside ``ppo.actor_warmup``
(the critic alone is updated), which is what the warm-up iterations of a fine-tuning run cost.
"""

from __future__ import annotations

import argparse
import json
import time

import jax

from jaxcover import ppo
from jaxcover.config import load_config


def measure(config_path, overrides, iters, frozen=False):
    extra = ["ppo.actor_warmup=1000000"] if frozen else []
    cfg = load_config(config_path, list(overrides) + ["bc.enabled=false"] + extra)
    tr = ppo.make_train(cfg)
    rs = jax.jit(tr.init_bc_free)(jax.random.PRNGKey(0))
    n_env = jax.tree.leaves(tr.task)[0].shape[0]
    steps = n_env * cfg.env.max_steps
    upd = jax.jit(tr.update)
    t0 = time.perf_counter()
    upd = upd.lower(rs).compile()  # compilation alone (the first call would add an iteration)
    compile_s = time.perf_counter() - t0
    rs, m = upd(rs)  # warm-up
    jax.block_until_ready(m)
    t0 = time.perf_counter()
    for _ in range(iters):
        rs, m = upd(rs)
    jax.block_until_ready(m)
    it_s = (time.perf_counter() - t0) / iters
    roll = jax.jit(lambda rs: tr.collect(rs.actor_params, rs.key))
    jax.block_until_ready(roll(rs))
    t0 = time.perf_counter()
    for _ in range(iters):
        out = roll(rs)
    jax.block_until_ready(out)
    roll_s = (time.perf_counter() - t0) / iters
    return {
        "config": (config_path or "defaults") + (" (actor frozen)" if frozen else ""),
        "envs": n_env,
        "env_steps_per_iter": steps,
        "compile_s": compile_s,
        "iter_s": it_s,
        "rollout_s": roll_s,
        "update_s": it_s - roll_s,
        "env_steps_per_s": steps / it_s,
        "rollout_env_steps_per_s": steps / roll_s,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", action="append", default=None)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--json")
    ap.add_argument("--frozen-actor", action="store_true")
    a = ap.parse_args()
    rows = [
        measure(c, a.set, a.iters, frozen)
        for c in (a.config or ["configs/smoke.yaml", "configs/paper.yaml"])
        for frozen in ([False, True] if a.frozen_actor else [False])
    ]
    print(f"device: {jax.devices()[0].device_kind} x{jax.device_count()}")
    print(
        "| config | envs | env-steps/iter | iter s | rollout s | update s | env-steps/s | rollout env-steps/s | compile s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['config']} | {r['envs']} | {r['env_steps_per_iter']} | {r['iter_s']:.2f} | {r['rollout_s']:.2f} "
            f"| {r['update_s']:.2f} | {r['env_steps_per_s']:.0f} | {r['rollout_env_steps_per_s']:.0f} | {r['compile_s']:.1f} |"
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
