"""The planner expert: assignment, tracking law, end-to-end coverage, BC from it."""

import functools
import itertools
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcover import domains as D
from jaxcover import planner, subcover, tasks
from jaxcover.config import ConfigError, load_config
from jaxcover.controller import ControllerConfig, controller_action
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.evaluation import make_episode_fn, run_episodes

assign = jax.jit(planner.assignment, static_argnums=3)


def _cost(pos, tgt, perm, n):
    return float(np.sum(np.sum((pos[:n] - tgt[perm[:n]]) ** 2, axis=-1) ** 2))


def test_assignment_recovers_a_shuffle_and_keeps_padding():
    rng = np.random.default_rng(0)
    a, n = 9, 7
    pos = rng.uniform(-5, 5, (a, 2)).astype(np.float32)
    mask = np.arange(a) < n
    shuffle = rng.permutation(n)
    tgt = np.concatenate([pos[:n][shuffle], np.zeros((a - n, 2), np.float32)])
    perm = np.asarray(assign(pos, tgt, mask, 3))
    np.testing.assert_array_equal(tgt[perm[:n]], pos[:n])  # every agent on its own position
    assert sorted(perm[n:].tolist()) == list(range(n, a))  # padded agents on padded slots


@pytest.mark.parametrize("seed", range(4))
def test_assignment_is_a_local_optimum_near_the_best(seed):
    """No pairwise swap improves the result; its cost is close to the brute-force optimum."""
    rng = np.random.default_rng(seed)
    a, n = 6, 6
    pos = rng.uniform(-5, 5, (a, 2)).astype(np.float32)
    tgt = rng.uniform(-5, 5, (a, 2)).astype(np.float32)
    perm = np.asarray(assign(pos, tgt, np.ones(a, bool), 3))
    assert sorted(perm.tolist()) == list(range(a))
    c = _cost(pos, tgt, perm, n)
    for i, k in itertools.combinations(range(n), 2):
        q = perm.copy()
        q[i], q[k] = q[k], q[i]
        assert _cost(pos, tgt, q, n) >= c * (1 - 1e-5)
    best = min(_cost(pos, tgt, np.array(p), n) for p in itertools.permutations(range(n)))
    assert c <= 1.5 * best


@functools.cache
def _square_setup(n):
    """The planner's table for the square, once for the module, from a smaller minimum-Phi
    search than the default (16 starts of 400 steps reach the 3x3 grid: test_subcover)."""
    env = CoverageEnv(EnvConfig(max_agents=9))
    search = functools.partial(subcover.min_potential, starts=16, steps=400)
    with mock.patch.object(subcover, "min_potential", search):
        table = planner.make_target_table([(D.square(), n)], 9)
    return env, table


@pytest.mark.slow
def test_planner_action_tracks_then_hands_over_to_the_controller():
    env, table = _square_setup(9)
    params = tasks.params_for(env.config, [(D.square(), 9)])
    params = jax.tree.map(lambda x: x[0], params)
    cfg, ctrl = planner.PlannerConfig(), ControllerConfig()
    t = table.targets[0, 9]
    # at the targets, at rest: the controller's action (zero at its equilibrium, the 3x3 grid)
    obs = env.reset_to(t, params)[1]
    a = planner.planner_action(obs, params, table, cfg, ctrl)
    np.testing.assert_allclose(a, controller_action(obs, params, ctrl), atol=1e-6)
    # far below the domain, at rest: full acceleration towards the assigned targets
    start = t - jnp.array([0.0, 12.0])
    obs = env.reset_to(start, params)[1]
    a = np.asarray(planner.planner_action(obs, params, table, cfg, ctrl))
    np.testing.assert_allclose(np.linalg.norm(a, axis=-1), float(params.a_max), rtol=1e-4)
    assert np.all(a[:, 1] > 0.9 * np.linalg.norm(a, axis=-1))  # upwards, to targets above
    # within planner.blend of the targets: the tracking law blended into the controller
    near = t + 0.05
    obs = env.reset_to(near, params)[1]
    a = np.asarray(planner.planner_action(obs, params, table, cfg, ctrl))
    track, dist = planner.tracking_action(
        t - near, jnp.zeros_like(t), params.v_max, params.a_max, cfg.gain, cfg.alpha
    )
    w = np.clip(np.asarray(dist) / cfg.blend, 0.0, 1.0)
    want = w * np.asarray(track) + (1 - w) * np.asarray(controller_action(obs, params, ctrl))
    assert 0 < w.min() and w.max() < 1
    np.testing.assert_allclose(a, want, atol=1e-5)


