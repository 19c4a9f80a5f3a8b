"""The environment kernel (``jaxcover.batched``) called on a batch in the batch-minor layout
(``CoverageEnv.step_batch`` and friends) against ``jax.vmap`` of the per-environment calls
(``CoverageEnv.step``: the same kernel on one environment), and the batch-minor controller
against ``jax.vmap`` of :func:`jaxcover.controller.controller_action`. The environment against
the NumPy oracle is tests/test_env.py.

One mixed batch (square, regular polygons, random polygons; 5 to 9 real agents padded to 9;
4 to 12 real vertices padded to 12) is shared by every test, and each compiled function is built
once per EnvConfig (``_fns``), so the file compiles only a few times.
"""

from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcover import batched, domains
from jaxcover.controller import ControllerConfig, controller_action
from jaxcover.env import CoverageEnv, EnvConfig, make_params, sort_others, stack_params

A = 9
V = 12  # vertices after padding (fewer than the usual 24: faster compiles)
STEPS = 300
DOMAINS = [
    domains.square(),
    domains.pentagon(),
    domains.hexagon(),
    domains.heptagon(),
    domains.random_polygon(domains.TRAIN_RANDOM_SEEDS[0], n_vertices=V),
    domains.random_polygon(domains.HELDOUT_RANDOM_SEEDS[1], n_vertices=V),
    domains.random_polygon(7, n_vertices=9),
]
AGENTS = [9, 6, 7, 8, 5, 9, 6, 5]  # mixed counts in one batch
PAIRS = [(DOMAINS[i % len(DOMAINS)], AGENTS[i % len(AGENTS)]) for i in range(10)]
B = len(PAIRS)
# name -> (EnvConfig, controller noise); the noisy one also tests the per-env noise keys.
CONFIGS = {
    "paper": (EnvConfig(max_agents=A), 0.3),
    "released": (EnvConfig(max_agents=A, reward="released"), 0.0),
}


def _params(cfg):
    """Stacked params of PAIRS, every polygon padded to V vertices (repeats of vertex 0)."""
    return stack_params([make_params(cfg, d.polygon(V), n) for d, n in PAIRS])


@functools.cache
def _fns(name: str):
    cfg, noise = CONFIGS[name]
    env = CoverageEnv(cfg)
    ccfg = ControllerConfig(noise=noise)
    params = _params(cfg)
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    state, obs = jax.jit(jax.vmap(env.reset))(keys, params)

    ref_act = jax.jit(jax.vmap(lambda o, p, k: controller_action(o, p, ccfg, k)))
    ref_step = jax.jit(jax.vmap(env.step))

    @jax.jit
    def ref_episode(state, obs, params, keys):
        """Library env + controller, recording the state before every step."""

        def body(carry, k):
            s, o = carry
            a = jax.vmap(lambda o, p, k: controller_action(o, p, ccfg, k))(o, params, k)
            s2, o2, _, _, info = jax.vmap(env.step)(s, a, params)
            return (s2, o2), (s, info["phi"])

        ks = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, STEPS))(keys), 0, 1)
        return jax.lax.scan(body, (state, obs), ks)[1]

    b_act = jax.jit(lambda o, p, k: batched.controller_action(o, p, ccfg, k))
    b_step = jax.jit(functools.partial(batched.step, cfg))
    b_rollout = jax.jit(lambda s, p, k: batched.controller_rollout(cfg, ccfg, s, p, key=k))
    return dict(cfg=cfg, ccfg=ccfg, params=params, state=state, obs=obs, ref_act=ref_act,
                ref_step=ref_step, ref_episode=ref_episode, b_act=b_act, b_step=b_step,
                b_rollout=b_rollout)  # fmt: skip


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def _flatten_time(tree):
    """(T, B, ...) -> (T * B, ...)."""
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), tree)


def _tile(tree, n):
    return jax.tree.map(lambda x: jnp.concatenate([x] * n), tree)


