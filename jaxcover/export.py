"""Export the actor of one checkpoint of a run as a policy file.

python -m jaxcover.export RUN_DIR --iteration 10 --out my_policy.msgpack [--seed-index 0]
"""

from __future__ import annotations

import argparse
import os
import sys

import jax

from jaxcover import checkpoint as ckpt
from jaxcover import ppo
from jaxcover.config import load_config, to_dict


def export(run_dir: str, iteration: int, out: str, seed_index: int = 0) -> None:
    if os.path.isdir(out):
        raise ValueError(f"--out {out!r} is a directory; give the policy file's path")
    cfg = load_config(os.path.join(run_dir, "config.yaml"))
    trainer = ppo.make_train(cfg)
    found = dict(ckpt.list_checkpoints(run_dir))
    if iteration not in found:
        raise ValueError(
            f"no checkpoint for iteration {iteration} in {run_dir} (have {sorted(found)})"
        )
    leaves = jax.tree.leaves(ckpt.load_checkpoint_raw(found[iteration]))
    seeds = leaves[0].shape[0] if leaves and getattr(leaves[0], "ndim", 0) else 1
    keys = ppo.seed_keys(cfg.seed, seeds)
    template = jax.vmap(trainer.init_bc_free)(keys)
    if not 0 <= seed_index < seeds:
        raise ValueError(f"--seed-index {seed_index}: the checkpoint holds seeds 0..{seeds - 1}")
    state = ckpt.load_checkpoint(found[iteration], template)
    actor = jax.tree.map(lambda x: x[seed_index], state.actor_params)
    extra = {
        "run_dir": os.path.basename(os.path.normpath(run_dir)),
        "iteration": iteration,
        "seed": cfg.seed,
        "seed_index": seed_index,
    }
    ckpt.save_policy(out, actor, to_dict(cfg), extra)


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("run_dir")
    ap.add_argument("--iteration", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed-index", type=int, default=0)
    a = ap.parse_args(argv)
    try:
        export(a.run_dir, a.iteration, a.out, a.seed_index)
    except ValueError as e:
        sys.exit(f"error: {e}")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
