"""Library use: one jitted program trains a grid of seeds x actor learning rates with jax.vmap.

    python examples/sweep.py                      # 3 seeds x 3 learning rates, a few minutes on CPU
    python examples/sweep.py --seeds 4 --lrs 1e-4,3e-4,1e-3,3e-3 --iterations 20 \\
        --config configs/smoke.yaml --set env.max_steps=150 --out sweep_out

Config values are static Python floats inside ``make_train``; the learning rate becomes a traced,
vmappable value with ``make_train(config, inject_lr=True)`` (``optax.inject_hyperparams``) and
``ppo.set_learning_rates``. Behaviour cloning does not depend on the PPO learning rate, so it runs
once per seed and the pre-trained state is shared by that seed's learning rates.

Writes ``OUT/sweep.png`` (learning curves per learning rate, mean and min-max band over seeds;
final value against the learning rate) and ``OUT/sweep.json``; prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxcover import ppo, tasks
from jaxcover.config import ConfigError, load_config

# A small setting that trains 9 runs in a few minutes on a 2-core CPU.
SMALL = [
    "env.max_agents=5",
    "env.max_steps=100",
    "network.lstm_hidden=16",
    "network.lstm_embed=16",
    "network.actor_hidden=[32, 32]",
    "network.critic_model=16",
    "network.critic_key=16",
    "network.critic_ff=32",
    "network.critic_head=32",
    "bc.trajectories=32",
    "bc.envs=[square:4, square:5]",
    "bc.steps=150",
    "bc.batch_size=64",
    "ppo.envs=[square:4, square:5, pentagon:4]",
    "ppo.episodes_per_env=2",
    "ppo.epochs=2",
    "ppo.minibatches=2",
]


def parse_args(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--config", default=None, help="YAML config (default: the built-in SMALL)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--lrs", default="3e-5,3e-4,3e-3", help="comma-separated actor learning rates")
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument(
        "--metric",
        default="final_phi",
        help="metric to plot (final_phi, episode_return, success_rate, ...)",
    )
    ap.add_argument("--out", default="sweep_out")
    return ap.parse_args(argv)


def make_sweep(cfg, seeds: int, iterations: int):
    """The jitted sweep ``(keys (seeds,), lrs (L,)) -> (final actor parameters, metrics
    {name: (seeds, L, iterations)})``."""
    tr = ppo.make_train(cfg, inject_lr=True)

    @jax.jit
    def sweep(keys, lrs):
        states = jax.vmap(lambda k, i: tr.init(k).replace(tag=i))(keys, jnp.arange(seeds))

        def one(rs, lr):  # one (seed, learning rate) run, from iteration 0 (unbatched)
            return tr.run(ppo.set_learning_rates(rs, actor_lr=lr), iterations, 0)

        per_seed = lambda rs: jax.vmap(one, in_axes=(None, 0))(rs, lrs)
        final, m = jax.vmap(per_seed)(states)
        return final.actor_params, m

    return sweep


def run_sweep(cfg, seeds: int, lrs, iterations: int, metric: str | None = None):
    """Metrics {name: (seeds, len(lrs), iterations)} and the final actor parameters. A
    ``metric`` the trainer does not log is a ValueError before anything is trained."""
    sweep = make_sweep(cfg, seeds, iterations)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), seeds)
    lrs = jnp.asarray(lrs, jnp.float32)
    if metric is not None:
        names = jax.eval_shape(sweep, keys, lrs)[1]  # traced, not run
        if metric not in names:
            raise ValueError(f"unknown --metric {metric!r}; one of {', '.join(sorted(names))}")
    return sweep(keys, lrs)


def plot(metrics, lrs, name, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    y = np.asarray(metrics[name])  # (S, L, I)
    it = np.arange(1, y.shape[-1] + 1)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(lrs)))
    for j, lr in enumerate(lrs):
        ys = y[:, j]
        ax1.plot(it, ys.mean(0), color=colors[j], label=f"actor lr {lr:g}")
        ax1.fill_between(it, ys.min(0), ys.max(0), color=colors[j], alpha=0.2)
    ax1.set_xlabel("PPO iteration")
    ax1.set_ylabel(name)
    ax1.set_title(f"{y.shape[0]} seeds per learning rate (mean, min-max)")
    ax1.legend()
    last = y[:, :, -1]
    for s in range(last.shape[0]):
        ax2.scatter(lrs, last[s], color="0.6", s=12, zorder=1)
    sd = last.std(0, ddof=1) if last.shape[0] > 1 else np.zeros(len(lrs))
    ax2.errorbar(lrs, last.mean(0), yerr=sd, fmt="o-", color="C3", capsize=4, zorder=2)
    positive = [lr for lr in lrs if lr > 0]
    if len(positive) == len(lrs):
        ax2.set_xscale("log")
    elif positive:  # lr 0 (a frozen actor) as well: linear near 0, logarithmic beyond
        ax2.set_xscale("symlog", linthresh=min(positive))
    ax2.set_xlabel("actor learning rate")
    ax2.set_ylabel(f"{name} at iteration {y.shape[-1]}")
    ax2.set_title("final value: seeds (grey), mean ± sd (red)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    a = parse_args(argv)
    try:
        lrs = [float(x) for x in a.lrs.split(",") if x.strip()]
    except ValueError:
        sys.exit(f"--lrs must be comma-separated numbers, got {a.lrs!r}")
    if not all(np.isfinite(lr) and lr >= 0 for lr in lrs):  # a negative one ascends the loss
        sys.exit(f"--lrs must be finite learning rates >= 0, got {a.lrs!r}")
    overrides = (SMALL if a.config is None else []) + a.set + [f"ppo.iterations={a.iterations}"]
    try:
        cfg = load_config(a.config, overrides)
    except ConfigError as e:
        sys.exit(f"config error: {e}")
    if a.seeds < 1 or not lrs:
        sys.exit("need --seeds >= 1 and at least one learning rate")
    n_env = tasks.count_envs(cfg.ppo.envs, cfg.ppo.episodes_per_env)
    print(
        f"sweep: {a.seeds} seeds x {len(lrs)} actor learning rates = {a.seeds * len(lrs)} runs "
        f"in one jit, {a.iterations} iterations, {n_env} envs x {cfg.env.max_steps} steps each"
    )
    t0 = time.perf_counter()
    try:
        _, m = run_sweep(cfg, a.seeds, lrs, a.iterations, metric=a.metric)
    except ValueError as e:  # the metric, or what building the tasks finds
        sys.exit(f"error: {e}")
    m = jax.device_get(m)
    wall = time.perf_counter() - t0
    os.makedirs(a.out, exist_ok=True)
    plot(m, lrs, a.metric, os.path.join(a.out, "sweep.png"))
    env_steps = a.seeds * len(lrs) * a.iterations * n_env * cfg.env.max_steps
    rows = []
    print(f"\ndone in {wall:.0f}s (compile included; {env_steps / wall:,.0f} env-steps/s)\n")
    print(
        "| actor lr | final_phi (mean ± sd) | episode_return (mean ± sd) | success_rate | seeds |"
    )
    print("|---|---|---|---|---|")
    for j, lr in enumerate(lrs):
        last = {k: np.asarray(v)[:, j, -1] for k, v in m.items()}
        sd = lambda x: float(np.std(x, ddof=1)) if x.size > 1 else 0.0
        row = {
            "actor_lr": lr,
            "final_phi_mean": float(last["final_phi"].mean()),
            "final_phi_sd": sd(last["final_phi"]),
            "episode_return_mean": float(last["episode_return"].mean()),
            "episode_return_sd": sd(last["episode_return"]),
            "success_rate_mean": float(last["success_rate"].mean()),
            "per_seed_final_phi": last["final_phi"].tolist(),
        }
        rows.append(row)
        print(
            f"| {lr:g} | {row['final_phi_mean']:.3f} ± {row['final_phi_sd']:.3f} "
            f"| {row['episode_return_mean']:.0f} ± {row['episode_return_sd']:.0f} "
            f"| {row['success_rate_mean']:.2f} | {a.seeds} |"
        )
    curves = {k: np.asarray(v).tolist() for k, v in m.items()}
    with open(os.path.join(a.out, "sweep.json"), "w") as f:
        json.dump({"lrs": lrs, "seeds": a.seeds, "rows": rows, "curves": curves, "wall_s": wall}, f)
    print(f"\nplot: {os.path.join(a.out, 'sweep.png')}")


if __name__ == "__main__":
    main()