@functools.cache
def _recorded(name: str):
    """Every state of a full controller episode of the mixed batch, as one (T * B) batch."""
    f = _fns(name)
    keys = jax.random.split(jax.random.PRNGKey(1), B)
    states, _ = f["ref_episode"](f["state"], f["obs"], f["params"], keys)
    return _flatten_time(states), _tile(f["params"], STEPS)


def _assert_others_close(got, ref, atol=1e-5):
    """Sorted relative positions equal to 1e-5, except that entries whose norms tie to float32
    rounding may come in either order (|x|^2 rounds differently with or without a fused
    multiply-add); exact ties keep index order in both (tested separately)."""
    bad = np.abs(got - ref).max(axis=(-1, -2)) > atol  # (B, A) rows that differ
    for b, a in np.argwhere(bad):
        g, r = got[b, a], ref[b, a]
        rn = np.linalg.norm(r, axis=-1)
        np.testing.assert_allclose(np.linalg.norm(g, axis=-1), rn, rtol=1e-5, atol=atol)
        for k in range(len(g)):
            ties = np.abs(rn - rn[k]) <= 1e-5 * (1.0 + rn[k])
            assert np.abs(r[ties] - g[k]).max(-1).min() <= atol, (b, a, k, g, r)
    assert bad.mean() < 1e-3, f"{bad.sum()} rows differ"


def _edge_gap(vertices, p):
    """Float64 gap between the nearest and the second-nearest edge's distance to p."""
    a, ab = vertices, np.roll(vertices, -1, axis=0) - vertices
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    d = np.sort(np.linalg.norm(p - (a + t[:, None] * ab), axis=-1))
    return d[1] - d[0], d[0]


def _assert_obs_close(got, ref, vertices):
    """Observations equal to float32 rounding.

    Masks exactly; positions, velocities, |d|, I(p) and the others to 1e-5. The unit vector
    d/|d| comes from a difference p - P(p) that cancels near the boundary: one ulp of P(p) or
    of p (which XLA may round differently with or without a fused multiply-add) moves it by
    about ulp(|p|)/|d|, so its tolerance scales with 1/|d|; and where two edges are equally
    near to float32 precision, the two calls may pick either.
    """
    got, ref = _np(got), _np(ref)
    np.testing.assert_array_equal(got.agent_mask, ref.agent_mask)
    np.testing.assert_array_equal(got.others_mask, ref.others_mask)
    _assert_others_close(got.others, ref.others)
    own, rown = got.own, ref.own
    keep = [0, 1, 2, 3, 6, 7]
    np.testing.assert_allclose(own[..., keep], rown[..., keep], atol=1e-5, rtol=1e-6)
    ulp = 4 * np.finfo(np.float32).eps * (1.0 + np.abs(rown[..., :2]).max(-1))
    dpos = np.abs(own[..., :2] - rown[..., :2]).max(-1)  # after a step: rounding of p itself
    tol = 1e-5 + 2 * (ulp + dpos) / np.maximum(rown[..., 6], 1e-12)
    err = np.abs(own[..., 4:6] - rown[..., 4:6]).max(-1)
    bad = err > tol
    # Where two edges are equally near to float32 precision, either nearest point is right.
    for b, i in np.argwhere(bad):
        gap, dist = _edge_gap(np.asarray(vertices[b], np.float64), rown[b, i, :2])
        assert gap <= 1e-5 * (1.0 + dist), (b, i, own[b, i], rown[b, i], gap)
    assert bad.mean() < 1e-3, f"{bad.sum()} unit vectors differ"


