"""Trainer tests on a tiny setting: BC learns, PPO updates, vmap over seeds, resume == straight run."""

import dataclasses
import json
import os
import re
import subprocess
import sys

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from jaxcover import checkpoint as ckpt
from jaxcover import ppo, tasks
from jaxcover.config import ConfigError, load_config
from jaxcover.env import EnvConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

TINY = [
    "env.max_agents=4",
    "env.max_steps=20",
    "network.lstm_hidden=8",
    "network.lstm_embed=8",
    "network.actor_hidden=[16, 16]",
    "network.critic_model=8",
    "network.critic_key=8",
    "network.critic_ff=16",
    "network.critic_head=16",
    "bc.trajectories=16",
    "bc.envs=[square:3, square:4]",
    "bc.steps=60",
    "bc.batch_size=32",
    "bc.actor_lr=0.003",
    "ppo.iterations=2",
    "ppo.envs=[square:4, pentagon:3]",
    "ppo.episodes_per_env=2",
    "ppo.epochs=2",
    "ppo.minibatches=2",
    "checkpoint_every=1",
]


@pytest.fixture(scope="module")
def trainer():
    cfg = load_config(None, TINY)
    return ppo.make_train(cfg)


@pytest.fixture(scope="module")
def jitted(trainer):
    return {
        "init": jax.jit(trainer.init_bc_free),
        "pretrain": jax.jit(trainer.pretrain),
        "run": jax.jit(trainer.run, static_argnums=1),  # run(rs, 1): one PPO iteration
    }


@pytest.mark.slow
def test_bc_loss_falls(jitted):
    rs = jitted["init"](jax.random.PRNGKey(0))
    _, m = jitted["pretrain"](rs, jax.random.PRNGKey(1))
    la = np.asarray(m["bc_actor_loss"])
    lc = np.asarray(m["bc_critic_loss"])
    assert np.all(np.isfinite(la)) and np.all(np.isfinite(lc))
    assert la[-10:].mean() < 0.7 * la[:10].mean()
    assert lc[-10:].mean() < lc[:10].mean()


def test_train_then_evaluate_end_to_end(jitted, trainer, tmp_path):
    """The library's whole path, as train.py runs it: BC, a PPO iteration, the policy file, and
    its evaluation beside the controller on the same episodes (train.py's last step)."""
    from jaxcover import evaluate_policy_file
    from jaxcover.config import to_dict

    rs = jitted["init"](jax.random.PRNGKey(0))
    rs, _ = jitted["pretrain"](rs, jax.random.PRNGKey(1))
    rs, m = jitted["run"](rs, 1)
    assert int(rs.iteration) == 1 and np.all(np.isfinite(np.asarray(m["episode_return"])))
    path = tmp_path / "policy.msgpack"
    ckpt.save_policy(str(path), rs.actor_params, to_dict(trainer.config), {"iterations": 1})
    out = tmp_path / "eval"
    rows, excluded = evaluate_policy_file(
        str(path), episodes=3, agents=(4,), domains="square", out_dir=str(out)
    )
    assert excluded == [] and [(r["method"], r["agents"]) for r in rows] == [
        ("policy", 4),
        ("controller", 4),
    ]
    for r in rows:
        assert r["episodes"] == 3 and 0.0 <= r["success_rate"] <= 1.0
    saved = json.loads((out / "results.json").read_text())["rows"]
    assert [r["method"] for r in saved] == ["policy", "controller"]
    assert (out / "table.md").exists() and (out / "results.csv").exists()


