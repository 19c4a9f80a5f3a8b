"""Network cost vs size: forward + backward agent-samples/s of the actor and the critic.

One agent-sample = one agent's observation (own state + the n-1 sorted relative positions) in a
minibatch of states with 9 agents each. Timed: ``jax.grad`` of a scalar loss of the actor's mean
(resp. the critic's values) w.r.t. the parameters, jitted, after a warm-up call. Both wall-clock
and process-CPU rates are printed, since other jobs may share the machine, with the actor's
FLOPs per sample from XLA's cost analysis of the same compiled program (the rate at which a
size or encoder should slow down, independent of the load).

    python bench/network_throughput.py [--hidden 16 32 64 128 256] [--batch 512] [--json PATH]
    python bench/network_throughput.py --hidden 32 --mlp 128 128 --encoders lstm set attention

The sizes are the actor's LSTM hidden size; the LSTM embedding follows it (min(hidden, 64),
released: 64) and the MLP is ``--mlp`` (default 64 64, the fast config; the paper config uses
128 128; the released actor 256 256 with an LSTM of 256). ``--encoders`` times the actor with each
``network.actor_encoder`` (the paper's LSTM, or the permutation-invariant set / attention
encoders of the same width); ``--lstm-nearest K ...`` times the LSTM over the K nearest others only
(``network.lstm_nearest``; 0, the default, reads all eight).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import time_call2  # noqa: E402

from jaxcover.networks import ENCODERS, Actor, Critic, NetworkConfig, init_networks  # noqa: E402

A = 9


def xla_flops(fn, *args) -> float:
    """FLOPs of one call of the jitted ``fn``, from XLA's cost analysis of the compiled program
    (nan where the backend gives none)."""
    ca = fn.lower(*args).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca  # a list of dicts in older jax
    return float((ca or {}).get("flops", float("nan")))


def measure(hidden: int, mlp: tuple[int, ...], batch: int, encoder: str = "lstm", nearest=0):
    cfg = NetworkConfig(
        lstm_hidden=hidden,
        lstm_embed=min(hidden, 64),
        actor_hidden=mlp,
        actor_encoder=encoder,
        lstm_nearest=nearest if "lstm" in encoder.split("+") else 0,
    )
    pa, pc = init_networks(cfg, jax.random.PRNGKey(0), A)
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    own = jax.random.normal(k[0], (batch, A, 8))
    others = jax.random.normal(k[1], (batch, A, A - 1, 2)) * 5
    omask = jnp.ones((batch, A, A - 1), bool)
    amask = jnp.ones((batch, A), bool)
    ld = jnp.ones((batch, 1))
    actor, critic = Actor(cfg), Critic(cfg)

    @jax.jit
    def g_actor(p):
        return jax.grad(lambda p: jnp.mean(actor.apply(p, own, others, omask, ld)[0] ** 2))(p)

    @jax.jit
    def g_critic(p):
        return jax.grad(lambda p: jnp.mean(critic.apply(p, own, amask, ld[:, 0]) ** 2))(p)

    n = batch * A
    flops = xla_flops(g_actor, pa) / n
    wa, ca = time_call2(g_actor, pa)
    wc, cc = time_call2(g_critic, pc)
    n_params = sum(x.size for x in jax.tree.leaves(pa))
    return {
        "encoder": encoder,
        "lstm_nearest": cfg.lstm_nearest,
        "lstm_hidden": hidden,
        "mlp": list(mlp),
        "actor_params": int(n_params),
        "actor_flops_per_sample": flops,
        "actor_samples_per_s": n / wa,
        "actor_samples_per_cpu_s": n / ca,
        "critic_samples_per_s": n / wc,
        "critic_samples_per_cpu_s": n / cc,
    }


def reads(r) -> str:
    """What the LSTM reads: the K nearest others, all of them, or nothing (no LSTM)."""
    if "lstm" not in r["encoder"].split("+"):
        return "-"
    return f"{r['lstm_nearest']} nearest" if r["lstm_nearest"] else "all"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--hidden", type=int, nargs="+", default=[16, 32, 64, 128, 256])
    ap.add_argument("--mlp", type=int, nargs="+", default=[64, 64])
    ap.add_argument("--batch", type=int, default=512, help="states per minibatch (9 agents each)")
    ap.add_argument("--encoders", nargs="+", default=["lstm"], choices=list(ENCODERS))
    ap.add_argument(
        "--lstm-nearest",
        type=int,
        nargs="+",
        default=[0],
        help="LSTM reads only the K nearest others, 0: all (encoders without an LSTM: once)",
    )
    ap.add_argument("--json")
    a = ap.parse_args()
    print(f"device: {jax.devices()[0].device_kind}; load average {os.getloadavg()[0]:.2f}")
    rows = [
        measure(h, tuple(a.mlp), a.batch, e, k)
        for e in a.encoders
        for k in (a.lstm_nearest if "lstm" in e.split("+") else [0])
        for h in a.hidden
    ]
    print(
        "| encoder | LSTM reads | hidden | MLP | actor params | actor kFLOP/sample | actor fwd+bwd samples/s (wall) | (CPU) "
        "| critic fwd+bwd samples/s (wall) | (CPU) |"
    )
    print("|---|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['encoder']} | {reads(r)} | {r['lstm_hidden']} | {'x'.join(map(str, r['mlp']))} "
            f"| {r['actor_params']:,} | {r['actor_flops_per_sample'] / 1e3:,.0f} "
            f"| {r['actor_samples_per_s']:,.0f} | {r['actor_samples_per_cpu_s']:,.0f} "
            f"| {r['critic_samples_per_s']:,.0f} | {r['critic_samples_per_cpu_s']:,.0f} |"
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