# ------------------------------------------------------------------------------------------
# Step by step from identical states
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(CONFIGS))
def test_step_matches_vmapped_env(name):
    """All 300 states of a controller episode (10 envs, 7 domains, 5-9 agents) stepped per env
    under vmap and as one batch-minor call with the same action: controller, observation,
    reward, Phi^i, Phi, done agree."""
    f = _fns(name)
    states, params = _recorded("paper")  # valid states for either config
    obs = jax.jit(jax.vmap(CoverageEnv(f["cfg"]).observe))(states, params)
    keys = jax.random.split(jax.random.PRNGKey(2), STEPS * B)
    action = f["ref_act"](obs, params, keys)
    r_state, r_obs, r_rew, r_done, r_info = _np(f["ref_step"](states, action, params))
    bp, bs = batched.from_env_params(params), batched.from_env_state(states)
    # The controller on the same observation (with the same noise keys).
    b_act = batched.to_env_action(f["b_act"](batched.from_env_obs(obs), bp, keys))
    np.testing.assert_allclose(np.asarray(b_act), np.asarray(action), atol=1e-5, rtol=1e-5)

    out = f["b_step"](bs, batched.from_env_action(action), bp)
    b_state, b_obs, b_rew, b_done, b_info = out
    b_state, b_obs = _np(batched.to_env_state(b_state)), _np(batched.to_env_obs(b_obs))
    mask = r_state.agent_mask
    assert mask.sum() == STEPS * sum(n for _, n in PAIRS)
    np.testing.assert_allclose(b_state.pos, r_state.pos, atol=1e-5, rtol=1e-6)
    np.testing.assert_allclose(b_state.vel, r_state.vel, atol=1e-5, rtol=1e-6)
    np.testing.assert_array_equal(b_state.t, r_state.t)
    np.testing.assert_array_equal(b_state.agent_mask, mask)
    _assert_obs_close(b_obs, r_obs, params.polygon.vertices)
    scale = np.abs(r_rew).max()
    np.testing.assert_allclose(np.asarray(b_rew).T, r_rew, atol=1e-6 * scale, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(b_done), r_done)
    np.testing.assert_array_equal(np.asarray(b_info["inside"]).T, r_info["inside"])
    np.testing.assert_allclose(np.asarray(b_info["phi_i"]).T, r_info["phi_i"], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(np.asarray(b_info["phi"]), r_info["phi"], rtol=1e-6, atol=1e-5)
    # The episodes visit inside and outside, several domains and agent counts.
    assert r_info["inside"].any() and (~r_info["inside"] & mask).any()
    assert len(set(np.asarray(params.n_agents).tolist())) >= 4


# ------------------------------------------------------------------------------------------
# Whole episodes
# ------------------------------------------------------------------------------------------


def test_rollout_matches_vmapped_env():
    """A free-running 300-step episode with symmetry-breaking noise, one key per env: the noise
    equals the vmapped controller's (same per-step key split as jaxcover.rollout). The two
    layouts and controllers differ only in float32 rounding (XLA's fused multiply-adds),
    which the closed loop can amplify, so Phi is compared to 1e-3 of the episode's largest Phi:
    a real difference (a wrong sign, a missing term, a wrong agent) moves Phi by far more."""
    f = _fns("paper")
    keys = jax.random.split(jax.random.PRNGKey(5), B)
    _, r_phi = _np(f["ref_episode"](f["state"], f["obs"], f["params"], keys))
    bp, bs = batched.from_env_params(f["params"]), batched.from_env_state(f["state"])
    final, phi = f["b_rollout"](bs, bp, keys)
    phi = np.asarray(phi)
    assert phi.shape == (STEPS, B) and int(final.t[0]) == STEPS
    np.testing.assert_allclose(phi, r_phi, rtol=0, atol=1e-3 * r_phi.max())
    assert (r_phi[-1] < 0.05 * r_phi[0]).all()  # Phi decays by orders of magnitude
    # The noise matters at this tolerance: other keys give another trajectory.
    _, phi2 = f["b_rollout"](bs, bp, jax.random.split(jax.random.PRNGKey(6), B))
    assert np.abs(np.asarray(phi2) - r_phi).max() > 1e-3 * r_phi.max()


def test_noisy_action_matches_vmapped_controller():
    f = _fns("paper")
    keys = jax.random.split(jax.random.PRNGKey(6), B)
    ref = f["ref_act"](f["obs"], f["params"], keys)
    bp = batched.from_env_params(f["params"])
    got = f["b_act"](batched.from_env_obs(f["obs"]), bp, keys)
    np.testing.assert_allclose(batched.to_env_action(got), ref, atol=1e-5, rtol=1e-5)
    ref0 = f["ref_act"](f["obs"], f["params"], jax.random.split(jax.random.PRNGKey(7), B))
    assert np.abs(np.asarray(ref0) - np.asarray(ref)).max() > 0.01


# ------------------------------------------------------------------------------------------
# Padding, ties, broadcast params
# ------------------------------------------------------------------------------------------


def test_padded_agents_are_inert():
    """Garbage in the padded agents' positions and velocities changes nothing for the real
    agents, and every padded output is zero."""
    f = _fns("paper")
    states, params = _recorded("paper")
    bp, bs = batched.from_env_params(params), batched.from_env_state(states)
    pad = ~bs.agent_mask
    assert pad.any()
    junk = lambda x, k: jnp.where(pad, 50.0 * jax.random.normal(jax.random.PRNGKey(k), x.shape), x)
    bs_junk = bs.replace(px=junk(bs.px, 1), py=junk(bs.py, 2), vx=junk(bs.vx, 3), vy=junk(bs.vy, 4))
    action = 3.0 * jax.random.normal(jax.random.PRNGKey(8), (2, A, bs.px.shape[1]))

    clean, junky = (f["b_step"](s, action, bp) for s in (bs, bs_junk))
    real = np.asarray(bs.agent_mask)
    for name in ("px", "py", "vx", "vy"):
        np.testing.assert_array_equal(
            np.asarray(getattr(clean[0], name))[real], np.asarray(getattr(junky[0], name))[real]
        )
    for c, j in zip(jax.tree.leaves(clean[1]), jax.tree.leaves(junky[1]), strict=True):
        np.testing.assert_array_equal(np.asarray(c), np.asarray(j))  # observations: all entries
    for k in (2, 3):  # reward, done
        np.testing.assert_array_equal(np.asarray(clean[k]), np.asarray(junky[k]))
    for key in ("phi", "phi_i", "inside"):
        np.testing.assert_array_equal(np.asarray(clean[4][key]), np.asarray(junky[4][key]))
    obs, reward, info = clean[1], clean[2], clean[4]
    for col in obs.own + obs.others_x + obs.others_y:
        assert not np.asarray(col)[pad].any()
    for col in obs.others_mask:
        assert not np.asarray(col)[pad].any()
    assert not np.asarray(reward)[pad].any() and not np.asarray(info["phi_i"])[pad].any()
    act = f["b_act"](junky[1], bp, jax.random.split(jax.random.PRNGKey(9), STEPS * B))
    assert not np.asarray(act)[:, pad].any()
    # Each real agent sees exactly its n - 1 real neighbours.
    n_seen = sum(np.asarray(m, int) for m in obs.others_mask)
    np.testing.assert_array_equal(
        n_seen[real], (np.asarray(bs.agent_mask).sum(0) - 1)[None].repeat(A, 0)[real]
    )


def test_sort_reproduces_stable_argsort_with_ties():
    """Exact distance ties (agents on a lattice) keep index order, as NumPy's stable argsort
    of the negated squared norms (invalid pairs first), padded agents included."""
    rng = np.random.default_rng(0)
    pos = rng.integers(-2, 3, size=(64, A, 2)).astype(np.float32)  # many equal distances
    mask = np.arange(A)[None] < rng.integers(2, A + 1, size=(64, 1))
    rel = pos[:, :, None] - pos[:, None]  # (64, A, A, 2): p^i - p^j
    valid = mask[:, :, None] & mask[:, None] & ~np.eye(A, dtype=bool)
    key = np.where(valid, (rel * rel).sum(-1), np.inf)
    order = np.argsort(-key, axis=-1, kind="stable")[..., 1:]  # drop one invalid (self)
    ref_m = np.take_along_axis(valid, order, -1)
    ref_o = np.where(ref_m[..., None], np.take_along_axis(rel, order[..., None], 2), 0.0)
    ox, oy, om = jax.jit(batched.sort_others)(pos[..., 0].T, pos[..., 1].T, mask.T)
    got_o = np.stack([np.stack(ox, -1), np.stack(oy, -1)], -1).transpose(1, 0, 2, 3)
    np.testing.assert_array_equal(got_o, ref_o)
    np.testing.assert_array_equal(np.stack(om, -1).transpose(1, 0, 2), ref_m)
    # the per-env form (jaxcover.env.sort_others) is the same kernel with no batch axis
    per_env = jax.jit(jax.vmap(sort_others))(jnp.asarray(pos), jnp.asarray(mask))
    np.testing.assert_array_equal(np.asarray(per_env[0]), ref_o)
    np.testing.assert_array_equal(np.asarray(per_env[1]), ref_m)


def test_broadcast_params_equal_per_env_params():
    """Params with batch 1 broadcast over the state batch, with identical results (small
    shapes: 4 agents in a pentagon padded to 6 vertices, 64 random states)."""
    cfg = EnvConfig(max_agents=4, reward="released")
    one = stack_params([make_params(cfg, domains.pentagon().polygon(6), 3)])
    many = jax.tree.map(lambda x: jnp.repeat(x, 64, axis=0), one)
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(10), 3)
    mask = jnp.broadcast_to((jnp.arange(4) < 3)[:, None], (4, 64))
    bs = batched.BatchState(
        px=jnp.where(mask, 4 * jax.random.normal(k1, (4, 64)), 0.0),
        py=jnp.where(mask, 4 * jax.random.normal(k2, (4, 64)), 0.0),
        vx=jnp.zeros((4, 64)), vy=jnp.zeros((4, 64)),
        t=jnp.zeros((64,), jnp.int32), agent_mask=mask,
    )  # fmt: skip
    action = jax.random.normal(k3, (2, 4, 64))
    run = jax.jit(functools.partial(batched.step, cfg))
    out_one = _np(run(bs, action, batched.from_env_params(one)))
    out_many = _np(run(bs, action, batched.from_env_params(many)))
    chex.assert_trees_all_equal(out_one, out_many)
    assert out_one[4]["inside"].any() and not out_one[4]["inside"].all()