@pytest.mark.slow
def test_dagger_rounds_aggregate_and_fit(trainer, tmp_path):
    from jaxcover import bc
    from jaxcover.controller import make_controller_policy

    cfg = load_config(
        None, TINY + ["bc.dagger_rounds=2", "bc.dagger_trajectories=4", "bc.dagger_steps=20"]
    )
    logged = []
    tr = ppo.make_train(cfg, bc_log_fn=logged.append)
    rs = jax.jit(tr.init_bc_free)(jax.random.PRNGKey(0))
    rs2, m = jax.jit(tr.pretrain)(rs, jax.random.PRNGKey(1))
    la = np.asarray(m["bc_actor_loss"])
    assert la.shape == (60 + 2 * 20,) and np.all(np.isfinite(la))
    # the learner's own rollouts after each fit (0, 1, 2 rounds), logged from inside jit
    sr = np.asarray(m["dagger_success_rate"])
    assert sr.shape == (3,) and np.all((sr >= 0) & (sr <= 1))
    assert sorted(int(x["round"]) for x in logged) == [0, 1, 2]
    by_round = {int(x["round"]): float(x["success_rate"]) for x in logged}
    np.testing.assert_allclose([by_round[r] for r in range(3)], sr)
    # the actor after each fit, stacked: the last is the returned actor, the rounds differ
    snaps = m["dagger_actor_params"]
    for s_leaf, a_leaf in zip(
        jax.tree.leaves(snaps), jax.tree.leaves(rs2.actor_params), strict=True
    ):
        assert s_leaf.shape == (3, *a_leaf.shape)
        np.testing.assert_array_equal(np.asarray(s_leaf[-1]), np.asarray(a_leaf))
    assert any(float(jnp.max(jnp.abs(x[0] - x[1]))) > 0 for x in jax.tree.leaves(snaps))
    # train.py writes them as policy files (one seed here); bench/time_to_bar.py reads them
    out = tmp_path / "run"
    logged_rows = [dict(x, seconds=1.0 + int(x["round"])) for x in logged]
    _load_script("train.py").write_dagger_actors(
        str(out), jax.tree.map(lambda x: x[None], snaps), cfg, logged_rows
    )
    files = sorted(os.listdir(out / "dagger"))
    assert files == ["round_00.msgpack", "round_01.msgpack", "round_02.msgpack"]
    p1, cfg1, extra = ckpt.load_policy(str(out / "dagger" / "round_01.msgpack"))
    assert extra["dagger_round"] == 1 and extra["seconds"] == 2.0
    assert cfg1.bc.dagger_rounds == 2
    for x, y in zip(jax.tree.leaves(p1), jax.tree.leaves(snaps), strict=True):
        np.testing.assert_array_equal(x, np.asarray(y[1]))
    # every second round (and the last) evaluated beside the controller on the same episodes
    _load_script("bench/time_to_bar.py").main(
        [
            str(out),
            "--episodes",
            "4",
            "--agents",
            "4",
            "--domains",
            "square",
            "--every",
            "2",
            "--json",
            str(out / "ttb.json"),
        ]
    )
    res = json.loads((out / "ttb.json").read_text())
    assert [r["round"] for r in res["rounds"]] == [0, 2]
    assert [r["agents"] for r in res["controller"]] == [4]
    # the learner's rounds resume from the plain-BC fit: its first 60 steps are plain BC
    rs_plain, m_plain = jax.jit(trainer.pretrain)(rs, jax.random.PRNGKey(1))
    # two XLA programs agree up to float32 rounding (~1e-7); a different start or data set
    # would differ in the first digits
    np.testing.assert_allclose(la[:60], np.asarray(m_plain["bc_actor_loss"]), rtol=1e-5)
    assert any(
        float(jnp.max(jnp.abs(a - b))) > 0
        for a, b in zip(
            jax.tree.leaves(rs2.actor_params), jax.tree.leaves(rs_plain.actor_params), strict=True
        )
    )
    # the subset of tasks for the learner's rollouts covers every spec (3 and 4 agents)
    full = tasks.params_from_specs(cfg.env, cfg.bc.envs, repeat=8)
    sub = bc.spread_subset(full, 4)
    assert sorted(set(np.asarray(sub.n_agents).tolist())) == [3, 4]
    # the expert data set is the controller policy through the generic rollout
    env = tr.env
    key = jax.random.PRNGKey(2)
    a = bc.generate_expert_data(env, cfg.controller, key, sub, 0.99, 0.01)
    b = bc.generate_data(env, make_controller_policy(cfg.controller), key, sub, 0.99, 0.01)
    np.testing.assert_array_equal(np.asarray(a.pos), np.asarray(b.pos))
    # BC fits a residual actor on its own base, the controller; the label is the expert's action
    low = dataclasses.replace(cfg.controller, a_h=0.2, a_i=0.2)  # no action clipped to a_max
    obs, label, base, *_ = bc.sample_batch(env, low, a, key, 64)
    np.testing.assert_array_equal(base, label)  # the controller is the expert and the base
    net = dataclasses.replace(cfg.network, residual=True)
    obs2, label2, base2, *_ = bc.sample_batch(env, low, a, key, 64, None, net)
    np.testing.assert_array_equal(obs2.own, obs.own)
    np.testing.assert_array_equal(label2, label)
    np.testing.assert_allclose(np.asarray(base2), np.asarray(label), atol=1e-6)


@pytest.mark.slow
def test_library_init_from_checkpoint(tmp_path, jitted):
    """make_train(config with init_from).init(key) starts from the checkpoint's parameters."""
    rs = jax.tree.map(lambda x: x[None], jitted["init"](jax.random.PRNGKey(4)))  # one seed
    ckpt.save_checkpoint(str(tmp_path), rs, 0)
    cfg = load_config(None, TINY + [f"init_from={tmp_path}"])
    st = jax.jit(ppo.make_train(cfg).init)(jax.random.PRNGKey(9))
    for name in ("actor_params", "critic_params"):
        a = jax.tree.leaves(getattr(rs, name))
        b = jax.tree.leaves(getattr(st, name))
        assert all(np.array_equal(x[0], y) for x, y in zip(a, b, strict=True))
    bad = ppo.make_train(
        load_config(None, TINY + [f"init_from={tmp_path}", "network.lstm_hidden=4"])
    )
    with pytest.raises(ValueError, match="network config needs"):
        bad.init(jax.random.PRNGKey(0))


def test_planner_expert_is_built_only_when_bc_runs(monkeypatch):
    """Its minimum-Phi targets take seconds per pair on the host: make_train (used by resume
    and export, which never run BC) must not compute them; tracing pretrain does."""
    from jaxcover import planner

    def no_targets(*a, **kw):
        raise RuntimeError("targets computed")

    monkeypatch.setattr(planner, "make_target_table", no_targets)
    tr = ppo.make_train(load_config(None, TINY + ["bc.expert=planner"]))
    state = jax.eval_shape(tr.init_bc_free, jax.random.PRNGKey(0))
    with pytest.raises(RuntimeError, match="targets computed"):
        jax.eval_shape(tr.pretrain, state, jax.random.PRNGKey(1))


