"""Sensor and actuation noise (jaxcover.robustness): exact when off, consistent when on."""

import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcover import domains, tasks
from jaxcover import robustness as R
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.evalcli import main
from jaxcover.rollout import rollout

ENV = CoverageEnv(EnvConfig(max_agents=7, max_steps=60))


def _task(n=5, episodes=3):
    doms = [domains.square(), domains.pentagon()]
    return tasks.params_for(ENV.config, [(doms[i % 2], n) for i in range(episodes)])


def _phi(policy, params, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), jax.tree.leaves(params)[0].shape[0])
    return jax.jit(jax.vmap(lambda k, p: rollout(ENV, policy, k, p).phi))(keys, params)


@pytest.mark.slow
def test_zero_noise_is_the_unwrapped_policy_and_noise_changes_the_closed_loop():
    ctrl = make_controller_policy()
    params = _task()
    # with zero noise the wrapper acts as the policy does, on every state of the exact episode
    # (the observation is recomputed in another compiled expression: equal to float32 rounding;
    # a closed loop of 60 steps would amplify that rounding, so the actions are compared)
    keys = jax.random.split(jax.random.PRNGKey(0), jax.tree.leaves(params)[0].shape[0])
    tr = jax.jit(jax.vmap(lambda k, p: rollout(ENV, ctrl, k, p, record_positions=True)))(
        keys, params
    )
    exact, states = tr.phi, tr.pos  # states: (B, T + 1, A, 2), at rest at t = 0
    wrapped, plain = jax.jit(R.with_noise(ENV, ctrl)), jax.jit(ctrl)
    observe_at = jax.jit(
        lambda k, par, pos: ENV.observe(ENV.reset(k, par)[0].replace(pos=pos), par)
    )
    for b in range(states.shape[0]):
        par = jax.tree.map(lambda x, b=b: x[b], params)
        for t in (0, 10, 30, 60):
            k = jax.random.PRNGKey(t)
            obs = observe_at(k, par, states[b, t])
            chex.assert_trees_all_close(wrapped(k, obs, par), plain(k, obs, par), atol=1e-5)
    for noise in (dict(pos=0.1), dict(vel=0.1), dict(act=0.5)):
        got = _phi(R.with_noise(ENV, ctrl, **noise), params)
        assert np.all(np.isfinite(got)) and not np.allclose(got, exact), noise
        np.testing.assert_array_equal(got[:, 0], exact[:, 0])  # Phi is of the true state


def test_the_observation_is_recomputed_from_the_same_measured_positions():
    """Every feature comes from one noisy draw of the positions: the others' relative
    positions are differences of the measured own positions, and the boundary features are
    those of the measured positions; padded agents stay zero."""
    params = jax.tree.map(lambda x: x[1], _task(n=5))
    state, obs = ENV.reset(jax.random.PRNGKey(3), params)
    got = R.measured_observation(ENV, obs, params, jax.random.PRNGKey(4), 0.3, 0.2)
    mask = np.asarray(obs.agent_mask)
    p, v = np.asarray(got.own[:, 0:2]), np.asarray(got.own[:, 2:4])
    err = (p - np.asarray(state.pos))[mask]
    assert 0 < np.abs(err).max() < 5 * 0.3 and np.abs(v[mask]).max() > 0  # at rest: v is noise
    np.testing.assert_array_equal(np.asarray(got.own)[~mask], 0.0)
    for i in np.flatnonzero(mask):
        want = sorted((p[i] - p[j] for j in np.flatnonzero(mask) if j != i), key=np.linalg.norm)
        others = np.asarray(got.others[i])[np.asarray(got.others_mask[i])]
        np.testing.assert_allclose(sorted(others, key=np.linalg.norm), want, atol=1e-5)
    exact = ENV.observe(state.replace(pos=jnp.asarray(np.where(mask[:, None], p, 0.0))), params)
    chex.assert_trees_all_close(got.own[:, 4:], exact.own[:, 4:], atol=1e-6)  # d, |d|, I(p)


def test_actuation_noise_has_its_std_and_skips_padded_agents():
    params = jax.tree.map(lambda x: x[0], _task(n=5))
    _, obs = ENV.reset(jax.random.PRNGKey(0), params)
    still = lambda key, obs, params: jnp.zeros_like(obs.own[:, 0:2])
    pol = R.with_noise(ENV, still, act=0.7)
    keys = jax.random.split(jax.random.PRNGKey(1), 400)
    a = np.asarray(jax.jit(jax.vmap(lambda k: pol(k, obs, params)))(keys))
    mask = np.asarray(obs.agent_mask)
    assert np.all(a[:, ~mask] == 0.0)
    assert np.std(a[:, mask]) == pytest.approx(0.7, rel=0.05)
    assert abs(np.mean(a[:, mask])) < 0.05