# ------------------------------------------------------------------------------------------
# Conversions, determinism
# ------------------------------------------------------------------------------------------


def test_conversions_round_trip():
    f = _fns("paper")
    params, state, obs = f["params"], f["state"], f["obs"]
    chex.assert_trees_all_equal(batched.to_env_params(batched.from_env_params(params)), params)
    chex.assert_trees_all_equal(batched.to_env_state(batched.from_env_state(state)), state)
    chex.assert_trees_all_equal(batched.to_env_obs(batched.from_env_obs(obs)), obs)
    a = jax.random.normal(jax.random.PRNGKey(0), (B, A, 2))
    np.testing.assert_array_equal(batched.to_env_action(batched.from_env_action(a)), a)
    bs = batched.from_env_state(state)
    assert bs.px.shape == (A, B) and bs.t.shape == (B,)
    bp = batched.from_env_params(params)
    assert bp.ax.shape == (V, B) and bp.l_d.shape == (B,)
    assert len(batched.from_env_obs(obs).others_x) == A - 1


def test_rollout_deterministic():
    f = _fns("paper")
    bp, bs = batched.from_env_params(f["params"]), batched.from_env_state(f["state"])
    keys = jax.random.split(jax.random.PRNGKey(11), B)
    (s1, p1), (s2, p2) = (_np(f["b_rollout"](bs, bp, keys)) for _ in range(2))
    chex.assert_trees_all_equal(s1, s2)
    np.testing.assert_array_equal(p1, p2)
    _, p3 = f["b_rollout"](bs, bp, jax.random.split(jax.random.PRNGKey(12), B))
    assert not np.array_equal(p1, np.asarray(p3))