def test_init_from_refuses_settings_that_change_what_the_weights_compute(tmp_path, jitted, trainer):
    """Same shapes, another function: a policy trained with one input scale, range-sensor cap
    or residual base is refused under another, unless init_from_strict is false."""
    from jaxcover.config import to_dict

    key = jax.random.PRNGKey(4)
    p = tmp_path / "policy.msgpack"
    ckpt.save_policy(str(p), jitted["init"](key).actor_params, to_dict(trainer.config))
    one = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct((1, *x.shape), x.dtype), jax.eval_shape(jitted["init"], key)
    )
    ckpt.load_init_params(str(p), one, trainer.config)
    for change, key_name in (
        ("network.input_scale=0.5", "network.input_scale"),
        ("network.residual=true", "network.residual"),
        ("env.obs_ray_range=10.0", "env.obs_ray_range"),
    ):
        cfg = load_config(None, TINY + [change])
        with pytest.raises(ValueError, match=f"was trained with {re.escape(key_name)}="):
            ckpt.load_init_params(str(p), one, cfg)
        loose = load_config(None, TINY + [change, "init_from_strict=false"])
        ckpt.load_init_params(str(p), one, loose)
    # a policy file brings no critic: the new run's critic settings are its own
    for change in ("network.critic_time=true", "network.critic_head=16"):
        ckpt.load_init_params(str(p), one, load_config(None, TINY + [change]))
    # a residual actor's base controller counts too
    res = tmp_path / "residual.msgpack"
    ckpt.save_policy(
        str(res),
        jitted["init"](key).actor_params,
        to_dict(load_config(None, TINY + ["network.residual=true"])),
    )
    with pytest.raises(ValueError, match="controller.a_h"):
        ckpt.load_init_params(
            str(res), one, load_config(None, TINY + ["network.residual=true", "controller.a_h=1"])
        )


@pytest.mark.slow
def test_init_from_policy_file_with_actor_warmup(tmp_path, jitted, trainer):
    """A policy file warm-starts the actor (fresh critic); ppo.actor_warmup freezes the actor."""
    from jaxcover.config import to_dict

    rs = jitted["init"](jax.random.PRNGKey(4))
    p = tmp_path / "policy.msgpack"
    ckpt.save_policy(str(p), rs.actor_params, to_dict(trainer.config))
    tr = ppo.make_train(load_config(None, TINY + [f"init_from={p}", "ppo.actor_warmup=1"]))
    key = jax.random.PRNGKey(9)
    st = jax.jit(tr.init)(key)
    chex.assert_trees_all_equal(st.actor_params, rs.actor_params)
    fresh = jax.jit(tr.init_bc_free)(key)  # init's own fresh critic (train.py's keys)
    chex.assert_trees_all_equal(st.critic_params, fresh.critic_params)
    changed = lambda a, b: max(
        jax.tree.leaves(jax.tree.map(lambda x, y: float(jnp.max(jnp.abs(x - y))), a, b))
    )
    update = jax.jit(tr.update)
    st1, m1 = update(st)  # iteration 0 < warmup: the critic alone moves
    assert changed(st1.actor_params, st.actor_params) == 0
    chex.assert_trees_all_equal(st1.actor_opt, st.actor_opt)
    assert changed(st1.critic_params, st.critic_params) > 0
    # the frozen actor's loss is not computed at all (lax.cond skips its passes)
    assert np.isnan(float(m1["actor_loss"])) and np.isfinite(float(m1["critic_loss"]))
    st2, m2 = update(st1)  # then the actor follows
    assert changed(st2.actor_params, st1.actor_params) > 0
    assert np.isfinite(float(m2["actor_loss"])) and np.isfinite(float(m2["entropy"]))
    # train.py's form: vmapped over seeds with the iteration passed unbatched. The warm-up stays
    # a real branch (a batched predicate would turn it into a select that runs both), and the
    # two updates give the same parameters as above
    vrun = jax.vmap(tr.run, in_axes=(0, None, None))
    stacked = jax.tree.map(lambda x: x[None], st)
    jaxpr = str(jax.make_jaxpr(vrun, static_argnums=1)(stacked, 2, 0))
    assert " cond[" in jaxpr
    assert " cond[" not in str(
        jax.make_jaxpr(jax.vmap(tr.run, in_axes=(0, None)), static_argnums=1)(stacked, 2)
    )
    st_v, m_v = jax.jit(vrun, static_argnums=1)(stacked, 2, 0)
    chex.assert_trees_all_close(
        jax.tree.map(lambda x: x[0], st_v.actor_params), st2.actor_params, atol=1e-6
    )
    assert np.isnan(np.asarray(m_v["actor_loss"])[0, 0]) and np.isfinite(
        np.asarray(m_v["actor_loss"])[0, 1]
    )


def test_ppo_iteration_finite_and_changes_params(jitted):
    rs = jitted["init"](jax.random.PRNGKey(0))
    rs2, m = jitted["run"](rs, 1)
    for k, v in m.items():
        # NaN with no success, and with no agent inside the domain (no inside samples)
        if k not in ("convergence_time", "eval_convergence_time", "explained_variance_inside"):
            assert np.all(np.isfinite(np.asarray(v))), k
    chex.assert_trees_all_equal_shapes(rs.actor_params, rs2.actor_params)
    diff = jax.tree.map(
        lambda a, b: float(jnp.max(jnp.abs(a - b))), rs.actor_params, rs2.actor_params
    )
    assert max(jax.tree.leaves(diff)) > 0
    assert int(rs2.iteration) == 1
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(rs2.critic_params))


