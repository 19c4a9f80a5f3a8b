"""The training loop: its throughput, and whether PPO learns the task from scratch.

    python bench/train_throughput.py [--config configs/paper.yaml] [--iters 3] [--set k=v ...]
                                     [--frozen-actor]
    python bench/train_throughput.py --scratch [--agents 2 3] [--iterations 150]
                                     [--out bench/results/ppo_scratch]

One env-step = one environment advancing one step with all its agents. Prints a Markdown table.
``--frozen-actor`` adds, for each config, a row with every iteration inside ``ppo.actor_warmup``
(the critic alone is updated), which is what the warm-up iterations of a fine-tuning run cost.

``--scratch``: PPO from a random initialisation, no BC: configs/mappo.yaml with ``SETTINGS``
(small networks, a non-residual actor, the paper's reward as the released code scales it) on
the square with 2 and 3 agents. It compares the mean action's final Phi with the classical
controller's on the same start states and with the estimated minimum of Phi
(jaxcover.subcover: with 2 or 3 agents the square has no l_d-subcover, so the optimum is that
minimum, not 0), prints a Markdown table and writes OUT.md, OUT.json and OUT.png (the return
and final Phi against env-steps).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxcover import domains, ppo, rollout, subcover, tasks
from jaxcover.config import load_config
from jaxcover.controller import make_controller_policy
from jaxcover.networks import make_actor_policy


def measure(config_path, overrides, iters, frozen=False):
    # every timed iteration updates the actor, or (frozen) none does: a config's
    # ppo.actor_warmup would otherwise freeze it in the first iterations, which are timed here
    extra = [f"ppo.actor_warmup={1000000 if frozen else 0}"]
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


SETTINGS = [  # on configs/mappo.yaml: a plain actor from random init on the released reward
    "bc.enabled=false",
    "controller.c=2",  # the calibrated controller (the table's reference)
    "controller.a_h=8",
    "controller.a_i=8",
    "network.init_log_std=-0.69",
    "network.min_log_std=-4.6",
    "network.max_log_std=-0.69",
    "ppo.advantage=mc",
    "ppo.fail_penalty=0",
    "ppo.phi_shaping=0",
    "ppo.actor_warmup=0",
    "network.residual_frame=world",
    "bc.trajectories=1200",
    "bc.steps=1500",
    "network.residual=false",
    "ppo.objective=potential",
    "ppo.gamma=0.99",
    "ppo.reward_scale=0.05",
    "ppo.episodes_per_env=16",
    "ppo.epochs=4",
    "ppo.minibatches=4",
    "ppo.subsample=0.5",
    "ppo.actor_lr=3e-4",
    "ppo.critic_lr=1e-3",
    "ppo.eval_every=5",
    "network.actor_hidden=[64,64]",
    "network.lstm_hidden=16",
    "network.lstm_embed=16",
]


def final_phi(env, policy, task, key):
    traj = rollout.batched_rollout(env, policy, key, task)
    return float(jnp.mean(traj.phi[:, -1])), float(jnp.mean(jnp.sum(traj.reward, axis=(1, 2))))


def scratch_run(n, iterations, seed):
    spec = f"square:{n}"
    cfg = load_config(
        "configs/mappo.yaml",
        SETTINGS + [f"ppo.envs=[{spec}]", f"ppo.iterations={iterations}", f"seed={seed}"],
    )
    rows = []
    tr = ppo.make_train(cfg, log_fn=rows.append)
    t0 = time.perf_counter()
    rs = jax.jit(tr.init_bc_free)(jax.random.PRNGKey(seed))
    start_actor = rs.actor_params
    rs, _ = jax.jit(tr.run, static_argnums=1)(rs, iterations)
    jax.block_until_ready(rs)
    wall = time.perf_counter() - t0
    # the same 64 evaluation episodes for the random start, the trained actor and the controller
    env = tr.env
    eval_task = tasks.params_from_specs(cfg.env, [spec], repeat=64)
    key = jax.random.PRNGKey(1000 + seed)
    policies = {
        "random start": make_actor_policy(cfg.network, start_actor),
        "PPO": make_actor_policy(cfg.network, rs.actor_params),
        "controller": make_controller_policy(cfg.controller),
    }
    res = {name: final_phi(env, p, eval_task, key) for name, p in policies.items()}
    best = subcover.min_potential(domains.square().polygon(), n, jax.random.PRNGKey(0))
    steps = np.arange(1, len(rows) + 1) * len(jax.tree.leaves(tr.task)[0]) * cfg.env.max_steps
    curve = {
        "env_steps": steps.tolist(),
        "episode_return": [float(r["episode_return"]) for r in rows],
        "final_phi": [float(r["final_phi"]) for r in rows],
    }
    return {"agents": n, "wall_s": wall, "min_phi": best, "final": res, "curve": curve}


def scratch(a):
    results = [scratch_run(n, a.iterations, a.seed) for n in a.agents]
    lines = [
        f"PPO from random initialisation, {a.iterations} iterations, square, seed {a.seed}; "
        "final Phi of the mean action on 64 episodes (the same for every column)",
        "",
        "| agents | random start | PPO | controller | min Phi (optimum) | episode return start -> end | train s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        f, c = r["final"], r["curve"]["episode_return"]
        lines.append(
            f"| {r['agents']} | {f['random start'][0]:.3f} | {f['PPO'][0]:.3f} | "
            f"{f['controller'][0]:.3f} | {r['min_phi']:.3f} | {c[0]:.0f} -> {c[-1]:.0f} | "
            f"{r['wall_s']:.0f} |"
        )
    text = "\n".join(lines)
    print(text)
    with open(a.out + ".md", "w") as fh:
        fh.write(text + "\n")
    with open(a.out + ".json", "w") as fh:
        json.dump({"iterations": a.iterations, "results": results}, fh, indent=1)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for r in results:
        c = r["curve"]
        axes[0].plot(c["env_steps"], c["episode_return"], label=f"{r['agents']} agents")
        axes[1].plot(c["env_steps"], c["final_phi"], label=f"{r['agents']} agents (PPO)")
        axes[1].axhline(r["final"]["controller"][0], ls="--", lw=1, color="gray")
        axes[1].axhline(r["min_phi"], ls=":", lw=1, color="black")
    axes[0].set(xlabel="env-steps", ylabel="episode return (stochastic policy)")
    axes[1].set(xlabel="env-steps", ylabel="final Phi", yscale="log")
    axes[1].legend(title="dashed: controller, dotted: min Phi", fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(a.out + ".png", dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", action="append", default=None)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--json")
    ap.add_argument("--frozen-actor", action="store_true")
    ap.add_argument("--scratch", action="store_true", help="PPO from random init (see above)")
    ap.add_argument("--agents", type=int, nargs="+", default=[2, 3])
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench/results/ppo_scratch")
    a = ap.parse_args()
    if a.scratch:
        return scratch(a)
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