@pytest.mark.slow
def test_traced_stds_give_the_float_stds_episodes():
    """The bench's premise: one program vmapped over the stds runs each level's episodes."""
    ctrl = make_controller_policy()
    params = _task(episodes=2)
    key = jax.random.PRNGKey(2)
    levels = jnp.asarray([[0.0, 0.0, 0.0], [0.05, 0.1, 0.3]])

    def one(std, k, p):
        return rollout(ENV, R.with_noise(ENV, ctrl, std[0], std[1], std[2]), k, p).phi

    keys = jax.random.split(key, 2)
    swept = jax.jit(jax.vmap(jax.vmap(one, (None, 0, 0)), (0, None, None)))(levels, keys, params)
    # Two programs (traced and constant stds) round differently, and a noisy closed loop
    # carries that over the steps: equal to float32 rounding, relative (2.6e-6 at Phi = 4.9
    # after 60 steps was seen), while a std applied to the wrong quantity changes Phi by
    # percents (a mutant that swaps the position and velocity stds fails here).
    for lv, got in zip(levels.tolist(), swept, strict=True):
        want = _phi(R.with_noise(ENV, ctrl, *lv), params, 2)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_parse_noise_and_its_errors():
    assert R.parse_noise("") == R.NoiseConfig() and not R.parse_noise("pos=0")
    assert R.parse_noise(" pos=0.1, act=2 ") == R.NoiseConfig(pos=0.1, act=2.0)
    for spec, msg in (
        ("pos", "noise setting pos needs a float value"),
        ("jitter=1", "unknown noise setting 'jitter'"),
        ("pos=a", "pos needs a float value"),
        ("pos=1,pos=2", "pos given twice"),
        ("act=-1", "finite std >= 0"),
        ("vel=inf", "finite std >= 0"),
    ):
        with pytest.raises(ValueError, match=msg):
            R.parse_noise(spec)


@pytest.mark.slow
def test_eval_cli_noise(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["--policy", "controller", "--episodes", "4", "--agents", "6", "--domains", "pentagon"]
    main(args + ["--no-figures", "--noise", "pos=0.05,act=0.2", "--out", str(out)])
    data = json.loads((out / "results.json").read_text())
    assert data["noise"] == {"pos": 0.05, "vel": 0.0, "act": 0.2}
    table = (out / "table.md").read_text()
    assert table.startswith("Every method under sensor noise 0.05 m (positions)")
    assert "| 6 | controller | 4 |" in table
    with pytest.raises(SystemExit, match="--noise: noise setting pos needs a float value"):
        main(args + ["--no-figures", "--out", str(tmp_path / "bad"), "--noise", "pos=x"])
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_a_planned_policy_under_noise_plans_exactly_and_acts_on_measured_states():
    """--layout --noise: the evaluation's split path (plans first, then the tracking law and
    the fallback run separately) gives the episodes of the whole noisy policy rolled out in
    one program; with zero noise those of the exact hybrid."""
    from jaxcover import evaluation as EV
    from jaxcover import layout

    cfg = layout.LayoutConfig(grid=16, lloyd_iters=8, descent_steps=40, restarts=2)
    hybrid = layout.PlannedPolicy("switch", cfg, policy=make_controller_policy())
    params, key = _task(n=5, episodes=4), jax.random.PRNGKey(7)
    exact, _, stats = EV.make_episode_fn(ENV, hybrid)(key, params)
    assert 0 < np.mean(stats["plan_usable"])  # some episodes track a plan
    zero, _, zstats = EV.make_episode_fn(ENV, R.with_noise(ENV, hybrid))(key, params)
    np.testing.assert_allclose(zero, exact, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(zstats["plan_usable"], stats["plan_usable"])
    noisy = R.with_noise(ENV, hybrid, pos=0.05, act=0.3)
    split, _, nstats = EV.make_episode_fn(ENV, noisy)(key, params)
    np.testing.assert_array_equal(nstats["plan_usable"], stats["plan_usable"])  # exact start
    keys = jax.random.split(key, 4)
    whole = jax.jit(jax.vmap(lambda k, p: rollout(ENV, noisy, k, p).phi))(keys, params)
    np.testing.assert_allclose(split, whole, rtol=1e-3, atol=1e-3)
    assert not np.allclose(split, exact, atol=1e-3)


@pytest.mark.slow
def test_sensor_noises_are_independent_and_actuation_noise_comes_before_the_clip():
    env = CoverageEnv(EnvConfig(max_agents=4))
    p = jax.tree.map(lambda x: x[0], tasks.params_from_specs(env.config, ["square:3"]))
    _, obs = env.reset(jax.random.PRNGKey(0), p)  # at rest
    seen = R.measured_observation(env, obs, p, jax.random.PRNGKey(4), 0.3, 0.3)
    dp = np.asarray(seen.own[:3, 0:2] - obs.own[:3, 0:2])
    dv = np.asarray(seen.own[:3, 2:4])
    assert np.abs(dp).min() > 0 and np.abs(dv).min() > 0
    assert np.abs(dp - dv).max() > 0.05  # two draws, not one
    # a command beyond a_max keeps its noise around it; the environment clips afterwards
    a_max = env.config.a_max
    push = lambda key, o, params: jnp.where(o.agent_mask[:, None], 5.0 * a_max, 0.0)
    noisy = R.with_noise(env, push, act=0.7)
    acts = jax.vmap(lambda k: noisy(k, obs, p))(jax.random.split(jax.random.PRNGKey(1), 200))
    np.testing.assert_allclose(np.asarray(acts[:, :3]).mean(), 5.0 * a_max, atol=0.1)
    assert np.all(np.asarray(acts[:, 3]) == 0)  # the padded agent
