"""Evolution-strategies probe around a trained policy: is there a better actor nearby?

Antithetic ES with common random numbers on all actor parameters (perturbation sigma times each
leaf's RMS), Adam on the estimated gradient of the smoothed objective. The objective is the
evaluation metric's own quantity: the mean number of steps with Phi >= 0.15 (deterministic
actor) over a fixed set of training episodes (feasible (domain, n) pairs at n = 5..9, as in the
evaluation); a second, disjoint set of start lines twice as large is the validation set.

    python bench/es_probe.py --policy policies/fast_ppo.msgpack --iterations 40 --pairs 8 \
        --episodes-per-n 12 --sigma 0.05 --lr 0.05 --out es.msgpack

Prints the training and validation objective and success every 5 iterations, then writes the
final actor as a policy file (``eval.py --policy`` reads it).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import optax

from jaxcover import checkpoint as ckpt
from jaxcover import tasks
from jaxcover.config import to_dict
from jaxcover.domains import train_domains
from jaxcover.env import CoverageEnv
from jaxcover.evalcli import feasibility_table
from jaxcover.evaluation import feasible_domains
from jaxcover.metrics import PHI_THRESHOLD, success_and_time
from jaxcover.networks import make_actor_policy
from jaxcover.rollout import rollout

COUNTS = (5, 6, 7, 8, 9)


def episode_batch(env_cfg, feas, seed: int, per_n: int):
    """(tasks, keys): ``per_n`` episodes per agent count, cycling over the feasible domains."""
    pairs, keys = [], []
    for n in COUNTS:
        keep, _ = feasible_domains(train_domains(), n, feas)
        for e in range(per_n):
            pairs.append((keep[e % len(keep)], n))
            keys.append(jax.random.fold_in(jax.random.PRNGKey(seed), 1000 * n + e))
    return tasks.params_for(env_cfg, pairs), jnp.stack(keys)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--policy", default="policies/fast_ppo.msgpack")
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--pairs", type=int, default=8, help="antithetic pairs per iteration")
    ap.add_argument("--episodes-per-n", type=int, default=12)
    ap.add_argument("--sigma", type=float, default=0.05, help="relative to each leaf's RMS")
    ap.add_argument("--lr", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--out", default="es.msgpack")
    args = ap.parse_args(argv)

    params0, cfg, _ = ckpt.load_policy(args.policy)
    env = CoverageEnv(cfg.env)
    feas = feasibility_table(train_domains(), COUNTS)
    train_task, train_keys = episode_batch(cfg.env, feas, 777, args.episodes_per_n)
    val_task, val_keys = episode_batch(cfg.env, feas, 4242, 2 * args.episodes_per_n)
    leaves, treedef = jax.tree.flatten(jax.tree.map(jnp.asarray, params0))
    sig = [args.sigma * jnp.maximum(jnp.sqrt(jnp.mean(x**2)), 1e-2) for x in leaves]
    tx = optax.adam(args.lr)
    k_pairs = args.pairs

    def theta_of(z):
        return jax.tree.unflatten(
            treedef, [x + s * zi for x, s, zi in zip(leaves, sig, z, strict=True)]
        )

    def objective(theta, keys, task):
        """(mean steps with Phi >= threshold, success rate) of the deterministic actor."""
        pol = make_actor_policy(cfg.network, theta, True, cfg.controller)
        phi = jax.vmap(lambda k, p: rollout(env, pol, k, p).phi)(keys, task)
        above = (phi[:, 1:] >= PHI_THRESHOLD).sum(-1).astype(jnp.float32)
        success, _ = success_and_time(phi, env.config.dt)  # the paper's reading (Table 1's)
        return above.mean(), success.astype(jnp.float32).mean()

    @jax.jit
    def es_step(z, opt, key):
        ks = jax.random.split(key, len(leaves))
        eps = [jax.random.normal(k, (k_pairs, *x.shape)) for k, x in zip(ks, leaves, strict=True)]

        def fitness(sign):
            zs = jax.vmap(lambda *e: [zi + sign * ei for zi, ei in zip(z, e, strict=True)])(*eps)
            return jax.lax.map(lambda zz: objective(theta_of(zz), train_keys, train_task)[0], zs)

        plus, minus = fitness(1.0), fitness(-1.0)
        d = plus - minus  # common random numbers: same episodes on both sides
        d = d / (jnp.std(d) + 1e-6)
        grad = [jnp.tensordot(d, e, axes=1) / (2 * k_pairs) for e in eps]
        upd, opt = tx.update(grad, opt, z)
        return optax.apply_updates(z, upd), opt

    @jax.jit
    def report(z):
        return objective(theta_of(z), train_keys, train_task), objective(
            theta_of(z), val_keys, val_task
        )

    z = [jnp.zeros_like(x) for x in leaves]
    opt = tx.init(z)
    t0 = time.perf_counter()

    def show(label, z):
        (j, s), (v, vs) = report(z)
        print(
            f"{label}: train {float(j):.2f} steps above, success {float(s):.3f} | "
            f"validation {float(v):.2f}, {float(vs):.3f} ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )

    show("start", z)
    for it in range(args.iterations):
        z, opt = es_step(z, opt, jax.random.fold_in(jax.random.PRNGKey(args.seed), it))
        if (it + 1) % 5 == 0 or it == args.iterations - 1:
            show(f"iteration {it + 1}", z)
    ckpt.save_policy(args.out, jax.device_get(theta_of(z)), to_dict(cfg), {"es": vars(args)})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
