"""Actor and critic: shapes, padding invariance, masking, critic permutation equivariance."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

from jaxcover import domains
from jaxcover.controller import ControllerConfig, controller_action
from jaxcover.env import CoverageEnv, EnvConfig, make_params
from jaxcover.networks import (
    Actor,
    Critic,
    MaskedLSTM,
    NetworkConfig,
    base_action,
    init_networks,
)

CFG = NetworkConfig(lstm_hidden=8, lstm_embed=8, actor_hidden=(16, 16), critic_model=8,
                    critic_key=8, critic_ff=16, critic_head=16, use_ld=True)  # fmt: skip
N = 6


@pytest.fixture(scope="module")
def nets():
    pa, pc = init_networks(CFG, jax.random.PRNGKey(0), 9)
    return _perturb(pa, 1), pc


def _perturb(params, seed):
    """Every weight perturbed, so that no output is trivially zero (the policy head starts tiny)."""
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    return jax.tree.unflatten(
        tree, [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    )


def _obs(max_agents, seed=0):
    env = CoverageEnv(EnvConfig(max_agents=max_agents))
    params = make_params(env.config, domains.square().polygon(), N)
    pos = jax.random.uniform(jax.random.PRNGKey(seed), (max_agents, 2), minval=-6.0, maxval=6.0)
    vel = jax.random.normal(jax.random.PRNGKey(seed + 1), (max_agents, 2))
    state, _ = env.reset_to(pos, params, vel=vel)
    return env.observe(state, params), params


def _apply(nets, obs, params, cfg=CFG, base=None):
    pa, pc = nets
    mean, log_std = Actor(cfg).apply(pa, obs.own, obs.others, obs.others_mask, params.l_d, base)
    values = Critic(cfg).apply(pc, obs.own, obs.agent_mask, params.l_d)
    return mean, log_std, values


def test_shapes_and_finite(nets):
    obs, params = _obs(9)
    mean, log_std, values = _apply(nets, obs, params)
    chex.assert_shape([mean, log_std], (9, 2))
    chex.assert_shape(values, (9,))
    chex.assert_tree_all_finite((mean, log_std, values))
    # batched over environments
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), obs)
    pa, pc = nets
    m2, _ = Actor(CFG).apply(pa, batch.own, batch.others, batch.others_mask, params.l_d)
    v2 = Critic(CFG).apply(pc, batch.own, batch.agent_mask, jnp.full((2,), params.l_d))
    chex.assert_shape(m2, (2, 9, 2))
    chex.assert_shape(v2, (2, 9))
    np.testing.assert_allclose(m2[1], mean, atol=1e-6)


@pytest.mark.slow
def test_padding_invariance_9_vs_16(nets):
    """A 6-agent task padded to 9 or to 16 agents: identical real-agent outputs."""
    o9, p9 = _obs(9)
    o16, p16 = _obs(16)
    # same real agents: take the first N positions of the 16-agent draw for both
    env9 = CoverageEnv(EnvConfig(max_agents=9))
    pos = (
        jnp.zeros((9, 2))
        .at[:N]
        .set(jax.random.uniform(jax.random.PRNGKey(0), (16, 2), minval=-6.0, maxval=6.0)[:N])
    )
    vel = jnp.zeros((9, 2)).at[:N].set(jax.random.normal(jax.random.PRNGKey(1), (16, 2))[:N])
    s9, _ = env9.reset_to(pos, p9, vel=vel)
    o9 = env9.observe(s9, p9)
    m9, _, v9 = _apply(nets, o9, p9)
    m16, _, v16 = _apply(nets, o16, p16)
    np.testing.assert_allclose(m9[:N], m16[:N], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(v9[:N], v16[:N], rtol=1e-5, atol=1e-6)
    assert np.all(np.asarray(v16[N:]) == 0)
    assert not np.allclose(m9[0], m9[1])  # outputs do depend on the agent


def test_masked_entries_are_ignored(nets):
    obs, params = _obs(9)
    junk = jax.random.normal(jax.random.PRNGKey(5), obs.others.shape) * 50
    noisy = obs.replace(others=jnp.where(obs.others_mask[..., None], obs.others, junk))
    own_junk = jnp.where(obs.agent_mask[:, None], obs.own, 99.0)
    m0, _, v0 = _apply(nets, obs, params)
    m1, _, _ = _apply(nets, noisy, params)
    v1 = Critic(CFG).apply(nets[1], own_junk, obs.agent_mask, params.l_d)
    np.testing.assert_allclose(m0[:N], m1[:N], atol=1e-6)
    np.testing.assert_allclose(v0[:N], v1[:N], atol=1e-5)
    # and a real entry does matter
    moved = obs.replace(others=obs.others.at[0, -1].add(1.0))
    assert not np.allclose(_apply(nets, moved, params)[0][0], m0[0])


def test_critic_permutation_equivariant(nets):
    obs, params = _obs(9)
    _, _, v = _apply(nets, obs, params)
    perm = np.array([3, 0, 5, 1, 4, 2, 6, 7, 8])  # permute the real agents
    own_p = obs.own[perm]
    v_p = Critic(CFG).apply(nets[1], own_p, obs.agent_mask[perm], params.l_d)
    np.testing.assert_allclose(v_p, v[perm], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(v_p.sum(), v.sum(), rtol=1e-5)  # the decomposed state value


def test_residual_gate_vanishes_at_rest(nets):
    obs, params = _obs(9)
    cfg = dataclasses.replace(CFG, residual=True, residual_scale=2.0, residual_gate=0.5)
    rest = obs.replace(own=obs.own.at[:, 2:4].set(0.0))
    zero = jnp.zeros((9, 2))
    gated = _apply(nets, rest, params, cfg, base=zero)[0]
    assert np.all(np.asarray(gated) == 0)  # controller at rest, agent at rest: no correction
    ungated = _apply(nets, rest, params, dataclasses.replace(cfg, residual_gate=0.0), zero)[0]
    assert np.abs(np.asarray(ungated[:N])).max() > 1e-3
    moving = _apply(nets, obs, params, cfg, base=zero)[0]  # |v| > 0: the correction is back
    assert np.abs(np.asarray(moving[:N])).max() > 1e-3
    with pytest.raises(ValueError, match="residual_gate"):
        NetworkConfig(residual_gate=-1.0)


def test_speed_gate_keeps_only_controller_rest_points(nets):
    """residual_gate_on_action=False: an agent at rest gets exactly the controller's action even
    where that action is non-zero, so no learned correction can hold it against the controller;
    the default gate (|a_ctrl| + |v|) stays open there."""
    obs, params = _obs(9)
    cfg = dataclasses.replace(CFG, residual=True, residual_scale=2.0, residual_gate=0.5)
    rest = obs.replace(own=obs.own.at[:, 2:4].set(0.0))
    base = jax.random.normal(jax.random.PRNGKey(3), (9, 2))
    speed_only = dataclasses.replace(cfg, residual_gate_on_action=False)
    np.testing.assert_array_equal(_apply(nets, rest, params, speed_only, base)[0], base)
    default = _apply(nets, rest, params, cfg, base)[0]
    assert np.abs(np.asarray(default - base)[:N]).max() > 1e-3
    moving = _apply(nets, obs, params, speed_only, base)[0]  # |v| > 0 opens it
    assert np.abs(np.asarray(moving - base)[:N]).max() > 1e-3


def test_learned_gains_weigh_the_controller_terms(nets):
    """learn_gains: at theta = 0 the base is the controller's action (the same mean as the plain
    residual actor with the same weights); at theta = log(g) / gain_rate it is the controller
    with its gains scaled by g, e.g. the unit-gain law becomes the calibrated one."""
    obs, params = _obs(9)
    unit, cal = ControllerConfig(c=0.5, a_h=1.0, a_i=1.0), ControllerConfig()
    cfg = dataclasses.replace(CFG, residual=True, residual_scale=2.0, residual_frame="controller")
    learned = dataclasses.replace(cfg, learn_gains=True)
    pa, _ = nets
    pg = init_networks(learned, jax.random.PRNGKey(0), 9)[0]
    chex.assert_shape(pg["params"]["gains"], (3,))
    assert np.all(np.asarray(pg["params"]["gains"]) == 0)
    with_gains = {"params": {**pa["params"], "gains": jnp.zeros(3)}}
    terms = base_action(learned, unit, obs, params)
    chex.assert_shape(terms, (9, 3, 2))
    ctrl = controller_action(obs, params, unit)
    np.testing.assert_allclose(
        Actor(learned).apply(with_gains, obs.own, obs.others, obs.others_mask, params.l_d, terms)[
            0
        ],
        Actor(cfg).apply(pa, obs.own, obs.others, obs.others_mask, params.l_d, ctrl)[0],
        atol=1e-5,
    )
    # zero correction: the mean is the base itself
    head = pg["params"]["Dense_3"]
    zeroed = {"params": {**pg["params"], "Dense_3": jax.tree.map(jnp.zeros_like, head)}}
    theta = jnp.log(jnp.array([8.0, 8.0, 4.0])) / learned.gain_rate
    scaled = {"params": {**zeroed["params"], "gains": theta}}
    mean = Actor(learned).apply(scaled, obs.own, obs.others, obs.others_mask, params.l_d, terms)[0]
    want = controller_action(obs, params, cal)
    np.testing.assert_allclose(np.asarray(mean)[:N], np.asarray(want)[:N], atol=1e-5)
    with pytest.raises(ValueError, match="learn_gains needs a residual"):
        NetworkConfig(learn_gains=True)


@pytest.mark.slow
def test_rollout_differentiable_at_rest(nets):
    """Gradients of a closed-loop episode's Phi w.r.t. the actor's parameters are finite when
    agents are exactly at rest with zero controller force (the 3x3 grid in the square, an exact
    subcover): the gated residual actor takes norms of zero vectors there. This is what a
    differentiable-simulation objective on top of the pure env needs."""
    from jaxcover.controller import ControllerConfig
    from jaxcover.networks import make_actor_policy

    env = CoverageEnv(EnvConfig(max_agents=9))
    params = make_params(env.config, domains.square().polygon(), 9)
    grid = jnp.asarray(ref.square_grid(domains.square().vertices), jnp.float32)
    cfg = dataclasses.replace(CFG, residual=True, residual_scale=2.0, residual_gate=0.5)
    policy0 = make_actor_policy(cfg, nets[0], True, ControllerConfig())
    state, obs = env.reset_to(grid, params)
    assert float(env.potential(state, params)) < 1e-6
    assert float(jnp.abs(policy0(None, obs, params)).max()) == 0.0  # at rest, no force

    def total_phi(pa):
        policy = make_actor_policy(cfg, pa, True, ControllerConfig())

        def body(carry, _):
            s, o = carry
            s, o, _, _, info = env.step(s, policy(None, o, params), params)
            return (s, o), info["phi"]

        return jnp.sum(jax.lax.scan(body, (state, obs), None, length=5)[1])

    leaves = jax.tree.leaves(jax.grad(total_phi)(nets[0]))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in leaves)


@pytest.mark.slow
def test_range_sensor_widens_the_input():
    """With env.obs_rays = K the networks take 8 + K own features (init_networks' width), and
    a 6-agent task padded to 9 or 16 agents still gives the same real-agent outputs."""
    from jaxcover.env import own_width

    cfg9 = EnvConfig(max_agents=9, obs_rays=8)
    pa, pc = init_networks(CFG, jax.random.PRNGKey(2), 9, own_width(cfg9))
    # MLP input: LSTM embedding, 8 + 8 own features and l_d (CFG.use_ld)
    assert pa["params"]["Dense_1"]["kernel"].shape[0] == CFG.lstm_embed + 16 + 1
    out = {}
    for a in (9, 16):
        env = CoverageEnv(dataclasses.replace(cfg9, max_agents=a))
        params = make_params(env.config, domains.square().polygon(), N)
        pos = jnp.zeros((a, 2)).at[:N].set(jnp.linspace(-4.0, 4.0, 2 * N).reshape(N, 2))
        state, _ = env.reset_to(pos, params)
        obs = env.observe(state, params)
        chex.assert_shape(obs.own, (a, 16))
        out[a] = _apply((pa, pc), obs, params)
    for x9, x16 in zip(out[9], out[16], strict=True):
        np.testing.assert_allclose(x9[:N], x16[:N], rtol=1e-5, atol=1e-6)


def test_residual_gate_is_tanh_of_speed_over_g():
    """The speed-only gate: corr(g) = corr(ungated) * tanh(|v| / g), agent by agent."""
    obs, params = _obs(9)
    cfg = dataclasses.replace(CFG, residual=True, residual_scale=2.0, residual_gate_on_action=False)
    pa = _perturb(init_networks(cfg, jax.random.PRNGKey(0), 9)[0], 1)
    base = jnp.zeros((9, 2))

    def mean(g):
        c = dataclasses.replace(cfg, residual_gate=g)
        return np.asarray(
            Actor(c).apply(pa, obs.own, obs.others, obs.others_mask, params.l_d, base)[0]
        )

    speed = np.linalg.norm(np.asarray(obs.own)[:N, 2:4], axis=-1)
    np.testing.assert_allclose(
        mean(3.0)[:N], mean(0.0)[:N] * np.tanh(speed / 3.0)[:, None], rtol=1e-5, atol=1e-7
    )


def test_critic_input_scale_is_a_rescaling_of_the_input(nets):
    """input_scale s on (own, l_d) == input_scale 1 on (s own, s l_d), with the same weights."""
    obs, params = _obs(9)
    pc = _perturb(nets[1], 2)
    crit = lambda s, own, l_d: Critic(dataclasses.replace(CFG, input_scale=s)).apply(
        pc, own, obs.agent_mask, l_d
    )
    v_s = crit(0.2, obs.own, params.l_d)
    np.testing.assert_allclose(
        v_s, crit(1.0, 0.2 * obs.own, 0.2 * params.l_d), rtol=1e-5, atol=1e-6
    )
    assert not np.allclose(v_s, crit(1.0, obs.own, params.l_d))


@pytest.mark.parametrize("angle", [0.7, 2.5])
def test_controller_frame_residual_is_rotation_equivariant(angle):
    """residual_frame: controller. Rotating every world vector the actor reads (position,
    velocity, boundary direction, the others' offsets and the controller's action) by R rotates
    its correction by R; in world axes it does not (the test can fail)."""
    obs, params = _obs(9)
    c, s = np.cos(angle), np.sin(angle)
    rot = jnp.asarray([[c, -s], [s, c]], jnp.float32)
    base = jax.random.normal(jax.random.PRNGKey(5), (9, 2)).at[3].set(0.0)  # one at rest
    own_r = obs.own
    for k in (0, 2, 4):
        own_r = own_r.at[:, k : k + 2].set(obs.own[:, k : k + 2] @ rot.T)
    others_r = obs.others @ rot.T

    def corr(frame, own, others, b):
        cfg = dataclasses.replace(CFG, residual=True, residual_scale=2.0, residual_frame=frame)
        pa = _perturb(init_networks(cfg, jax.random.PRNGKey(0), 9)[0], 1)
        m = Actor(cfg).apply(pa, own, others, obs.others_mask, params.l_d, b)[0]
        return np.asarray(m - b)[:N]

    want = corr("controller", obs.own, obs.others, base) @ np.asarray(rot).T
    got = corr("controller", own_r, others_r, base @ rot.T)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    assert np.abs(want).max() > 1e-2  # a correction to compare
    world = corr("world", obs.own, obs.others, base) @ np.asarray(rot).T
    assert not np.allclose(corr("world", own_r, others_r, base @ rot.T), world, atol=1e-3)


def test_residual_frame_is_checked():
    with pytest.raises(ValueError, match="residual_frame"):
        NetworkConfig(residual=True, residual_frame="body")


def test_masked_lstm_matches_numpy_cell():
    """MaskedLSTM against a NumPy LSTM (gates i, f, g, o; forget bias +1): masked steps keep the
    state, and the final hidden state agrees to float32 rounding."""
    rng = np.random.default_rng(0)
    xs = rng.normal(size=(3, 5, 2)).astype(np.float32)
    mask = np.array([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1], [1, 0, 1, 0, 1]], bool)
    lstm = MaskedLSTM(4)
    p = _perturb(lstm.init(jax.random.PRNGKey(0), xs, mask), 2)
    got = np.asarray(lstm.apply(p, xs, mask))
    w_x, w_h, b = (np.asarray(p["params"][k], np.float64) for k in ("w_x", "w_h", "b"))
    sig = lambda z: 1.0 / (1.0 + np.exp(-z))  # noqa: E731
    c = np.zeros((3, 4))
    h = np.zeros((3, 4))
    for t in range(5):
        i, f, g, o = np.split(xs[:, t] @ w_x + h @ w_h + b, 4, axis=-1)
        c_new = sig(f + 1.0) * c + sig(i) * np.tanh(g)
        h_new = sig(o) * np.tanh(c_new)
        m = mask[:, t, None]
        c, h = np.where(m, c_new, c), np.where(m, h_new, h)
    np.testing.assert_allclose(got, h, atol=2e-6)


def test_flat_vmap_lstm_is_the_vmapped_lstm():
    """MaskedLSTM(flat_vmap=True) under one and two vmaps (episodes, then seeds with their own
    parameters) gives exactly the plain LSTM's hidden states under the same transformations;
    outside vmap it is the plain LSTM."""
    rng = np.random.default_rng(1)
    xs = jnp.asarray(rng.normal(size=(2, 4, 3, 5, 2)), jnp.float32)  # seeds, episodes, agents
    mask = jnp.asarray(rng.random(size=(2, 4, 3, 5)) < 0.7)
    plain, flat = MaskedLSTM(4), MaskedLSTM(4, flat_vmap=True)
    p = _perturb(plain.init(jax.random.PRNGKey(0), xs[0, 0], mask[0, 0]), 3)

    def over_eps(m):
        return jax.jit(lambda pp, x, k: jax.vmap(lambda a, b: m.apply(pp, a, b))(x, k))

    got, want = over_eps(flat)(p, xs[0], mask[0]), over_eps(plain)(p, xs[0], mask[0])
    assert got.shape == (4, 3, 4)
    chex.assert_trees_all_equal(got, want)
    chex.assert_trees_all_equal(
        flat.apply(p, xs[0, 0], mask[0, 0]), plain.apply(p, xs[0, 0], mask[0, 0])
    )
    seeds = jax.tree.map(lambda w: jnp.stack([w, 1.1 * w]), p)  # per-seed parameters
    two = lambda m: jax.jit(jax.vmap(lambda pp, x, k: over_eps(m)(pp, x, k)))  # noqa: E731
    chex.assert_trees_all_equal(two(flat)(seeds, xs, mask), two(plain)(seeds, xs, mask))
    assert not np.allclose(two(flat)(seeds, xs, mask)[0], two(flat)(seeds, xs, mask)[1])