@pytest.mark.slow
@pytest.mark.parametrize("ulps", [0, 2])
def test_agents_on_the_boundary_are_pushed_inward(ulps):
    """On an edge (|d| = 0, or ``ulps`` float32 steps inside, which counts as on it) the unit
    vector is the outward normal, so U_h's force (eqn:Vh: a_h (l_d/2) along the inward normal at
    rest) acts there per env and in the batch-minor call alike."""
    cfg = EnvConfig(max_agents=4)
    env = CoverageEnv(cfg)
    params = stack_params([make_params(cfg, domains.square().polygon(V), 4)])
    edge = np.array([[[5.0, 0.5], [-5.0, -1.25], [2.5, 5.0], [0.0, -5.0]]], np.float32)
    inward = -np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]])
    pos = jnp.asarray(edge + ulps * (np.spacing(np.abs(edge)) * inward).astype(np.float32))
    state, obs = jax.vmap(env.reset_to)(pos, params)
    assert (np.asarray(obs.own[..., 6]) == 0.0).all() == (ulps == 0)  # |d|
    np.testing.assert_array_equal(np.asarray(obs.own[..., 7]), 1.0)  # I = +1
    np.testing.assert_allclose(np.asarray(obs.own[..., 4:6]), -inward, atol=1e-7)
    ccfg = ControllerConfig()
    a = np.asarray(jax.vmap(lambda o, p: controller_action(o, p, ccfg))(obs, params))
    l_d = float(params.l_d[0])
    want = min(ccfg.a_h * l_d / 2, float(params.a_max[0]))  # no neighbours within l_d
    np.testing.assert_allclose(a, want * inward, atol=1e-6)
    bp, bs = batched.from_env_params(params), batched.from_env_state(state)
    bobs = batched.observe(cfg, bs, bp)
    np.testing.assert_allclose(np.asarray(batched.to_env_obs(bobs).own), np.asarray(obs.own))
    b_a = batched.to_env_action(batched.controller_action(bobs, bp, ccfg))
    np.testing.assert_allclose(np.asarray(b_a), a, atol=1e-6)


