"""Subprocess side of ``test_distributed.py`` (needs several devices, so not the pytest process).

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python tests/dist_worker.py PART OUT.json
    JAX_COORDINATOR_ADDRESS=... JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=i \
        python tests/dist_worker.py multihost OUT.npz

PART ``ppo`` (PPO on 1, 2, 4 devices; also writes the 1-device actor to OUT.json.npz), ``bc``
(BC pre-training on 1 and 4 devices, vmapped learning-rate sweep) or ``eval`` (evaluation on 1,
2, 4 devices) writes the largest differences to OUT.json; ``seeds`` (train.py with --seeds 2 on
1 and 2 devices; run it with device_count=2) likewise. ``multihost``: one process of a
2-process run; writes its copy of the trained actor and its hybrid evaluation row to OUT.npz.
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax
import jax.numpy as jnp
import numpy as np
from test_training import TINY

from jaxcover import evaluation as EV
from jaxcover import parallel, ppo, tasks
from jaxcover.config import load_config
from jaxcover.controller import make_controller_policy
from jaxcover.layout import LayoutConfig, PlannedPolicy
from jaxcover.networks import Critic, make_actor_policy

MODE = sys.argv[1]
if MODE == "multihost":  # importing JAX is fine; no device may be touched before this
    assert parallel.maybe_initialize_distributed(), "expected a multi-process launch"

PPO_ONLY = TINY + ["bc.enabled=false", "ppo.iterations=2"]


def max_diff(a, b) -> float:
    d = jax.tree.map(lambda x, y: float(np.max(np.abs(np.asarray(x) - np.asarray(y)))), a, b)
    return max(jax.tree.leaves(d))


def critic_values(cfg, params, obs_own, mask):
    return np.asarray(Critic(cfg.network).apply(params, obs_own, mask, jnp.ones(mask.shape[:1])))


def save_flat(path, tree, **extra):
    flat = {
        jax.tree_util.keystr(p): np.asarray(x) for p, x in jax.tree_util.tree_leaves_with_path(tree)
    }
    flat.update({f"__{k}": np.asarray(v) for k, v in extra.items()})
    with open(path, "wb") as f:
        np.savez(f, **flat)


def part_ppo(out):
    """PPO iterations from the same initial state on 1, 2 and 4 devices."""
    res = {}
    cfg = load_config(None, PPO_ONLY)
    key = jax.random.PRNGKey(0)
    ref = None
    for d in (1, 2, 4):
        mesh = parallel.make_mesh(d)
        tr = ppo.make_train(cfg, mesh=mesh)
        rs = jax.jit(tr.init_bc_free)(parallel.replicate(key, mesh))
        rs, m = jax.jit(tr.run, static_argnums=1)(rs, 2)
        rs = jax.block_until_ready(rs)
        res[f"replicated_{d}"] = all(x.sharding.is_fully_replicated for x in jax.tree.leaves(rs))
        if ref is None:
            ref = jax.device_get((rs, m))
            save_flat(out + ".npz", ref[0].actor_params)
            continue
        res[f"actor_diff_{d}"] = max_diff(ref[0].actor_params, rs.actor_params)
        res[f"critic_diff_{d}"] = max_diff(ref[0].critic_params, rs.critic_params)
        res[f"opt_diff_{d}"] = max_diff(
            (ref[0].actor_opt, ref[0].critic_opt), (rs.actor_opt, rs.critic_opt)
        )
        ret = ref[1]["episode_return"]
        res[f"return_rel_{d}"] = float(
            np.max(np.abs(ret - m["episode_return"])) / np.max(np.abs(ret))
        )
        res[f"key_equal_{d}"] = bool(np.array_equal(ref[0].key, rs.key))
        if d == 4:  # the rollout really is split over the devices
            traj, _ = jax.jit(tr.collect)(rs.actor_params, rs.key)
            res["rollout_spec_4"] = str(traj[0].sharding.spec)
            res["rollout_shards_4"] = len({sh.device for sh in traj[0].addressable_shards})
    return res


def part_bc(out):
    """BC pre-training with the expert rollouts split over 4 devices; a vmapped lr sweep."""
    res = {}
    key = jax.random.PRNGKey(0)
    cfg_bc = load_config(None, TINY + ["bc.steps=30"])
    bc = {}
    for d in (1, 4):
        mesh = parallel.make_mesh(d)
        tr = ppo.make_train(cfg_bc, mesh=mesh)
        rs = jax.jit(tr.init_bc_free)(parallel.replicate(key, mesh))
        rs, _ = jax.jit(tr.pretrain)(rs, parallel.replicate(jax.random.PRNGKey(1), mesh))
        bc[d] = jax.device_get(rs)
    res["bc_actor_diff_4"] = max_diff(bc[1].actor_params, bc[4].actor_params)
    # The attention key bias has an exactly zero gradient (softmax is shift-invariant), so Adam
    # (eps 1e-8) turns float noise into +-lr steps there; compare what the critic computes.
    own = jax.random.normal(jax.random.PRNGKey(2), (16, cfg_bc.env.max_agents, 8)) * 3
    mask = jnp.arange(cfg_bc.env.max_agents)[None] < jnp.array([4, 3] * 8)[:, None]
    v1 = critic_values(cfg_bc, bc[1].critic_params, own, mask)
    v4 = critic_values(cfg_bc, bc[4].critic_params, own, mask)
    res["bc_critic_value_rel_4"] = float(np.max(np.abs(v1 - v4)) / np.max(np.abs(v1)))
    # inject_lr: a vmapped learning-rate sweep (the test compares lr = ppo.actor_lr with the
    # plain-Adam 1-device run of part_ppo)
    cfg = load_config(None, PPO_ONLY)
    tr_inj = ppo.make_train(cfg, inject_lr=True)
    lrs = jnp.array([cfg.ppo.actor_lr, 10 * cfg.ppo.actor_lr])

    def sweep(lr):
        rs = ppo.set_learning_rates(tr_inj.init_bc_free(key), actor_lr=lr)
        return tr_inj.run(rs, 2)[0].actor_params

    swept = jax.device_get(jax.jit(jax.vmap(sweep))(lrs))
    save_flat(out + ".npz", jax.tree.map(lambda x: x[0], swept))
    res["lr_sweep_diff"] = max_diff(
        jax.tree.map(lambda x: x[0], swept), jax.tree.map(lambda x: x[1], swept)
    )
    return res


def part_seeds(out):
    """train.py itself with --seeds 2 on 1 and 2 devices (and ppo.actor_warmup=1): the same
    actors. Its seeds are vmapped on top of the device split. Run in a process with exactly 2
    devices: there, on a 2-core machine, a vmapped initialisation of the seeds never returned."""
    import tempfile

    from test_training import _load_script

    from jaxcover import checkpoint as ckpt

    train = _load_script("train.py")
    res, actors = {}, {}
    tmp = tempfile.mkdtemp()
    for d in (1, 2):
        run = os.path.join(tmp, f"d{d}")
        argv = ["--out", run, "--no-eval", "--seeds", "2", "--devices", str(d)]
        # the default network sizes: with the tiny ones the vmapped initialisation did not hang
        for s in [s for s in PPO_ONLY if not s.startswith("network.")] + ["ppo.actor_warmup=1"]:
            argv += ["--set", s]
        train.main(argv)
        actors[d] = [
            ckpt.load_policy(os.path.join(run, f))[0]
            for f in ("policy.msgpack", "policy_seed1.msgpack")
        ]
        with open(os.path.join(run, "metrics.jsonl")) as f:
            rows = [json.loads(x) for x in f]
        rows = [r for r in rows if r["iteration"] > 0]  # iteration 0: the start's evaluation
        res[f"warmup_loss_nan_{d}"] = [bool(np.isnan(r["actor_loss"])) for r in rows]
    res["seed_actor_diff_2"] = max(
        max_diff(a, b) for a, b in zip(actors[1], actors[2], strict=True)
    )
    res["seeds_differ"] = max_diff(actors[1][0], actors[1][1])
    return res


def part_eval(out):
    """Evaluation (actor and controller) with the episodes split over 1, 2 and 4 devices."""
    res = {}
    cfg, tr, actor, planned, doms = _eval_setting()
    pols = {"policy": actor, "controller": make_controller_policy(cfg.controller)}
    # the hybrid (jaxcover.layout): planned host-side, sub-batches split over the devices
    pols["planned"] = planned
    p10 = tasks.params_for(tr.env.config, [(doms[i % 2], 4) for i in range(10)])
    phis, rows = {}, {}
    for d in (1, 2, 4):
        mesh = parallel.make_mesh(d)
        rows[d] = []
        for name, pol in pols.items():  # what EV.evaluate does, keeping the Phi curves
            fn = EV.make_episode_fn(tr.env, pol, mesh)  # 10 episodes: uneven over 4 devices
            phis[(d, name)] = np.asarray(fn(jax.random.PRNGKey(7), p10)[0])
            ep = EV.run_episodes(tr.env, fn, jax.random.PRNGKey(3), doms, 4, 10)
            rows[d].append(EV.summarize_episodes(name, 4, ep))
    for d in (2, 4):
        res[f"phi_equal_{d}"] = all(
            np.array_equal(phis[(1, n)], phis[(d, n)], equal_nan=True) for n in pols
        )
        for tag, t_end in (("", None), ("_20s", 201)):  # whole episode; the first 20 s
            res[f"phi_rel{tag}_{d}"] = max(
                float(
                    np.max(np.abs(phis[(1, n)][:, :t_end] - phis[(d, n)][:, :t_end]))
                    / np.max(np.abs(phis[(1, n)]))
                )
                for n in pols
            )
        res[f"rows_{d}"] = rows[d]
    res["rows_1"] = rows[1]
    # eval.py on a run directory with two seeds (initial parameters stand in for trained ones)
    import tempfile

    from jaxcover import checkpoint as ckpt
    from jaxcover import evalcli
    from jaxcover.config import to_dict

    with tempfile.TemporaryDirectory() as run:
        for s, name in enumerate(("policy.msgpack", "policy_seed1.msgpack")):
            p = jax.jit(tr.init_bc_free)(jax.random.PRNGKey(10 + s)).actor_params
            ckpt.save_policy(os.path.join(run, name), p, to_dict(cfg))
        ev = os.path.join(run, "eval")
        evalcli.main(
            ["--policy", run, "--episodes", "8", "--agents", "3", "--domains", "square"]
            + ["--no-figures", "--no-feasibility", "--devices", "4", "--out", ev]
        )
        with open(os.path.join(ev, "results.json")) as f:
            payload = json.load(f)
        with open(os.path.join(ev, "across_policies.md")) as f:
            res["cli_table"] = f.read()
    res["cli_methods"] = [r["method"] for r in payload["rows"]]
    res["cli_devices"] = payload["devices"]
    res["cli_summary"] = payload["across_policies"]
    return res


def _eval_setting():
    """part_eval's setting: (config, trainer, its initial actor, the hybrid with that actor as
    the fallback, the tasks' domains)."""
    cfg = load_config(None, PPO_ONLY + ["env.max_steps=300"])  # 30 s: the controller succeeds
    tr = ppo.make_train(cfg)
    pa = jax.jit(tr.init_bc_free)(jax.random.PRNGKey(0)).actor_params
    actor = make_actor_policy(cfg.network, pa, ctrl_cfg=cfg.controller)
    small = LayoutConfig(grid=16, lloyd_iters=8, descent_steps=40, restarts=4)
    doms = [tasks.parse_spec("square:3")[0], tasks.parse_spec("pentagon:3")[0]]
    return cfg, tr, actor, PlannedPolicy("switch", small, policy=actor), doms


