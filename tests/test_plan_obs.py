"""An actor that reads its layout target (network.obs_plan): the features, the planned expert,
BC data with plans, and a tiny run trained, saved, loaded and evaluated."""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcover import bc, domains, layout, ppo
from jaxcover import checkpoint as ckpt
from jaxcover.config import load_config, to_dict
from jaxcover.controller import ControllerConfig, controller_action
from jaxcover.env import CoverageEnv, EnvConfig, make_params
from jaxcover.networks import Actor, NetworkConfig, init_networks, make_actor_policy
from jaxcover.planner import tracking_action

CFG = layout.LayoutConfig(restarts=4)
NET = NetworkConfig(lstm_hidden=8, lstm_embed=8, actor_hidden=(16,), obs_plan=True, use_ld=True)
TINY = [
    "env.max_agents=6",
    "env.max_steps=40",
    "network.obs_plan=true",
    "network.use_ld=true",
    "network.lstm_hidden=8",
    "network.lstm_embed=8",
    "network.actor_hidden=[16, 16]",
    "bc.trajectories=8",
    "bc.envs=[square:4, pentagon:6]",
    "bc.steps=60",
    "bc.actor_lr=0.003",
    "bc.batch_size=32",
    "bc.critic=true",  # the critic reads s^i without the plan features
    "bc.dagger_rounds=1",
    "bc.dagger_trajectories=4",
    "bc.dagger_steps=20",
    "ppo.iterations=0",
    "ppo.envs=[square:4]",
    "layout.restarts=4",  # the layout section: the expert's, the learner's and eval's plans
]


def _obs(n=6, max_agents=6, seed=0):
    env = CoverageEnv(EnvConfig(max_agents=max_agents))
    params = make_params(env.config, domains.pentagon().polygon(), n)
    state, obs = env.reset(jax.random.PRNGKey(seed), params)
    return env, params, state, obs


@pytest.mark.slow
def test_plan_features_are_the_offsets_to_the_targets_and_zero_for_padding():
    env, params, state, obs = _obs(n=4)
    plan = layout.make_plan(state.pos, state.agent_mask, params, CFG)
    f = np.asarray(layout.plan_features(obs, plan))
    chex.assert_shape(f, (6, 2))
    want = np.asarray(plan.targets - state.pos)
    np.testing.assert_allclose(f[:4], want[:4], atol=1e-6)
    assert np.all(f[4:] == 0) and np.abs(f[:4]).max() > 1.0  # the start line is outside


@pytest.mark.slow
def test_observe_mode_feeds_the_offsets_to_the_actor():
    """PlannedPolicy('observe') is the actor applied to s^i with the offsets appended; an
    obs_plan actor called without them is refused, naming the wrapper."""
    env, params, state, obs = _obs()
    pa, _ = init_networks(NET, jax.random.PRNGKey(1), 6, obs.own.shape[-1])
    actor = make_actor_policy(NET, pa)
    pol = layout.plan_observing(actor, CFG)
    plan = pol.init_plan(state, params)
    got = pol(None, obs, params, plan)
    own = jnp.concatenate([obs.own, layout.plan_features(obs, plan)], -1)
    mean, _ = Actor(NET).apply(pa, own, obs.others, obs.others_mask, params.l_d, None)
    np.testing.assert_allclose(np.asarray(got), np.asarray(mean), atol=1e-6)
    # the offsets matter: another plan changes the action
    moved = plan.replace(targets=plan.targets + 1.0)
    assert np.abs(np.asarray(pol(None, obs, params, moved) - got)).max() > 1e-4
    with pytest.raises(ValueError, match="plan_observing"):
        actor(None, obs, params)
    with pytest.raises(ValueError, match="'observe' an actor"):
        layout.PlannedPolicy("observe", CFG)


@pytest.mark.slow
def test_switch_demonstrator_tracks_a_usable_plan_and_defers_elsewhere():
    env, params, state, obs = _obs()
    plan = layout.make_plan(state.pos, state.agent_mask, params, CFG)
    assert bool(plan.usable)
    inner = lambda o, p: controller_action(o, p, ControllerConfig())  # noqa: E731
    switch = layout.PlannedPolicy("switch", CFG, policy=lambda k, o, p: inner(o, p))
    expert = lambda o, p, plan: switch(None, o, p, plan)  # noqa: E731
    e = plan.targets - state.pos
    track, _ = tracking_action(
        e, state.vel, params.v_max, params.a_max, CFG.gain, CFG.alpha, CFG.settle
    )
    np.testing.assert_allclose(np.asarray(expert(obs, params, plan)), np.asarray(track), atol=1e-6)
    bad = plan.replace(usable=jnp.asarray(False))
    np.testing.assert_allclose(
        np.asarray(expert(obs, params, bad)), np.asarray(inner(obs, params)), atol=1e-6
    )


