"""Actor and critic: shapes, padding invariance, masking, critic permutation equivariance."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

from jaxcover import domains
from jaxcover.env import CoverageEnv, EnvConfig, make_params
from jaxcover.networks import Actor, Critic, NetworkConfig, init_networks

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


def test_own_potential_matches_env():
    """The Phi^i the gate reads from an agent's observation is the env's Phi^i (eqn:energy-i)."""
    from jaxcover.env import potentials
    from jaxcover.networks import own_potential

    env = CoverageEnv(EnvConfig(max_agents=9))
    params = make_params(env.config, domains.pentagon().polygon(), 7)
    pos = jax.random.uniform(jax.random.PRNGKey(5), (9, 2), minval=-4.0, maxval=4.0)
    state, obs = env.reset_to(pos, params)
    from jaxcover import geometry

    signed = geometry.signed_distance(params.polygon, state.pos)
    want = potentials(state.pos, state.agent_mask, signed, params.l_d)
    got = own_potential(obs.own, obs.others, obs.others_mask, params.l_d)
    assert float(jnp.max(want)) > 0.1  # the case is not trivial
    np.testing.assert_allclose(np.where(state.agent_mask, got, 0.0), want, rtol=1e-5, atol=1e-6)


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


def test_ld_units_read_lengths_relative_to_ld():
    """network.ld_units: scaling the relative positions, |d|, the range readings and l_d by the
    same factor leaves the actor's output unchanged (the subcover's length scale); without the
    option the same change moves the output."""
    a, k_rays = 6, 4
    ks = jax.random.split(jax.random.PRNGKey(3), 3)
    own = jax.random.uniform(ks[0], (1, a, 8 + k_rays), minval=0.5, maxval=3.0)
    others = jax.random.normal(ks[1], (1, a, a - 1, 2)) * 3.0
    mask = jnp.ones((1, a, a - 1), bool)
    ld = jnp.full((1, 1), 2.5)
    scale = 1.7
    own_s = own.at[..., 6].multiply(scale).at[..., 8:].multiply(scale)
    outs = {}
    for units in (True, False):
        cfg = dataclasses.replace(CFG, use_ld=False, ld_units=units)
        pa = _perturb(init_networks(cfg, jax.random.PRNGKey(4), a, 8 + k_rays)[0], 5)
        m0, _ = Actor(cfg).apply(pa, own, others, mask, ld)
        m1, _ = Actor(cfg).apply(pa, own_s, others * scale, mask, ld * scale)
        chex.assert_tree_all_finite((m0, m1))
        outs[units] = float(jnp.max(jnp.abs(m0 - m1)))
    assert outs[True] < 1e-5, outs
    assert outs[False] > 1e-2, outs


def test_set_encoder_is_permutation_and_padding_invariant():
    """network.actor_encoder set and attention: the actor's output depends neither on the order
    of the others nor on masked padding entries; the paper's LSTM depends on the order (so this
    can fail)."""
    a = 6
    ks = jax.random.split(jax.random.PRNGKey(7), 3)
    own = jax.random.uniform(ks[0], (a, 8), minval=0.5, maxval=3.0)
    others = jax.random.normal(ks[1], (a, a - 1, 2)) * 3.0
    mask = jnp.ones((a, a - 1), bool)
    perm = jax.random.permutation(ks[2], a - 1)
    # three padded entries with junk values, interleaved with the real ones
    padded = jnp.concatenate([others, jnp.full((a, 3, 2), 40.0)], axis=1)[
        :, [0, 5, 1, 6, 2, 3, 7, 4]
    ]
    pmask = jnp.concatenate([mask, jnp.zeros((a, 3), bool)], axis=1)[:, [0, 5, 1, 6, 2, 3, 7, 4]]
    diffs = {}
    for enc in ("set", "attention", "lstm"):
        cfg = dataclasses.replace(CFG, actor_encoder=enc)
        pa = _perturb(init_networks(cfg, jax.random.PRNGKey(8), a)[0], 9)
        m0, _ = Actor(cfg).apply(pa, own, others, mask, 2.5)
        m1, _ = Actor(cfg).apply(pa, own, others[:, perm], mask, 2.5)
        m2, _ = Actor(cfg).apply(pa, own, padded, pmask, 2.5)
        chex.assert_tree_all_finite((m0, m1, m2))
        diffs[enc] = (float(jnp.max(jnp.abs(m0 - m1))), float(jnp.max(jnp.abs(m0 - m2))))
        # the others do matter
        moved, _ = Actor(cfg).apply(pa, own, others.at[:, 0].add(1.0), mask, 2.5)
        assert float(jnp.max(jnp.abs(moved - m0))) > 1e-3, enc
    assert max(diffs["set"]) < 1e-5, diffs
    assert max(diffs["attention"]) < 1e-5, diffs
    assert diffs["lstm"][0] > 1e-3, diffs  # order matters to the LSTM
    assert diffs["lstm"][1] < 1e-5, diffs  # masked entries leave its carry untouched


def test_unknown_actor_encoder_is_rejected():
    with pytest.raises(ValueError, match="actor_encoder must be one of"):
        NetworkConfig(actor_encoder="gru")


def test_lstm_nearest_reads_only_the_nearest_others():
    """network.lstm_nearest k: the LSTM sees only the k nearest others (the tail of the sorted
    sequence); with "lstm+set" the set encoder still sees them all."""
    a = 6
    ks = jax.random.split(jax.random.PRNGKey(3), 2)
    own = jax.random.uniform(ks[0], (a, 8), minval=0.5, maxval=3.0)
    others = jax.random.normal(ks[1], (a, a - 1, 2)) * 3.0
    mask = jnp.ones((a, a - 1), bool)
    far, near = others.at[:, 0].add(1.0), others.at[:, -1].add(1.0)  # farthest first
    out = {}
    for enc, k in (("lstm", 2), ("lstm", 0), ("lstm+set", 2), ("lstm+attention", 2)):
        cfg = dataclasses.replace(CFG, actor_encoder=enc, lstm_nearest=k)
        pa = _perturb(init_networks(cfg, jax.random.PRNGKey(8), a)[0], 9)
        m0, _ = Actor(cfg).apply(pa, own, others, mask, 2.5)
        d_far = float(jnp.max(jnp.abs(Actor(cfg).apply(pa, own, far, mask, 2.5)[0] - m0)))
        d_near = float(jnp.max(jnp.abs(Actor(cfg).apply(pa, own, near, mask, 2.5)[0] - m0)))
        out[enc, k] = (d_far, d_near)
    assert out["lstm", 2][0] == 0.0 and out["lstm", 2][1] > 1e-3, out
    assert min(out["lstm", 0]) > 1e-3, out  # k = 0: all others
    assert min(out["lstm+set", 2]) > 1e-3, out
    assert min(out["lstm+attention", 2]) > 1e-3, out
    with pytest.raises(ValueError, match="lstm_nearest must be >= 0"):
        NetworkConfig(lstm_nearest=-1)
    with pytest.raises(ValueError, match="lstm_nearest limits the LSTM, but actor_encoder 'set'"):
        NetworkConfig(actor_encoder="set", lstm_nearest=4)


def test_settling_base_limits_the_force_to_k_times_the_damping():
    """residual_settle r, ratio k: the base's potential force f is scaled by clip(k c |v| / |f|,
    r, 1): r times it at rest, untouched where k c |v| >= |f|, exactly k c |v| in between; r = 1
    is exactly the controller."""
    from jaxcover.controller import ControllerConfig, controller_action, potential_force
    from jaxcover.networks import base_action, settle_scale

    obs, params = _obs(9)
    ctrl = ControllerConfig(a_h=0.2, a_i=0.2)  # low gains: no action clipped to a_max here
    res = dataclasses.replace(CFG, residual=True)
    np.testing.assert_array_equal(
        base_action(res, ctrl, obs, params), controller_action(obs, params, ctrl)
    )
    assert settle_scale(res, ctrl, obs, params) is None
    cfg = dataclasses.replace(res, residual_settle=0.25, residual_settle_ratio=2.0)
    rest = obs.replace(own=obs.own.at[:, 2:4].set(0.0))
    low = dataclasses.replace(ctrl, a_h=0.25 * ctrl.a_h, a_i=0.25 * ctrl.a_i)
    np.testing.assert_allclose(
        base_action(cfg, ctrl, rest, params), controller_action(rest, params, low), atol=1e-6
    )
    real = np.asarray(obs.agent_mask)
    diff = base_action(cfg, ctrl, rest, params) - base_action(res, ctrl, rest, params)
    assert np.abs(np.asarray(diff)[real]).max() > 1e-2
    f = np.linalg.norm(np.asarray(potential_force(obs, params.l_d, ctrl.a_h, ctrl.a_i)), axis=-1)
    for speed, want in ((1e3, 1.0), (0.0, 0.25)):
        v = np.tile([speed, 0.0], (9, 1)).astype(np.float32)
        s = np.asarray(settle_scale(cfg, ctrl, obs.replace(own=obs.own.at[:, 2:4].set(v)), params))
        np.testing.assert_allclose(s[real], want, rtol=1e-6)
    # between: the scaled force is exactly k c |v|
    v = (0.5 * f / (2.0 * ctrl.c))[:, None] * np.array([[0.6, 0.8]], np.float32)
    mid = obs.replace(own=obs.own.at[:, 2:4].set(v))
    s = np.asarray(settle_scale(cfg, ctrl, mid, params))
    np.testing.assert_allclose(s[real], 0.5, rtol=1e-5)
    for bad in ({"residual_settle": 0.0}, {"residual_settle": 1.5}, {"residual_settle_ratio": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            NetworkConfig(**bad)


def test_settling_base_holds_a_kink_minimum():
    """At train_random107/5's minimum-Phi configuration (0.1447, agents on the medial axis where
    U_h has a kink) the calibrated controller chatters and Phi rises above 0.15 (docs/results.md,
    Which minima a closed loop can hold); the settling base, the same rest points at r times the
    gains at rest, holds it below."""
    from jaxcover import subcover
    from jaxcover.controller import ControllerConfig, make_controller_policy
    from jaxcover.metrics import PHI_THRESHOLD
    from jaxcover.networks import base_action
    from jaxcover.rollout import rollout

    dom = {d.name: d for d in domains.load_domains("train")}["train_random107"]
    min_phi, pos = subcover.min_potential(
        dom.polygon(), 5, jax.random.fold_in(jax.random.PRNGKey(0), 5), return_positions=True
    )
    assert 0.14 < min_phi < PHI_THRESHOLD
    env = CoverageEnv(EnvConfig(max_agents=5))
    params = make_params(env.config, dom.polygon(), 5)
    start, _ = env.reset_to(pos, params)
    ctrl = ControllerConfig()
    cfg = dataclasses.replace(CFG, residual=True, residual_settle=0.125)

    def settling(key, obs, p):
        return base_action(cfg, ctrl, obs, p)

    def last_10s(policy):
        phi = rollout(env, policy, jax.random.PRNGKey(0), params, start=start).phi
        return float(np.max(np.asarray(phi)[-100:]))

    assert last_10s(make_controller_policy(ctrl)) > PHI_THRESHOLD
    assert last_10s(settling) < PHI_THRESHOLD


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