@pytest.mark.slow
def test_table_tells_domains_apart_and_falls_back_to_the_controller():
    """Every built-in domain has its own signature, whatever the vertex padding; a pair
    without targets (unseen domain, agent count not in the table) gets the controller."""
    doms = D.train_domains() + D.heldout_domains()
    sigs = np.stack([np.asarray(planner.polygon_signature(d.polygon())) for d in doms])
    padded = np.stack([np.asarray(planner.polygon_signature(d.polygon(40))) for d in doms])
    np.testing.assert_allclose(sigs, padded, atol=1e-6)
    dist = np.abs(sigs[:, None] - sigs[None]).sum(-1) + np.eye(len(doms)) * 1e9
    assert dist.min() > 100 * planner.SIGNATURE_TOL
    with pytest.raises(ValueError, match="same signature"):
        sq2 = D.Domain("square_copy", D.square().vertices)
        planner.make_target_table([(D.square(), 4), (sq2, 4)], 9)
    with pytest.raises(ValueError, match="two different polygons are named 'square'"):
        big = D.Domain("square", 1.2 * D.square().vertices)  # e.g. from a user's file
        planner.make_target_table([(D.square(), 4), (big, 8)], 9)
    env, table = _square_setup(9)
    cfg, ctrl = planner.PlannerConfig(), ControllerConfig()
    for dom, n in [(D.square(), 8), (D.pentagon(), 9)]:
        params = jax.tree.map(lambda x: x[0], tasks.params_for(env.config, [(dom, n)]))
        mask = jnp.arange(9) < n
        start = jnp.stack([jnp.linspace(-4.0, 4.0, 9), jnp.full(9, -8.0)], -1)
        obs = env.reset_to(start, params)[1]
        np.testing.assert_allclose(
            planner.planner_action(obs, params, table, cfg, ctrl),
            jnp.where(mask[:, None], controller_action(obs, params, ctrl), 0.0),
            atol=1e-6,
        )


@pytest.mark.slow
def test_planner_covers_the_square_where_the_controller_stalls():
    """square/8: the controller reaches a subcover in about a quarter of the episodes
    (docs/results.md); the planner in every one of these (and heptagon/8's), and faster. Its fast
    episodes beat the issue's rest-to-rest reference time, never the strict lower bound."""
    env = CoverageEnv(EnvConfig(max_agents=9))
    table = planner.make_target_table([(D.square(), 8), (D.heptagon(), 8), (D.pentagon(), 6)], 9)
    pol = planner.make_planner_policy(table, planner.PlannerConfig(), ControllerConfig())
    doms = [D.square(), D.heptagon()]
    res = run_episodes(env, make_episode_fn(env, pol), jax.random.PRNGKey(0), doms, 8, 16)
    assert res.success.all(), res.final_phi
    assert np.all(res.time < 20.0)
    assert np.all(res.strict_lower_bound > 0) and np.all(res.time >= res.strict_lower_bound)
    assert np.all(res.strict_lower_bound <= res.lower_bound)
    # success needs neither rest nor the l_d/2-shrunk domain: rest-to-rest is not a bound
    assert np.any(res.time < res.lower_bound), res.time / res.lower_bound


@pytest.mark.slow
def test_bc_from_the_planner():
    from test_training import TINY

    from jaxcover import ppo

    with pytest.raises(ConfigError, match="planner"):
        load_config(None, ["planner.alpha=0"])
    with pytest.raises(ConfigError, match="bc.expert"):
        load_config(None, ["bc.expert=oracle"])
    cfg = load_config(None, TINY + ["bc.expert=planner", "network.residual=true"])
    tr = ppo.make_train(cfg)
    rs = jax.jit(tr.init_bc_free)(jax.random.PRNGKey(0))
    _, m = jax.jit(tr.pretrain)(rs, jax.random.PRNGKey(1))
    la = np.asarray(m["bc_actor_loss"])
    assert np.all(np.isfinite(la)) and la[-10:].mean() < 0.7 * la[:10].mean()


def test_assignment_rank_matching_in_x():
    """Without swap sweeps, the k-th agent from the left gets the k-th target from the left."""
    pos = jnp.array([[3.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    targets = jnp.array([[10.0, 0.0], [30.0, 0.0], [20.0, 0.0]])
    perm = planner.assignment(pos, targets, jnp.ones(3, bool), sweeps=0)
    np.testing.assert_array_equal(perm, [1, 0, 2])