def test_gain_noise_draws_gains_per_episode_and_learns_them():
    """ppo.gain_noise: every episode draws its own log-gains around gain_rate * theta, the
    rollout's base uses them, and the episodic surrogate moves theta (logged as gain_*)."""
    gains = ["network.residual=true", "network.learn_gains=true", "ppo.gain_noise=0.3"]
    tr = ppo.make_train(
        load_config(None, TINY + gains + ["ppo.episodes_per_env=4", "env.max_steps=100"])
    )
    rs = jax.jit(tr.init_bc_free)(jax.random.PRNGKey(0))
    _, _, drawn = jax.jit(tr.collect)(rs.actor_params, rs.key)
    chex.assert_shape(drawn, (8, 1, 3))
    assert float(jnp.min(jnp.std(drawn[:, 0], axis=0))) > 0.1  # theta = 0: drawn ~ N(0, 0.3)
    rs2, m = jax.jit(tr.run, static_argnums=1)(rs, 2)
    theta0, theta2 = rs.actor_params["params"]["gains"], rs2.actor_params["params"]["gains"]
    assert float(jnp.max(jnp.abs(theta2 - theta0))) > 1e-4  # exactly 0 without a signal
    np.testing.assert_allclose(
        np.exp(tr.config.network.gain_rate * np.asarray(theta2)),
        [float(m[f"gain_{k}"][-1]) for k in "hic"],
        rtol=1e-5,
    )
    with pytest.raises(ConfigError, match="learn_gains"):
        load_config(None, ["ppo.gain_noise=0.3"])


# The tiny task on which PPO learns (test_ppo_learns_a_tiny_task; its actor_lr is the rate that
# test sets, the control there sets 0).
PPO_TINY_TASK = [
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


@pytest.mark.slow
def test_ppo_learns_a_tiny_task():
    """The whole loop (rollout, advantages, clipped update) improves the return it optimises.

    Three agents start inside the square, so every action changes the potential from the first
    step; the actor starts from random weights (no BC). The control is the same program with the
    actor's learning rate set to 0 (one compile: the rates live in the optimiser state).
    """
    cfg = load_config(None, PPO_TINY_TASK + ["ppo.advantage=gae"])
    trainer = ppo.make_train(cfg, inject_lr=True)
    run = jax.jit(trainer.run, static_argnums=1)
    s0 = jax.jit(trainer.init_bc_free)(jax.random.PRNGKey(0))
    returns = {}
    for lr in (3e-3, 0.0):
        _, m = run(ppo.set_learning_rates(s0, actor_lr=lr), 40)
        r = np.asarray(m["episode_return"])
        assert np.all(np.isfinite(r))
        returns[lr] = (r[:5].mean(), r[-5:].mean())
    (first, last), (_, control) = returns[3e-3], returns[0.0]
    assert last > first + 0.25 * abs(first), returns  # measured: -6279 -> -3229
    assert last > control + 0.25 * abs(control), returns  # measured control: -6372


@pytest.mark.slow
def test_vmap_over_two_seeds(trainer):
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    cfg = load_config(None, TINY + ["bc.steps=5", "ppo.iterations=1"])
    tr = ppo.make_train(cfg)
    rs, m = jax.jit(jax.vmap(tr.train))(keys)
    assert m["episode_return"].shape == (2, 1)
    a = jax.tree.leaves(rs.actor_params)
    assert all(x.shape[0] == 2 for x in a)
    assert any(float(jnp.max(jnp.abs(x[0] - x[1]))) > 0 for x in a)  # seeds differ


def test_determinism_same_seed(jitted):
    rs = jitted["init"](jax.random.PRNGKey(5))
    a, _ = jitted["run"](rs, 1)
    b, _ = jitted["run"](rs, 1)
    chex.assert_trees_all_equal(a.actor_params, b.actor_params)


def test_log_std_past_its_bound_comes_back(jitted, trainer):
    """A stored log-std outside [min_log_std, max_log_std] has a zero gradient (the forward
    pass clips it); the update projects it back, so it cannot stay stuck out there."""
    net = trainer.config.network
    rs = jitted["init"](jax.random.PRNGKey(5))
    p = rs.actor_params["params"]
    out = jnp.array([net.max_log_std + 1.0, net.min_log_std - 1.0])
    rs = rs.replace(actor_params={**rs.actor_params, "params": {**p, "log_std": out}})
    new, _ = jitted["run"](rs, 1)
    got = np.asarray(new.actor_params["params"]["log_std"])  # (unprojected: unchanged)
    assert np.all(got >= net.min_log_std - 1e-6) and np.all(got <= net.max_log_std + 1e-6), got


def test_run_keys_never_coincide():
    """Seeds and roles get distinct keys: no seed's root is a key another seed (or another
    role of the same seed) uses, and index 0 is the single-seed run's PRNGKey(seed)."""
    keys = ppo.seed_keys(3, 4)
    np.testing.assert_array_equal(np.asarray(keys[0]), np.asarray(jax.random.PRNGKey(3)))
    nodes = []
    for k in keys:
        roles = ppo.role_keys(k)
        nodes += [k, *roles]
        nodes += [*jax.random.split(roles.bc, 3), *jax.random.split(roles.run, 3)]
    rows = np.asarray(jnp.stack(nodes))
    assert len(np.unique(rows, axis=0)) == len(rows)


def test_resume_equals_uninterrupted(jitted, tmp_path, trainer):
    """Checkpoint + resume is exact: bit-identical to the uninterrupted run of the same length.

    Both runs go through the same compiled chunk, as train.py does (chunks of checkpoint_every
    iterations); a different chunking is a different XLA program, equal only up to rounding.
    """
    rs0 = jitted["init"](jax.random.PRNGKey(7))
    half, _ = jitted["run"](rs0, 1)
    straight, _ = jitted["run"](half, 1)
    ckpt.save_checkpoint(str(tmp_path), half, 1)
    it, restored = ckpt.latest_checkpoint(str(tmp_path), rs0)
    assert it == 1
    resumed, _ = jitted["run"](restored, 1)
    chex.assert_trees_all_equal(straight, resumed)


def test_broken_checkpoint_is_skipped(jitted, tmp_path):
    rs0 = jitted["init"](jax.random.PRNGKey(7))
    ckpt.save_checkpoint(str(tmp_path), rs0, 0)
    bad = tmp_path / "checkpoints" / "ckpt_000002.msgpack"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="unreadable checkpoint"):
        ckpt.load_checkpoint(str(bad), rs0)
    from flax import serialization

    not_a_state = tmp_path / "checkpoints" / "ckpt_000003.msgpack"  # valid msgpack: an int
    not_a_state.write_bytes(serialization.msgpack_serialize(5))
    with pytest.raises(ValueError, match="holds a int, not a state"):
        ckpt.load_checkpoint(str(not_a_state), rs0)
    it, _ = ckpt.latest_checkpoint(str(tmp_path), rs0)
    assert it == 0