@pytest.mark.slow
def test_generate_data_keeps_each_trajectorys_plan_and_sample_batch_reads_it():
    """With a planned demonstrator every trajectory carries the plan of its own start state
    (chunked planning = per-episode make_plan); sample_batch then labels with the planned
    expert and hands the actor s^i plus the offsets to the plan's targets."""
    env = CoverageEnv(EnvConfig(max_agents=6, max_steps=30))
    sq, pent = domains.square().polygon(), domains.pentagon().polygon()
    task = jax.tree.map(
        lambda *x: jnp.stack(x),
        *[make_params(env.config, p, n) for p, n in ((sq, 4), (pent, 6), (sq, 5))],
    )
    inner = lambda o, p: controller_action(o, p, ControllerConfig())  # noqa: E731
    demo = layout.PlannedPolicy("switch", CFG, policy=lambda k, o, p: inner(o, p))
    expert = lambda o, p, plan: demo(None, o, p, plan)  # noqa: E731
    data = jax.jit(lambda k: bc.generate_data(env, demo, k, task, 0.99, 1.0, plan_chunk=2))(
        jax.random.PRNGKey(2)
    )
    want = jax.vmap(lambda s, p: layout.make_plan(s.pos, s.agent_mask, p, CFG))(
        jax.vmap(lambda k, p: env.reset(jax.random.split(k)[0], p)[0])(
            jax.random.split(jax.random.PRNGKey(2), 3), task
        ),
        task,
    )
    np.testing.assert_allclose(np.asarray(data.plan.targets), np.asarray(want.targets), atol=1e-4)
    np.testing.assert_array_equal(np.asarray(data.plan.usable), np.asarray(want.usable))
    # the demo tracked its plan: in 2.9 s every agent came >= 3 m nearer its target (at most
    # 1 + 2 x 1.9 = 4.8 m from rest under a_max = v_max = 2)
    start = np.linalg.norm(np.asarray(data.pos[:, 0] - data.plan.targets), axis=-1)
    end = np.linalg.norm(np.asarray(data.pos[:, -1] - data.plan.targets), axis=-1)
    real = np.asarray(jax.vmap(env.agent_mask)(task))
    assert np.all((start - end)[real] > 3.0), (start - end)[real]

    obs, label, _, _, _, _ = bc.sample_batch(
        env, ControllerConfig(), data, jax.random.PRNGKey(3), 16, expert
    )
    chex.assert_shape(obs.own, (16, 6, 8 + 2))  # A = 6 agent slots, s^i and the offsets
    plain = obs.replace(own=obs.own[..., :8])
    offsets = obs.own[..., 8:]
    # recover each sample's plan from its offsets: targets = p + offset on the real agents
    targets = plain.own[..., 0:2] + offsets
    mask = np.asarray(obs.agent_mask)
    match = np.abs(np.asarray(targets)[:, None] - np.asarray(data.plan.targets)[None]).max(
        axis=(-1, -2), where=mask[:, None, :, None], initial=0.0
    )
    assert np.all(match.min(axis=1) < 1e-4)  # each sample's offsets point at one trajectory's plan
    rows = match.argmin(axis=1)
    plans = jax.tree.map(lambda x: x[rows], data.plan)
    want_label = jax.vmap(expert)(plain, jax.tree.map(lambda x: x[rows], data.task), plans)
    np.testing.assert_allclose(np.asarray(label), np.asarray(want_label), atol=1e-5)


@pytest.mark.slow
def test_obs_plan_pretraining_needs_the_layout_section():
    """bc.pretrain plans with the layout section it is given, never a default of its own."""
    env, params, _, _ = _obs()
    task = jax.tree.map(lambda x: x[None], params)
    pa, pc = init_networks(NET, jax.random.PRNGKey(0), 6)
    bc_cfg = load_config(None, TINY).bc
    with pytest.raises(ValueError, match="layout_cfg"):
        bc.pretrain(env, ControllerConfig(), NET, bc_cfg, task, jax.random.PRNGKey(1), pa, pc,
                    0.99, 0.01)  # fmt: skip