def multihost(out):
    """One process of a 2-process run (2 devices each): PPO iterations over all 4 devices, then
    part_eval's hybrid evaluated with its episodes split over all 4 (planned host-side by every
    process on the same values)."""
    cfg = load_config(None, PPO_ONLY)
    mesh = parallel.make_mesh()
    logged = []
    tr = ppo.make_train(cfg, mesh=mesh, log_fn=lambda m: logged.append(int(m["iteration"])))
    rs = jax.jit(tr.init_bc_free)(parallel.replicate(jax.random.PRNGKey(0), mesh))
    rs, _ = jax.jit(tr.run, static_argnums=1)(rs, 2)
    actor = parallel.to_host(rs.actor_params)
    _, tr_eval, _, planned, doms = _eval_setting()
    fn = EV.make_episode_fn(tr_eval.env, planned, mesh)
    ep = EV.run_episodes(tr_eval.env, fn, jax.random.PRNGKey(3), doms, 4, 10)
    row = EV.summarize_episodes("planned", 4, ep)
    save_flat(
        out,
        actor,
        logged=logged,
        devices=[jax.device_count(), jax.local_device_count()],
        planned_row=json.dumps(row),
    )


if __name__ == "__main__":
    out = sys.argv[2]
    if MODE == "multihost":
        multihost(out)
    else:
        assert jax.device_count() >= (2 if MODE == "seeds" else 4), jax.devices()
        res = {"ppo": part_ppo, "bc": part_bc, "eval": part_eval, "seeds": part_seeds}[MODE](out)
        with open(out, "w") as f:
            json.dump(res, f, indent=1)