def test_renamed_checkpoint_resumes_at_its_stored_iteration(jitted, tmp_path, capsys):
    """The resume point is the state's own iteration, not the file name's (train.py passes it
    to ``run`` as ``start``, which decides ppo.actor_warmup)."""
    rs0 = jitted["init"](jax.random.PRNGKey(7))
    ckpt.save_checkpoint(str(tmp_path), rs0, 5)  # a state at iteration 0 under the name 5
    it, restored = ckpt.latest_checkpoint(str(tmp_path), rs0)
    assert it == 0 == int(np.asarray(restored.iteration))
    assert "named iteration 5 but its state is at iteration 0" in capsys.readouterr().out


def test_policy_file_roundtrip(jitted, tmp_path, trainer):
    from jaxcover.config import to_dict

    rs = jitted["init"](jax.random.PRNGKey(0))
    p = tmp_path / "policy.msgpack"
    ckpt.save_policy(str(p), rs.actor_params, to_dict(trainer.config))
    params, cfg, _ = ckpt.load_policy(str(p))
    assert cfg == trainer.config
    chex.assert_trees_all_close(params, jax.device_get(rs.actor_params))
    (tmp_path / "junk.msgpack").write_bytes(b"\x00\x01")
    with pytest.raises(ValueError, match="policy file"):
        ckpt.load_policy(str(tmp_path / "junk.msgpack"))
    with pytest.raises(ValueError, match="cannot read policy"):
        ckpt.load_policy(str(tmp_path / "missing.msgpack"))


