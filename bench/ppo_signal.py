"""How much signal the PPO gradient carries: agreement of independent actor updates.

From one runner state, one PPO iteration (``Trainer.update``) is run on ``--repeats``
independent rollouts (different runner keys, same parameters and optimiser states), and the
pairwise cosine between the actor updates it makes is printed. The actor's optimiser state is
fresh, so Adam's first steps follow the elementwise sign of the gradient: for an update that
is mostly noise the cosine is near 0, for one dominated by the expected gradient near 1.

    python bench/ppo_signal.py [--config configs/planner.yaml] [--init-from policies/residual.msgpack]
        [--episodes 4 16] [--objective time potential] [--warmup 20] [--repeats 4] [--tiny]
        [--set KEY=VALUE ...]

Per setting (episodes per training environment x objective) the critic is first fitted alone
for ``--warmup`` iterations on the actor (``ppo.actor_warmup``, with the config's PPO
settings), then each measured iteration uses every collected state in a single minibatch step
(``ppo.epochs=1 ppo.minibatches=1 ppo.subsample=1``, GAE advantages). ``--tiny`` adds the
reference row of ``tests/test_training.py::test_ppo_learns_a_tiny_task``, a task on which PPO
does learn from a random actor (its first iteration, fresh critic, twice the repeats).
"""

from __future__ import annotations

import argparse
import itertools
import time

import jax
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxcover import ppo, tasks
from jaxcover.config import load_config

# The tiny task on which PPO learns: tests/test_training.py::test_ppo_learns_a_tiny_task reads
# it from here. (Its actor_lr is the rate that test sets; the control there sets 0.)
TINY = [
    "env.max_agents=3",
    "env.max_steps=30",
    "env.init_gap=-4",  # the start line 4 m above the bottom edge, inside the square
    "env.init_span=0",
    "env.init_jitter=0.3",
    "network.lstm_hidden=8",
    "network.lstm_embed=8",
    "network.actor_hidden=[32, 32]",
    "network.critic_model=8",
    "network.critic_key=8",
    "network.critic_ff=16",
    "network.critic_head=16",
    "bc.enabled=false",
    "ppo.envs=[square:3]",
    "ppo.episodes_per_env=16",
    "ppo.critic_lr=3e-3",
    "ppo.actor_lr=3e-3",
    "ppo.ent_coef=0",
]
ONE_STEP = ["ppo.epochs=1", "ppo.minibatches=1", "ppo.subsample=1.0", "ppo.advantage=gae"]


def update_cosines(cfg_warm, cfg, warmup: int, seeds):
    """(pairwise cosines of the actor updates, mean episode return, seconds): one update per
    runner key ``PRNGKey(s)``, s in ``seeds``. The critic is warmed with ``cfg_warm``'s trainer,
    the updates made with ``cfg``'s (same state shapes)."""
    t0 = time.perf_counter()
    tr = ppo.make_train(cfg_warm)
    rs = jax.jit(tr.init if cfg.init_from else tr.init_bc_free)(jax.random.PRNGKey(0))
    if warmup:
        rs, _ = jax.jit(tr.run, static_argnums=1)(rs, warmup)  # the critic alone
    update = jax.jit((tr if cfg == cfg_warm else ppo.make_train(cfg)).update)
    flat0 = ravel_pytree(rs.actor_params)[0]
    deltas, returns = [], []
    for s in seeds:
        new, m = update(rs.replace(key=jax.random.PRNGKey(s)))
        deltas.append(np.asarray(ravel_pytree(new.actor_params)[0] - flat0, np.float64))
        returns.append(float(m["episode_return"]))
    cos = [
        float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
        for a, b in itertools.combinations(deltas, 2)
    ]
    return np.array(cos), float(np.mean(returns)), time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", default="configs/planner.yaml")
    ap.add_argument("--init-from", default="policies/residual.msgpack", help="actor (and critic)")
    ap.add_argument("--episodes", type=int, nargs="+", default=[4, 16], help="per environment")
    ap.add_argument("--objective", nargs="+", default=["time", "potential"])
    ap.add_argument("--warmup", type=int, default=20, help="critic-only iterations first")
    ap.add_argument("--repeats", type=int, default=4, help="independent rollouts (>= 2)")
    ap.add_argument("--tiny", action="store_true", help="add the tiny-task reference row")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    if args.repeats < 2:
        raise SystemExit("error: --repeats must be >= 2 (cosines are between pairs)")
    settings = []
    if args.tiny:
        settings.append(("tiny task, random actor", None, TINY, ONE_STEP, 0, 2 * args.repeats))
    for e, obj in itertools.product(args.episodes, args.objective):
        over = [
            f"init_from={args.init_from}",
            f"ppo.episodes_per_env={e}",
            f"ppo.objective={obj}",
            f"ppo.actor_warmup={args.warmup}",
            f"ppo.iterations={args.warmup + 1}",
            *args.set,
        ]
        name = f"{e} episodes/env, objective {obj}"
        settings.append((name, args.config, over, ONE_STEP, args.warmup, args.repeats))
    rows = []
    print("| setting | episodes | cosine mean | min | max | return | s |")
    print("|---|---|---|---|---|---|---|")
    for name, path, over, one_step, warmup, repeats in settings:
        cfg_warm, cfg = load_config(path, over), load_config(path, over + one_step)
        cos, ret, sec = update_cosines(cfg_warm, cfg, warmup, range(1000, 1000 + repeats))
        n_ep = tasks.count_envs(cfg.ppo.envs, cfg.ppo.episodes_per_env)  # sets expanded
        rows.append(dict(setting=name, episodes=n_ep, cosines=cos.tolist(), episode_return=ret))
        print(
            f"| {name} | {n_ep} | {cos.mean():.3f} | {cos.min():.3f} | {cos.max():.3f} "
            f"| {ret:.1f} | {sec:.0f} |",
            flush=True,
        )
    return rows


if __name__ == "__main__":
    main()