@pytest.mark.parametrize("bound", [np.inf, 0.5])
def test_step_gradient_equals_the_env_step(bound):
    """d(velocity)/d(action) of one batch-minor step equals the per-env step's, finite with unbounded
    dynamics (v_max = a_max = inf, as in the released code: dt times the identity) and with a
    bound that clips some agents."""
    f = _fns("paper")
    params = f["params"].replace(
        v_max=jnp.full_like(f["params"].v_max, bound), a_max=jnp.full_like(f["params"].a_max, bound)
    )
    state = jax.tree.map(lambda x: x[:2], f["state"])
    params = jax.tree.map(lambda x: x[:2], params)
    a0 = jax.random.normal(jax.random.PRNGKey(3), (2, A, 2))
    env = CoverageEnv(f["cfg"])

    def ref(a):
        return jax.vmap(env.step)(state, a, params)[0].vel

    def got(a):
        bs, bp = batched.from_env_state(state), batched.from_env_params(params)
        out = batched.step(f["cfg"], bs, batched.from_env_action(a), bp)[0]
        return batched.to_env_state(out).vel

    j_ref, j_got = (np.asarray(jax.jit(jax.jacobian(fn))(a0)) for fn in (ref, got))
    assert np.isfinite(j_got).all()
    np.testing.assert_allclose(j_got, j_ref, atol=1e-5, rtol=1e-5)
    eye = np.eye(2 * A * 2).reshape(2, A, 2, 2, A, 2) * f["cfg"].dt
    free = eye * np.asarray(state.agent_mask)[:, :, None, None, None, None]
    if np.isinf(bound):
        np.testing.assert_allclose(j_got, free, atol=1e-6)
    else:  # the bound bites: not the unclipped derivative
        assert np.abs(j_got - free).max() > 1e-3