def test_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown config key 'ppo.iterationz'"):
        load_config(None, ["ppo.iterationz=3"])
    with pytest.raises(ConfigError, match="ppo.gamma"):
        load_config(None, ["ppo.gamma=2.0"])
    with pytest.raises(ConfigError, match="must be an integer"):
        load_config(None, ["ppo.iterations=abc"])
    with pytest.raises(ConfigError, match="max_agents"):
        load_config(None, ["env.max_agents=1"])
    with pytest.raises(ConfigError, match="ppo.actor_warmup"):
        load_config(None, ["ppo.actor_warmup=-1"])
    f = tmp_path / "c.yaml"
    f.write_text("ppo: [1, 2]\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(str(f))
    with pytest.raises(
        ConfigError, match=re.escape("ppo.envs: entry 'hexagon:12' has more agents")
    ):
        load_config(None, ["env.max_agents=9", "ppo.envs=[square:9, hexagon:12]"])
    with pytest.raises(ConfigError, match=re.escape("bc.envs: entry 'square:8' has more agents")):
        load_config(None, ["env.max_agents=6", "ppo.envs=[square:6]", "bc.envs=[square:8]"])
    unbounded = load_config(None, ["env.v_max=.inf", "env.a_max=.inf"])  # the released dynamics
    assert unbounded.env.v_max == unbounded.network.a_max == float("inf")
    # bc.envs is not built when BC is off
    load_config(None, ["env.max_agents=6", "ppo.envs=[square:6]", "bc.enabled=false"])
    with pytest.raises(ValueError, match="wrong agent count"):  # the library path, no config
        tasks.params_from_specs(EnvConfig(max_agents=4), ["square:9"])
    # malformed overrides and values name the key instead of failing somewhere inside
    for override, match in (
        ("ppo.envs.x=1", "'ppo.envs' is a value"),
        ("env=[1]", "'env' must be a mapping"),
        ("bc.envs=[]", "bc.envs must list at least one"),
        ("bc.envs=[square9]", "entry 'square9' must look like 'domain:agents'"),
        ("ppo.envs=[square:0]", "agents >= 1"),
        ("network.actor_hidden=[0]", "actor_hidden must list positive widths"),
        ("network.min_log_std=2", "min_log_std"),
        ("ppo.clip_eps=-1", "ppo.clip_eps must be > 0"),
        ("ppo.gae_lambda=3", "ppo.gae_lambda"),
        ("ppo.actor_lr=-1", "ppo.actor_lr"),
        ("log_every=0", "log_every"),
        ("seed=-1", "seed must be in 0..4294967295"),
        ("seed=4294967296", "seed must be in 0..4294967295"),
        # NaN passes every "x <= 0" check; infinity only as an absent bound on the dynamics
        ("ppo.actor_lr=.nan", "'ppo.actor_lr' must be a finite number"),
        ("ppo.clip_eps=nan", "'ppo.clip_eps' must be a finite number"),
        ("bc.actor_lr=.inf", "'bc.actor_lr' must be a finite number"),
        ("network.input_scale=nan", "'network.input_scale' must be a finite number"),
        ("env.obs_ray_range=.inf", "'env.obs_ray_range' must be a finite number"),
    ):
        with pytest.raises(ConfigError, match=re.escape(match)):
            load_config(os.path.join(ROOT, "configs", "smoke.yaml"), [override])


def test_shipped_configs_load():
    from jaxcover.config import to_dict

    names = sorted(f for f in os.listdir(os.path.join(ROOT, "configs")) if f.endswith(".yaml"))
    assert {"smoke.yaml", "fast.yaml", "paper.yaml", "planner.yaml"} <= set(names)
    for name in names:
        load_config(os.path.join(ROOT, "configs", name))
    # the shipped policies were trained with these configs as they stand
    pairs = (("shipped", "plan_obs"), ("residual", "planner"), ("fast_ppo", "fast_ppo"))
    pairs += (("mappo", "mappo"), ("mappo_bc", "mappo"))
    for policy, config in pairs:
        shipped = load_config(os.path.join(ROOT, "policies", f"{policy}_config.yaml"))
        assert to_dict(shipped) == to_dict(
            load_config(os.path.join(ROOT, "configs", f"{config}.yaml"))
        )


def test_shipped_configs_never_train_on_heldout_domains():
    """No polygon of the held-out sets is among any shipped config's BC or PPO domains."""
    from jaxcover import domains as D
    from jaxcover.tasks import expand_specs

    held = {d.vertices.tobytes(): d.name for d in D.load_domains("heldout,heldout_large")}
    assert len(held) == 108
    for name in sorted(os.listdir(os.path.join(ROOT, "configs"))):
        cfg = load_config(os.path.join(ROOT, "configs", name))
        for d, _ in expand_specs(tuple(cfg.bc.envs) + tuple(cfg.ppo.envs)):
            assert d.vertices.tobytes() not in held, (name, d.name, held[d.vertices.tobytes()])


def _load_script(relpath: str):
    """A script of the repository (train.py, bench/...) loaded as a module: they are not in
    the package."""
    import importlib.util

    name = os.path.splitext(os.path.basename(relpath))[0] + "_script"
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, relpath))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _train_main():
    return _load_script("train.py").main


def saved_iterations(run_dir) -> int:
    return yaml.safe_load((run_dir / "config.yaml").read_text())["ppo"]["iterations"]