@pytest.mark.slow  # ~70 s: compiles the layout planner inside PPO's rollout and update
def test_ppo_rollouts_plan_each_environment_and_update_an_obs_plan_actor():
    """PPO's rollouts give an obs_plan actor its offset to its target in the layout planned
    from the environment's start state, as eval.py does; the critic reads s^i without it, and
    an update changes the actor."""
    cfg = load_config(None, TINY + ["ppo.envs=[square:4]", "ppo.episodes_per_env=2"])
    trainer = ppo.make_train(cfg)
    rs = jax.jit(trainer.init_bc_free)(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(3)
    (own, *_), _ = jax.jit(trainer.collect)(rs.actor_params, key)
    starts = jax.vmap(trainer.env.reset)(
        jax.random.split(jax.random.split(key)[0], 2), trainer.task
    )[0]
    for e in range(2):
        p = jax.tree.map(lambda x, e=e: x[e], trainer.task)
        plan = layout.make_plan(starts.pos[e], starts.agent_mask[e], p, cfg.layout)
        m = np.asarray(starts.agent_mask[e])
        want = np.asarray(plan.targets - starts.pos[e])[m]
        np.testing.assert_allclose(np.asarray(own[0, e, :, -2:])[m], want, atol=1e-5)
        assert np.all(np.asarray(own[0, e, :, -2:])[~m] == 0)
    rs2, metrics = jax.jit(trainer.update)(rs)
    assert np.isfinite(float(metrics["explained_variance"]))
    moved = jax.tree.map(
        lambda a, b: float(jnp.max(jnp.abs(a - b))), rs.actor_params, rs2.actor_params
    )
    assert max(jax.tree.leaves(moved)) > 0


@pytest.fixture(scope="module")
def tiny_run():
    cfg = load_config(None, TINY)
    trainer = ppo.make_train(cfg)
    rs = jax.jit(trainer.init_bc_free)(jax.random.PRNGKey(0))
    rs, metrics = jax.jit(trainer.pretrain)(rs, jax.random.PRNGKey(1))
    return cfg, rs, metrics


@pytest.mark.slow
def test_tiny_obs_plan_run_learns_saves_loads_and_evaluates(tiny_run, tmp_path, capsys):
    """BC on the planned expert lowers the loss; the policy file records the layout section and
    rebuilds an obs_plan actor that eval loads as a policy planned with it ('observe') and
    evaluates; --layout is refused. (A whole run, marked slow; the default run's end-to-end
    test is test_training.py's test_train_then_evaluate_end_to_end.)"""
    from jaxcover import evalcli, methods

    cfg, rs, m = tiny_run
    la = np.asarray(m["bc_actor_loss"])
    assert np.all(np.isfinite(la)) and la.size == 60 + 20
    assert la[50:60].mean() < 0.7 * la[:10].mean()  # the first fit (then a DAgger round's)
    path = str(tmp_path / "policy.msgpack")
    ckpt.save_policy(path, rs.actor_params, to_dict(cfg))
    pol, got = methods.load_policy_for_eval(path)
    assert isinstance(pol, layout.PlannedPolicy) and pol.mode == "observe"
    assert got.network.obs_plan
    assert got.layout == cfg.layout == pol.cfg and pol.cfg.restarts == 4
    with pytest.raises(ValueError, match="layout_cfg"):
        layout.actor_policy(got.network, rs.actor_params)
    env = CoverageEnv(dataclasses.replace(cfg.env, max_steps=40))
    params = make_params(env.config, domains.square().polygon(), 4)
    from jaxcover.rollout import rollout

    tr = jax.jit(lambda k: rollout(env, pol, k, params))(jax.random.PRNGKey(4))
    assert np.all(np.isfinite(np.asarray(tr.phi)))
    with pytest.raises(SystemExit, match="plans its own layout"):
        evalcli.main(["--policy", path, "--layout", "switch", "--episodes", "2", "--agents", "4"])


@pytest.mark.slow
def test_plan_anchor_gives_zero_action_at_rest_on_the_target():
    """network.plan_anchor: an agent at rest on its target gets exactly no action, whatever the
    weights and the others; moving, or off its target, it gets the MLP's difference."""
    from jaxcover.env import OWN_FEATURES

    net = dataclasses.replace(NET, plan_anchor=True)
    env, params, state, obs = _obs()
    pa, _ = init_networks(net, jax.random.PRNGKey(3), 6, obs.own.shape[-1])
    # weights far from the near-zero output init, so that the anchor has a bias to remove
    pa = jax.tree.map(lambda x: x + 0.3 * jax.random.normal(jax.random.PRNGKey(4), x.shape), pa)
    pol = layout.plan_observing(make_actor_policy(net, pa), CFG)
    plan = pol.init_plan(state, params)
    at_target = plan.replace(targets=state.pos)  # every agent on its target, at rest (reset)
    chex.assert_trees_all_equal(state.vel, jnp.zeros_like(state.vel))
    np.testing.assert_array_equal(np.asarray(pol(None, obs, params, at_target)), 0.0)
    assert np.abs(np.asarray(pol(None, obs, params, plan))[:6]).min() > 1e-3
    plain = layout.plan_observing(make_actor_policy(NET, pa), CFG)
    assert np.abs(np.asarray(plain(None, obs, params, at_target))[:6]).max() > 1e-2
    assert obs.own.shape[-1] == OWN_FEATURES
    for bad in ({"obs_plan": False}, {"residual": True}):
        with pytest.raises(ValueError, match="plan_anchor needs obs_plan"):
            NetworkConfig(plan_anchor=True, **{"obs_plan": True, **bad})