@pytest.mark.slow
def test_train_cli_end_to_end(tmp_path, capsys):
    """train.py on the tiny setting: run dir, metrics, policy; resume, extend, warm start, errors.

    The first run is a real `python train.py` process; the follow-ups call the same main(argv)
    in this process (a process start costs seconds of imports, and the error paths exit early).
    """
    out = tmp_path / "run"
    argv = ["--config", os.path.join(ROOT, "configs", "smoke.yaml"), "--out", str(out), "--no-eval"]
    for s in TINY:
        argv += ["--set", s]
    cmd = [sys.executable, os.path.join(ROOT, "train.py"), *argv]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (out / "policy.msgpack").exists() and (out / "config.yaml").exists()
    lines = (out / "metrics.jsonl").read_text().strip().splitlines()
    rows = [json.loads(x) for x in lines]  # iteration 0: the BC start's mean-action evaluation
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    assert 0.0 <= rows[0]["eval_success_rate"] <= 1.0 and "episode_return" not in rows[0]
    for key in ("explained_variance", "explained_variance_inside", "approx_kl", "clip_frac"):
        assert key in rows[1] and key in rows[2]
    main = _train_main()

    def fails(args, match):
        with pytest.raises(SystemExit, match=match):
            main(args)

    fails(argv, "--resume")  # a second run refuses to clobber the first
    seconds = lambda: ckpt.load_policy(str(out))[2]["train_seconds"]
    first = seconds()
    assert first > 0 and json.loads((out / "train_seconds.json").read_text())["iteration"] == 2
    main(argv + ["--resume"])  # resuming a finished run is a no-op that succeeds
    assert seconds() >= first  # ... and keeps the run's training time (it was reset to ~0)
    (out / "train_seconds.json").unlink()  # a run directory from before the clock file
    main(argv + ["--resume"])
    assert seconds() >= first
    # extend the finished run by two iterations; other changes (or an annealed schedule) refused
    more = argv + ["--resume", "--set", "ppo.iterations=4"]
    capsys.readouterr()
    main(more)
    printed = capsys.readouterr().out
    assert "ppo.iterations 2 -> 4" in printed and "resumed from iteration 2" in printed
    its = [json.loads(x)["iteration"] for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert its == [0, 1, 2, 3, 4]
    # shortening past the newest checkpoint is refused, and nothing is written
    fails([*argv, "--resume", "--set", "ppo.iterations=3"], "at iteration 4, past ppo.iterations=3")
    assert saved_iterations(out) == 4
    fails(more + ["--set", "ppo.clip_eps=0.3"], "config differs")
    annealed = tmp_path / "annealed"  # a saved run whose schedule depends on ppo.iterations
    annealed.mkdir()
    saved = yaml.safe_load((out / "config.yaml").read_text())
    saved["ppo"].update(anneal_lr=True, iterations=2)
    (annealed / "config.yaml").write_text(yaml.safe_dump(saved))
    fails([*more, "--set", "ppo.anneal_lr=true", "--out", str(annealed)], "anneal_lr is on")
    # warm start from the finished run: BC skipped, iteration-0 parameters equal the source's
    warm = tmp_path / "warm"
    main([*argv, "--out", str(warm), "--set", f"init_from={out}", "--set", "ppo.iterations=1"])
    printed = capsys.readouterr().out
    assert "BC skipped" in printed and "behaviour cloning" not in printed
    src = ckpt.load_checkpoint_raw(str(out / "checkpoints" / "ckpt_000004.msgpack"))
    dst = ckpt.load_checkpoint_raw(str(warm / "checkpoints" / "ckpt_000000.msgpack"))
    for name in ("actor_params", "critic_params"):
        a, b = jax.tree.leaves(src[name]), jax.tree.leaves(dst[name])
        assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    # a network that does not fit the checkpoint is a clear error, and nothing is written
    bad_out = tmp_path / "bad"
    bad = [*argv, "--out", str(bad_out), "--set", "ppo.iterations=1", "--set"]
    fails([*bad, f"init_from={out}", "--set", "network.lstm_hidden=7"], "network config needs")
    # settings that change what the same weights compute, shapes unchanged: refused by default
    fails(
        [*bad, f"init_from={out}", "--set", "network.input_scale=0.5"],
        "was trained with network.input_scale=0.2, this run sets 0.5",
    )
    fails(
        [*bad, f"init_from={out}", "--set", "env.obs_ray_range=10.0"],
        "was trained with env.obs_ray_range=20.0, this run sets 10.0",
    )
    assert not (bad_out / "checkpoints").exists()
    assert not (bad_out / "checkpoints").exists()
    fails([*bad, "init_from=/nonexistent"], "no such checkpoint")
    # config errors that only building the tasks finds are one-line errors, not tracebacks
    fails([*bad, "ppo.minibatches=100000"], "config error: ppo.minibatches=100000 exceeds")
    fails([*bad, "ppo.envs=[nosuch:3]"], "error: unknown domain set 'nosuch'")
    fails([*bad, "bc.expert=planner", "--set", "bc.trajectories=1"], "config error: 1 trajectories")
    assert not bad_out.exists()
    # the final evaluation's settings and the run directory are checked before training
    with_eval = [x for x in bad if x != "--no-eval"]
    fails([*with_eval, "eval.domains=nosuch"], "config error: eval.domains: unknown domain set")
    fails([*with_eval, "eval.agents=[6, 12]"], "eval.agents: wrong agent count 12")
    fails([*bad, "eval.episodes=0"], "eval.episodes must be >= 1")
    assert not bad_out.exists()
    a_file = tmp_path / "a_file"
    a_file.write_text("keep")
    fails([*argv, "--out", str(a_file)], "is a file, not a run directory")
    assert a_file.read_text() == "keep"


@pytest.mark.slow
def test_train_cli_resume_never_starts_over(tmp_path, capsys, trainer):
    """--resume with checkpoints that do not fit this run (another --seeds count, or broken
    files) is an error that changes nothing; the CLI's starting state is the library's
    ``trainer.init`` for the same seed; log_every thins metrics.jsonl."""
    out = tmp_path / "run"
    argv = ["--config", os.path.join(ROOT, "configs", "smoke.yaml"), "--out", str(out), "--no-eval"]
    for s in TINY:
        argv += ["--set", s]
    main = _train_main()
    main([*argv, "--set", "ppo.iterations=3", "--set", "log_every=2"])
    its = [json.loads(x)["iteration"] for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert its == [0, 2, 3]  # the BC start, every second iteration, and the last
    # train.py's iteration-0 state (after BC) is trainer.init(PRNGKey(seed)): same keys
    cli0 = ckpt.load_checkpoint_raw(str(out / "checkpoints" / "ckpt_000000.msgpack"))
    lib0 = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    got = jax.tree.map(lambda x: np.asarray(x)[0], cli0["actor_params"])
    chex.assert_trees_all_close(got, jax.device_get(lib0.actor_params), atol=1e-5)

    # python -m jaxcover.export: a checkpoint's actor as a policy file
    from jaxcover.export import main as export_main

    exported = tmp_path / "exported.msgpack"
    export_main([str(out), "--iteration", "3", "--out", str(exported)])
    params, _, extra = ckpt.load_policy(str(exported))
    ckpt3 = ckpt.load_checkpoint_raw(str(out / "checkpoints" / "ckpt_000003.msgpack"))
    chex.assert_trees_all_equal(params, jax.tree.map(lambda x: x[0], ckpt3["actor_params"]))
    assert extra["iteration"] == 3
    with pytest.raises(SystemExit, match="seeds 0..0"):
        export_main([str(out), "--iteration", "3", "--out", str(exported), "--seed-index", "1"])
    with pytest.raises(SystemExit, match="is a directory"):
        export_main([str(out), "--iteration", "3", "--out", str(tmp_path)])
    assert not [f for f in os.listdir(tmp_path) if ".tmp-" in f]

    files = sorted((out / "checkpoints").iterdir())
    before = {f: f.read_bytes() for f in [*files, out / "metrics.jsonl", out / "policy.msgpack"]}
    resume = [*argv, "--set", "ppo.iterations=3", "--set", "log_every=2", "--resume"]
    capsys.readouterr()
    with pytest.raises(SystemExit, match="none of the 4 checkpoints"):
        main([*resume, "--seeds", "2"])  # a 1-seed run's checkpoints do not fit 2 seeds
    assert "this run needs (2," in capsys.readouterr().out  # the reason, per checkpoint
    for f in files:
        f.write_bytes(b"broken")
    before.update({f: b"broken" for f in files})
    with pytest.raises(SystemExit, match="nothing was changed"):
        main(resume)
    assert {f: f.read_bytes() for f in before} == before


def test_time_reward_counts_steps_above_threshold():
    """ppo.objective=time: the team return is minus the steps with Phi >= 0.15, split equally."""
    from jaxcover.losses import time_reward
    from jaxcover.metrics import success_and_time

    phi = jnp.array([3.0, 0.4, 0.2, 0.1, 0.16, 0.05, 0.01, 0.0])  # Phi_1..Phi_T, dips and returns
    mask = jnp.array([True, True, True, False])  # 3 real agents, one padded slot
    r = np.asarray(time_reward(phi, jnp.broadcast_to(mask, (8, 4))))
    assert np.all(r[:, 3] == 0) and np.allclose(r[:, :3], r[:, :1])  # padding gets nothing
    assert r.sum() == pytest.approx(-4.0)  # 3.0, 0.4, 0.2 and 0.16
    # Convergence time over Phi_0..Phi_T: Phi_0 and those four above, plus the dip to 0.1 that
    # did not last; without the dip the return would be minus the time in steps after t = 0.
    _, t = success_and_time(jnp.concatenate([jnp.array([9.0]), phi]), 0.1)
    assert float(t) == pytest.approx(0.1 * (1 + 4 + 1))
    with pytest.raises(ConfigError, match="ppo.objective"):
        load_config(None, ["ppo.objective=speed"])


def test_shape_reward_log_keeps_order_and_compresses():
    from jaxcover.losses import shape_reward

    r = jnp.array([-425.0, -10.0, -0.15, -0.01, 0.0])
    np.testing.assert_allclose(shape_reward(r, 0.5), 0.5 * r)
    s = np.asarray(shape_reward(r, 1.0, log_scale=0.02))
    assert s[-1] == 0.0 and np.all(np.diff(s) > 0)  # same ordering, zero stays zero
    np.testing.assert_allclose(s, -np.log1p(-np.asarray(r) / 0.02), rtol=1e-6)
    # five decades of |r| map to about one decade of |s|
    assert abs(s[0]) / abs(s[3]) < 25 and abs(r[0]) / abs(r[3]) > 4e4


def test_latest_checkpoint_is_the_newest_and_seeds_load_one_to_one(jitted, tmp_path):
    """--resume continues from the newest readable checkpoint; init_from a K-seed checkpoint
    gives seed k the source's seed k."""
    rs0 = jitted["init"](jax.random.PRNGKey(7))
    ckpt.save_checkpoint(str(tmp_path), rs0, 0)
    later = rs0.replace(iteration=jnp.asarray(3, jnp.asarray(rs0.iteration).dtype))
    ckpt.save_checkpoint(str(tmp_path), later, 3)
    it, _ = ckpt.latest_checkpoint(str(tmp_path), rs0)
    assert it == 3
    seeds = [jitted["init"](k) for k in jax.random.split(jax.random.PRNGKey(4), 2)]
    two = jax.tree.map(lambda *x: jnp.stack(x), *seeds)  # a 2-seed state
    src = tmp_path / "two"
    ckpt.save_checkpoint(str(src), two, 0)
    actor, critic = ckpt.load_init_params(str(src), two)
    for got, want in ((actor, two.actor_params), (critic, two.critic_params)):
        leaves = jax.tree.leaves(want)
        assert any(not np.array_equal(w[0], w[1]) for w in leaves)  # the seeds differ
        for g, w in zip(jax.tree.leaves(got), leaves, strict=True):
            np.testing.assert_array_equal(g, w)


def test_config_refuses_bools_for_numbers():
    for key in ("ppo.iterations", "ppo.gamma", "env.max_agents"):
        with pytest.raises(ConfigError, match=re.escape(key)):
            load_config(None, [f"{key}=true"])


def test_config_obs_direction_paper_is_dropped_other_values_refused(tmp_path):
    """s^i's unit vector is always d/|d|: a saved config's obs_direction: paper (env and
    controller sections, as policy files hold it) reads as the default; any other value is a
    one-line error naming the key."""
    f = tmp_path / "old.yaml"
    f.write_text("env:\n  obs_direction: paper\ncontroller:\n  obs_direction: paper\n")
    assert load_config(str(f)) == load_config(None)
    for key in ("env.obs_direction", "controller.obs_direction"):
        assert load_config(None, [f"{key}=paper"]) == load_config(None)
        msg = f"config key '{key}' sets a removed option to 'inward': only its default 'paper'"
        with pytest.raises(ConfigError, match=re.escape(msg)) as e:
            load_config(None, [f"{key}=inward"])
        assert "\n" not in str(e.value)
