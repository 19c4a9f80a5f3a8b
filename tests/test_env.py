"""The coverage environment against the independent NumPy reference, plus its invariants.

Every jitted function is built once per EnvConfig (``_fns``) and every domain is padded to
the same vertex count, so the whole file compiles only a few times.
"""

from __future__ import annotations

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

from jaxcover import controller, domains, geometry, metrics, rollout
from jaxcover.env import (
    CoverageEnv,
    EnvConfig,
    EnvState,
    clip_norm,
    make_params,
    own_width,
    sup_potential,
    total_potential,
)

MV = domains.MAX_VERTICES  # every domain here is padded to this many vertices
STEPS = 300


# ------------------------------------------------------------------------------------------
# Shared compiled functions
# ------------------------------------------------------------------------------------------


def _gains(cfg: EnvConfig) -> dict:
    """The controller gains the JAX side uses, for the NumPy reference."""
    c = controller.ControllerConfig()
    return {"c": c.c, "a_h": c.a_h, "a_i": c.a_i}


@functools.cache
def _fns(cfg: EnvConfig):
    env = CoverageEnv(cfg)
    ccfg = controller.ControllerConfig()

    @jax.jit
    def observe_act_step(state, action, params):
        """Controller action at ``state`` and one step with the given ``action``."""
        obs0 = env.observe(state, params)
        ctrl = controller.controller_action(obs0, params, ccfg)
        new_state, obs, reward, done, info = env.step(state, action, params)
        return ctrl, new_state, obs, reward, done, info

    policy = controller.make_controller_policy(ccfg)

    @jax.jit
    def episode(state, params):
        """A controller-driven episode from ``state`` recording everything per step."""

        def body(s, _):
            obs = env.observe(s, params)
            a = policy(None, obs, params)
            s2, obs2, r, done, info = env.step(s, a, params)
            return s2, (s2.pos, s2.vel, obs2, r, info["phi"], done)

        _, out = jax.lax.scan(body, state, None, length=cfg.max_steps)
        return out

    run = jax.jit(lambda key, params: rollout.rollout(env, policy, key, params, True))
    return env, observe_act_step, episode, _reset(cfg.max_agents, cfg.init_jitter), run


@functools.cache
def _reset(max_agents, init_jitter=0.1):
    """reset() depends only on the agent padding and the initial-line settings, so share one
    compilation."""
    return jax.jit(CoverageEnv(EnvConfig(max_agents=max_agents, init_jitter=init_jitter)).reset)


def _setup(dom, n, max_agents=9, v_max=None, **cfg_kw):
    cfg = EnvConfig(max_agents=max_agents, **cfg_kw)
    params = make_params(cfg, dom.polygon(MV), n, v_max=v_max)
    verts = geometry.polygon_vertices_np(params.polygon).astype(np.float64)
    renv = ref.RefEnv(
        verts,
        n,
        dt=cfg.dt,
        v_max=float(params.v_max),
        a_max=float(params.a_max),
        reward=cfg.reward,
        outside_penalty=cfg.outside_penalty,
        inside_scale=cfg.inside_scale,
    )
    return cfg, params, renv


def _pad(x, a):
    out = np.zeros((a,) + x.shape[1:], np.float32)
    out[: len(x)] = x
    return out


def _stack(trees):
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def _state(pos, vel, a, n, t=0):
    mask = np.arange(a) < n
    return EnvState(
        pos=jnp.asarray(_pad(pos, a)),
        vel=jnp.asarray(_pad(vel, a)),
        t=jnp.asarray(t, jnp.int32),
        agent_mask=jnp.asarray(mask),
    )


# ------------------------------------------------------------------------------------------
# Comparison helpers
# ------------------------------------------------------------------------------------------


def _assert_rows_close(x, y, row_tol):
    err = np.abs(np.asarray(x, np.float64) - y).max(axis=-1, initial=0.0)
    bad = err > row_tol
    assert not bad.any(), f"rows {np.nonzero(bad)[0]}: {x[bad]} vs {y[bad]} (tol {row_tol[bad]})"


def _assert_others_close(jo, jm, ro, rm, n, atol):
    """Relative-position sequences equal, allowing swaps of entries whose norms tie."""
    np.testing.assert_array_equal(jm, rm)
    np.testing.assert_array_equal(jo[~jm], 0.0)
    if np.allclose(jo, ro, rtol=0, atol=atol):
        return
    for i in range(n):
        rn = np.linalg.norm(ro[i], axis=-1)
        np.testing.assert_allclose(np.linalg.norm(jo[i], axis=-1), rn, rtol=0, atol=atol)
        for k in np.nonzero(rm[i])[0]:
            if np.allclose(jo[i, k], ro[i, k], rtol=0, atol=atol):
                continue
            ties = np.nonzero(rm[i] & (np.abs(rn - rn[k]) < 10 * atol))[0]
            assert any(np.allclose(jo[i, k], ro[i, c], rtol=0, atol=atol) for c in ties), (
                f"agent {i}, entry {k}: {jo[i, k]} not in reference {ro[i]}"
            )


def _compare_obs(obs, renv, pos, vel, a, tol):
    """JAX Observation against the reference one at float64 positions pos (n, 2)."""
    n = renv.n
    own = np.asarray(obs.own)
    r_own, r_oth, r_msk = renv.observe(pos, vel, a)
    b = ref.boundary(pos, renv.verts)
    s = ref.polygon_area(renv.verts) ** 0.5
    sure = np.abs(b.dist) > 1e-5 * s  # inside/outside is float32-unambiguous
    clear = sure & (b.ambiguity > 1e-4 * s)  # and the nearest boundary point is unique
    np.testing.assert_allclose(own[:n, :4], r_own[:n, :4], rtol=0, atol=tol)
    np.testing.assert_allclose(own[:n, 6], r_own[:n, 6], rtol=0, atol=tol)
    np.testing.assert_array_equal(own[:n, 7][sure], r_own[:n, 7][sure])
    unit_tol = 1e-4 + 1e-5 * s / np.maximum(b.dist, 1e-12)
    _assert_rows_close(own[:n, 4:6][clear], r_own[:n, 4:6][clear], unit_tol[clear])
    np.testing.assert_array_equal(own[n:], 0.0)
    np.testing.assert_array_equal(np.asarray(obs.agent_mask), np.arange(a) < n)
    _assert_others_close(
        np.asarray(obs.others), np.asarray(obs.others_mask), r_oth, r_msk, n, atol=tol
    )
    return sure, clear


# ------------------------------------------------------------------------------------------
# (1) JAX env vs the NumPy reference over full episodes
# ------------------------------------------------------------------------------------------

CASES = [
    # domain, n, max_agents, reward, action noise, v_max
    ("square", 9, 9, "paper", 0.0, None),
    ("pentagon", 6, 9, "paper", 0.0, None),
    ("square", 5, 9, "released", 0.5, None),
    ("pentagon", 5, 9, "released", 1.0, 1.0),  # velocity bound active
    ("random", 6, 9, "paper", 0.0, None),
    ("random", 9, 9, "released", 2.0, None),  # large random actions (clipping)
    ("random", 6, 12, "paper", 0.3, None),  # padded to 12 agents
]
# Each new (reward, max_agents) compiles: the default run keeps one case of each
# kind of check (the rest run with -m slow).
_SLOW_CASES = {2, 4, 5}
CASE_PARAMS = [
    pytest.param(c, marks=pytest.mark.slow) if i in _SLOW_CASES else c for i, c in enumerate(CASES)
]


def _domain(name):
    return {
        "square": domains.square,
        "pentagon": domains.pentagon,
        "random": lambda: domains.random_polygon(domains.TRAIN_RANDOM_SEEDS[2]),
    }[name]()


@pytest.mark.parametrize("case", CASE_PARAMS, ids=lambda c: "-".join(map(str, c[:4])))
def test_env_matches_reference_per_step(case):
    """Both driven by the same actions from the same float32 state at every step (re-synced),
    so the differences are one step of float32 arithmetic."""
    name, n, a, reward, noise, v_max = case
    cfg, params, renv = _setup(_domain(name), n, a, v_max=v_max, reward=reward)
    env, observe_act_step, *_, reset, _ = _fns(cfg)
    state, _ = reset(jax.random.PRNGKey(CASES.index(case)), params)
    pos = np.asarray(state.pos, np.float64)[:n]
    vel = np.zeros((n, 2))
    assert np.all(np.asarray(state.vel) == 0)
    rng = np.random.default_rng(0)
    tol = 2e-5
    m_expected = ref.sup_potential(renv.area, n) if reward == "paper" else cfg.outside_penalty
    n_inside = n_vclip = 0
    for t in range(STEPS):
        pos32, vel32 = pos.astype(np.float32), vel.astype(np.float32)
        pos, vel = pos32.astype(np.float64), vel32.astype(np.float64)
        r_ctrl = renv.controller(pos, vel, **_gains(cfg))
        action = (r_ctrl + noise * rng.normal(size=(n, 2))).astype(np.float32)
        garbage = rng.normal(size=(a, 2)).astype(np.float32)  # padded rows must be ignored
        garbage[:n] = action
        ctrl, s2, obs, rew, done, info = observe_act_step(
            _state(pos32, vel32, a, n, t), jnp.asarray(garbage), params
        )
        # Reference step from the very same float32 inputs.
        b0 = ref.boundary(pos, renv.verts)
        s = renv.area**0.5
        ok = (np.abs(b0.dist) > 1e-5 * s) & (b0.ambiguity > 1e-4 * s)
        # The unit vector d/|d| carries a float32 error of about ulp(p)/|d|.
        row_tol = 1e-4 + 1e-5 * renv.l_d * s / np.maximum(b0.dist, 1e-12)
        _assert_rows_close(np.asarray(ctrl)[:n][ok], r_ctrl[ok], row_tol[ok])
        np.testing.assert_array_equal(np.asarray(ctrl)[n:], 0.0)
        pos, vel, r_rew, r_phi_i, r_inside = renv.step(pos, vel, action.astype(np.float64))
        np.testing.assert_allclose(np.asarray(s2.pos)[:n], pos, rtol=0, atol=tol)
        np.testing.assert_allclose(np.asarray(s2.vel)[:n], vel, rtol=0, atol=tol)
        np.testing.assert_array_equal(np.asarray(s2.pos)[n:], 0.0)
        np.testing.assert_array_equal(np.asarray(s2.vel)[n:], 0.0)
        assert int(s2.t) == t + 1 and bool(done) == (t + 1 >= cfg.max_steps)
        assert np.all(np.linalg.norm(np.asarray(s2.vel), axis=1) <= float(params.v_max) * 1.0001)
        sure, _ = _compare_obs(obs, renv, pos, vel, a, tol)
        phi = float(info["phi"])
        assert abs(phi - r_phi_i.sum()) <= 1e-5 * (1 + r_phi_i.sum()), (t, phi, r_phi_i.sum())
        np.testing.assert_allclose(np.asarray(info["phi_i"])[:n], r_phi_i, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(info["phi_i"])[n:], 0.0)
        np.testing.assert_array_equal(np.asarray(info["inside"])[:n][sure], r_inside[sure])
        rew = np.asarray(rew)
        np.testing.assert_allclose(rew[:n][sure], r_rew[sure], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(rew[:n][~r_inside & sure], -m_expected, rtol=1e-6)
        np.testing.assert_array_equal(rew[n:], 0.0)
        n_inside += int(r_inside.sum())
        n_vclip += int(np.sum(np.linalg.norm(vel, axis=1) > 0.999 * renv.v_max))
    assert n_inside > 0 and n_inside < STEPS * n  # both reward branches were exercised
    if v_max is not None:
        assert n_vclip > 0  # the velocity bound was active


@pytest.mark.parametrize("name, n", [("square", 9), ("pentagon", 6), ("random", 8)])
def test_env_matches_reference_free_running(name, n):
    """Both run their own controller from the same start for 300 steps without re-syncing."""
    cfg, params, renv = _setup(_domain(name), n, 9)
    env, _, episode, reset, _ = _fns(cfg)
    state, _ = reset(jax.random.PRNGKey(n), params)
    j_pos, j_vel, _, j_rew, j_phi, _ = jax.tree.map(np.asarray, episode(state, params))
    pos = np.asarray(state.pos, np.float64)[:n]
    vel = np.zeros((n, 2))
    r_pos, r_phi, r_rew = [], [], []
    for _ in range(STEPS):
        pos, vel, rew, phi_i, _ = renv.step(pos, vel, renv.controller(pos, vel, **_gains(cfg)))
        r_pos.append(pos)
        r_phi.append(phi_i.sum())
        r_rew.append(rew)
    r_pos, r_phi, r_rew = np.array(r_pos), np.array(r_phi), np.array(r_rew)
    # float32 rounding grows along the trajectory (up to ~5e-3 seen near saddle points of
    # Phi); the per-step test above is the tight one.
    err = np.abs(j_pos[:, :n] - r_pos).max()
    assert err < 2e-2, f"positions drifted by {err}"
    np.testing.assert_allclose(j_phi, r_phi, rtol=1e-2, atol=1e-2)
    ret_j, ret_r = j_rew[:, :n].sum(), r_rew.sum()
    assert abs(ret_j - ret_r) <= 1e-4 * abs(ret_r), (ret_j, ret_r)
    assert r_phi[-1] < r_phi[0]  # the controller does cover


# ------------------------------------------------------------------------------------------
# Unit checks of dynamics, rewards and the sup constant
# ------------------------------------------------------------------------------------------


def test_dynamics_bounds_and_exact_update():
    cfg, params, renv = _setup(domains.square(), 4, 9, v_max=2.0, a_max=3.0)
    env, observe_act_step, *_ = _fns(cfg)
    pos = np.array([[0.0, 0], [1, 1], [-2, 3], [4, -1]])
    vel = np.array([[0.0, 0], [1.9, 0], [0, -1.0], [0.3, 0.4]])
    act = np.array([[10.0, 0], [3.0, 0], [0.5, 0.5], [0, 0]])  # |a| 10 > a_max = 3
    _, s2, *_ = observe_act_step(_state(pos, vel, 9, 4), jnp.asarray(_pad(act, 9)), params)
    p_ref, v_ref = ref.dynamics(pos, vel, act, cfg.dt, 2.0, cfg.a_max)
    np.testing.assert_allclose(np.asarray(s2.pos)[:4], p_ref, atol=1e-6)
    np.testing.assert_allclose(np.asarray(s2.vel)[:4], v_ref, atol=1e-6)
    np.testing.assert_allclose(v_ref[0], [0.3, 0.0])  # a clipped to 3
    np.testing.assert_allclose(np.linalg.norm(v_ref[1]), 2.0)  # v clipped to v_max
    # Unbounded case: the exact double integrator p + v dt + a dt^2 / 2.
    dt = cfg.dt
    np.testing.assert_allclose(p_ref[2], pos[2] + vel[2] * dt + 0.5 * act[2] * dt**2)
    np.testing.assert_allclose(p_ref[3], pos[3] + vel[3] * dt)


@pytest.mark.parametrize("reward", ["paper", "released"])
def test_reward_values(reward):
    n = 4
    # Same configs as the episode cases (one compilation each).
    cfg, params, renv = _setup(domains.square(), n, 9, reward=reward)
    env, observe_act_step, *_ = _fns(cfg)
    pos = np.array([[0.0, 0.0], [1.0, 0.5], [4.9, 0.0], [7.0, 0.0]])  # last one outside
    _, s2, _, rew, _, info = observe_act_step(
        _state(pos, np.zeros((n, 2)), 9, n), jnp.zeros((9, 2)), params
    )
    rew = np.asarray(rew)
    phi_i = ref.individual_potentials(pos, renv.verts, renv.l_d)
    if reward == "paper":
        m = 100.0 * (0.25 + 0.5 * (n - 1))
        np.testing.assert_allclose(float(params.outside_penalty), m, rtol=1e-6)
        np.testing.assert_allclose(rew[:n], [-phi_i[0], -phi_i[1], -phi_i[2], -m], rtol=1e-5)
    else:
        np.testing.assert_allclose(rew[:n], [*(-0.5 * phi_i[:3]), -20.0], rtol=1e-5)
    assert rew[0] < 0 and rew[1] < 0  # the first two overlap (|p1 - p0| < l_d = 5)
    np.testing.assert_array_equal(rew[n:], 0.0)
    np.testing.assert_allclose(float(info["phi"]), phi_i.sum(), rtol=1e-5)


def test_sup_potential_is_the_supremum_inside():
    rng = np.random.default_rng(0)
    for dom, n in [(domains.square(), 9), (domains.pentagon(), 6), (_domain("random"), 5)]:
        area = dom.area
        m = ref.sup_potential(area, n)
        assert np.isclose(sup_potential(area, n), m) and np.isclose(m, area * (0.25 + (n - 1) / 2))
        l_d = np.sqrt(area / n)
        v = dom.vertices
        # All agents at one boundary point: the limit of inside configurations.
        at_vertex = np.repeat(v[:1], n, axis=0)
        assert np.isclose(ref.total_potential(at_vertex, v, l_d), m)
        # Random inside configurations stay below it.
        lo, hi = v.min(0), v.max(0)
        for _ in range(20):
            p = rng.uniform(lo, hi, (4 * n, 2))
            p = p[ref.boundary(p, v).inside][:n]
            if len(p) == n:
                assert ref.total_potential(p, v, l_d) < m


# ------------------------------------------------------------------------------------------
# (2) The 3x3 grid in the 10x10 square is a zero of Phi; any 0.1 move breaks it
# ------------------------------------------------------------------------------------------


def _grid():
    return ref.square_grid(domains.square().vertices)


def _grid_and_moves():
    """The grid, then every agent moved by 0.1 in 16 directions: (1 + 9 * 16, 9, 2)."""
    g = _grid()
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    dirs = 0.1 * np.stack([np.cos(ang), np.sin(ang)], 1)
    moved = np.repeat(g[None, None], 9, 0).repeat(len(dirs), 1)  # (agent, dir, 9, 2)
    for i in range(9):
        moved[i, :, i] += dirs
    return np.concatenate([g[None], moved.reshape(-1, 9, 2)])


@jax.jit
def _batch_potential(pos, params):
    mask = jnp.ones(pos.shape[1], bool)
    return jax.vmap(lambda p: total_potential(p, mask, params))(pos)


def test_phi_zero_on_square_grid():
    cfg, params, renv = _setup(domains.square(), 9, 9)
    env, observe_act_step, *_ = _fns(cfg)
    g = _grid().astype(np.float32)
    np.testing.assert_allclose(float(params.l_d), 10 / 3, rtol=1e-7)
    phi = np.asarray(_batch_potential(jnp.asarray(_grid_and_moves(), jnp.float32), params))
    assert phi[0] == 0.0
    _, s2, obs, rew, _, info = observe_act_step(
        _state(g, np.zeros((9, 2)), 9, 9), jnp.zeros((9, 2)), params
    )
    assert float(info["phi"]) == 0.0
    np.testing.assert_array_equal(np.asarray(rew), 0.0)  # the maximal reward, all inside
    assert bool(np.all(np.asarray(info["inside"])))
    np.testing.assert_array_equal(np.asarray(s2.pos), g)
    assert ref.total_potential(_grid(), renv.verts, renv.l_d) < 1e-20


def test_phi_positive_after_any_small_move():
    cfg, params, renv = _setup(domains.square(), 9, 9)
    pts = _grid_and_moves()
    phi = np.asarray(_batch_potential(jnp.asarray(pts, jnp.float32), params))[1:]
    assert np.all(phi > 1e-4), phi.min()
    r_phi = np.array([ref.total_potential(p, renv.verts, renv.l_d) for p in pts[1:]])
    np.testing.assert_allclose(phi, r_phi, rtol=1e-4, atol=1e-6)


# ------------------------------------------------------------------------------------------
# (3) Padding invariance of the agent axis
# ------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_agent_padding_invariance():
    """Padding the agent axis (6 real agents in 9 or 16 slots) changes nothing for the real
    agents: the same start from the same key, and from every state of an episode the same
    controller action, and the same step, observation and reward for a random action. XLA may round one expression differently
    for arrays of 9 and of 16 agents (a fused multiply-add in one loop and not in the other), so
    the step is compared from the same states, to float32 rounding, and padded outputs are
    exactly zero."""
    n, k = 6, 5
    dom = _domain("random")
    starts, steps = {}, {}
    action = 2.0 * np.random.default_rng(0).normal(size=(STEPS, n, 2)).astype(np.float32)
    for a in (9, 16):
        cfg, params, _ = _setup(dom, n, a)
        _, _, episode, reset, _ = _fns(cfg)
        state, obs0 = reset(jax.random.PRNGKey(3), params)
        starts[a] = (np.asarray(state.pos), np.asarray(obs0.own))
        if a == 9:
            pos, vel = (np.asarray(x) for x in episode(state, params)[:2])  # (T, 9, 2)
        pad = lambda x, a=a: np.pad(x[:, :n], ((0, 0), (0, a - n), (0, 0)))
        states = EnvState(
            pos=pad(pos), vel=pad(vel), t=np.zeros(len(pos), np.int32),
            agent_mask=np.broadcast_to(np.arange(a) < n, (len(pos), a)),
        )  # fmt: skip
        fn = jax.jit(jax.vmap(_fns(cfg)[1], in_axes=(0, 0, None)))
        steps[a] = jax.tree.map(np.asarray, fn(states, jnp.asarray(pad(action)), params))
    np.testing.assert_array_equal(starts[9][0][:n], starts[16][0][:n])  # same key, same start
    np.testing.assert_array_equal(starts[9][1][:n], starts[16][1][:n])
    close = lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-5)
    (c9, s9, o9, r9, _, i9), (c16, s16, o16, r16, _, i16) = steps[9], steps[16]
    close(c9[:, :n], c16[:, :n])
    close(s9.pos[:, :n], s16.pos[:, :n])
    close(s9.vel[:, :n], s16.vel[:, :n])
    close(o9.own[:, :n], o16.own[:, :n])
    close(o9.others[:, :n, -k:], o16.others[:, :n, -k:])
    assert o9.others_mask[:, :n, -k:].all() and o16.others_mask[:, :n, -k:].all()
    assert not o9.others_mask[:, :n, :-k].any() and not o16.others_mask[:, :n, :-k].any()
    np.testing.assert_array_equal(o16.others[:, :n, :-k], 0.0)
    close(r9[:, :n], r16[:, :n])
    np.testing.assert_allclose(i9["phi"], i16["phi"], rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(i9["inside"][:, :n], i16["inside"][:, :n])
    np.testing.assert_array_equal(r16[:, n:], 0.0)
    np.testing.assert_array_equal(c16[:, n:], 0.0)
    np.testing.assert_array_equal(s16.pos[:, n:], 0.0)
    np.testing.assert_array_equal(o16.own[:, n:], 0.0)
    assert not o16.others_mask[:, n:].any()


def test_range_sensor_observation():
    """obs_rays = K appends K range readings to s^i and leaves the paper's 8 features alone;
    padded agents read zeros."""
    n, dom = 6, _domain("random")
    cfg0, params, _ = _setup(dom, n, 9)
    cfg = dataclasses.replace(cfg0, obs_rays=12, obs_ray_range=15.0)
    state, obs0 = CoverageEnv(cfg0).reset(jax.random.PRNGKey(1), params)
    obs = CoverageEnv(cfg).observe(state, params)
    own = np.asarray(obs.own)
    assert own.shape == (9, own_width(cfg)) == (9, 20)
    np.testing.assert_array_equal(own[:, :8], np.asarray(obs0.own))
    rays = np.asarray(geometry.ray_distances(params.polygon, state.pos, 12, 15.0))
    np.testing.assert_array_equal(own[:n, 8:], rays[:n])
    np.testing.assert_array_equal(own[n:], 0.0)
    assert (own[:n, 8:] > 0).all() and (own[:n, 8:] <= 15.0).all()


# ------------------------------------------------------------------------------------------
# (4) No retracing; (5) determinism
# ------------------------------------------------------------------------------------------


def test_step_traced_once():
    cfg = EnvConfig(max_agents=9)
    env = CoverageEnv(cfg)
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(state, action, params):
        return env.step(state, action, params)

    plist = [
        make_params(cfg, d.polygon(MV), n)
        for d, n in [(domains.square(), 9), (domains.pentagon(), 6), (_domain("random"), 5)]
    ]
    key = jax.random.PRNGKey(0)
    for params in plist:
        state, _ = _reset(9)(key, params)
        for t in range(30):
            a = jax.random.normal(jax.random.fold_in(key, t), (9, 2))
            state, *_ = step(state, a, params)
        assert int(state.t) == 30


def test_rollout_deterministic():
    cfg, params, _ = _setup(domains.pentagon(), 6, 9)
    run = _fns(cfg)[4]
    t1 = jax.tree.map(np.asarray, run(jax.random.PRNGKey(42), params))
    t2 = jax.tree.map(np.asarray, run(jax.random.PRNGKey(42), params))
    t3 = jax.tree.map(np.asarray, run(jax.random.PRNGKey(43), params))
    for x, y in zip(jax.tree.leaves(t1), jax.tree.leaves(t2), strict=True):
        np.testing.assert_array_equal(x, y)
    assert t1.phi.shape == (STEPS + 1,) and t1.pos.shape == (STEPS + 1, 9, 2)
    assert not np.array_equal(t1.pos[0], t3.pos[0])
    assert not np.array_equal(t1.phi, t3.phi)
    np.testing.assert_array_equal(t1.final_state.pos, t1.pos[-1])
    assert int(t1.final_state.t) == STEPS


@pytest.mark.slow
def test_rollout_from_a_given_start():
    """``rollout(start=...)`` replaces the start line and keeps the policy's keys: from
    env.reset's own start a noisy controller gives the default rollout's episode; from rest at
    the 3x3 grid of the square (Phi = 0, no controller force) the noiseless controller stays
    there for the whole episode.

    The two rollouts are different XLA programs, so they agree only to float32 rounding, and the
    noisy closed loop amplifies a last-bit difference: under the tests' compile flags the
    positions first differ by one ulp at step 13 and by at most 9.5e-5 m over the episode,
    against more than 1e-2 m for other policy keys. So: the same start exactly,
    the first 10 steps to 1e-5, the whole episode to 1e-3."""
    cfg, params, _ = _setup(domains.square(), 9, 9)
    env = _fns(cfg)[0]
    ctrl = controller.make_controller_policy(controller.ControllerConfig())

    def noisy(scale):
        return lambda k, obs, p: ctrl(k, obs, p) + scale * jax.random.normal(k, (9, 2))

    run = jax.jit(lambda k, p, c: rollout.rollout(env, noisy(c), k, p, True))
    run_from = jax.jit(lambda k, p, c, s: rollout.rollout(env, noisy(c), k, p, True, s))
    key = jax.random.PRNGKey(7)
    own_start, _ = env.reset(jax.random.split(key)[0], params)
    default, same = run(key, params, 1.0), run_from(key, params, 1.0, own_start)
    np.testing.assert_array_equal(np.asarray(default.pos[0]), np.asarray(same.pos[0]))
    head = lambda t: jax.tree.map(lambda x: x[:11] if x.ndim and x.shape[0] >= STEPS else x, t)
    chex.assert_trees_all_close(head(default), head(same), rtol=1e-5, atol=1e-5)
    chex.assert_trees_all_close(default, same, rtol=1e-3, atol=1e-3)
    other = run_from(jax.random.PRNGKey(8), params, 1.0, own_start)  # other policy keys
    assert float(jnp.max(jnp.abs(other.pos[-1] - default.pos[-1]))) > 1e-2
    grid = jnp.asarray(_grid(), jnp.float32)
    held = run_from(key, params, 0.0, env.reset_to(grid, params)[0])
    assert float(jnp.max(held.phi)) == 0.0
    np.testing.assert_array_equal(np.asarray(held.final_state.pos), np.asarray(grid))
    assert not np.array_equal(np.asarray(default.pos[0]), np.asarray(grid))


# ------------------------------------------------------------------------------------------
# (6) Bad parameters
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [0, -1, 10, 100])
def test_wrong_agent_count(n):
    cfg = EnvConfig(max_agents=9)
    with pytest.raises(ValueError, match="agent count"):
        make_params(cfg, domains.square().polygon(), n)


def test_fractional_agent_count_is_refused():
    with pytest.raises(ValueError, match="whole number"):
        make_params(EnvConfig(max_agents=9), domains.square().polygon(), 2.7)


def test_reset_to_takes_the_real_agents_rows_or_padded_rows():
    cfg = EnvConfig(max_agents=4)
    env, params = CoverageEnv(cfg), make_params(cfg, domains.square().polygon(MV), 3)
    pos = np.array([[0.0, 1.0], [2.0, -1.0], [-3.0, 0.5]], np.float32)
    vel = np.array([[0.1, 0.0], [0.0, 0.2], [0.0, 0.0]], np.float32)
    short, _ = env.reset_to(pos, params, vel)
    padded, _ = env.reset_to(np.pad(pos, ((0, 1), (0, 0))), params, np.pad(vel, ((0, 1), (0, 0))))
    chex.assert_trees_all_equal(short, padded)
    for bad, match in (
        (pos[:2], "pos has 2 rows, but the task has 3 agents"),
        (np.zeros((5, 2)), r"shape \(n, 2\)"),
        (np.zeros((3, 3)), r"shape \(n, 2\)"),
    ):
        with pytest.raises(ValueError, match=match):
            env.reset_to(bad, params)
    with pytest.raises(ValueError, match="vel has 2 rows"):
        env.reset_to(pos, params, vel[:2])


def test_domains_compare_by_name_and_vertices():
    assert domains.square() == domains.square() and domains.square() in domains.train_domains()
    assert hash(domains.square()) == hash(domains.square())
    assert domains.square() != domains.square(8.0)
    renamed = domains.Domain("other", domains.square().vertices)
    assert renamed != domains.square() and len({renamed, domains.square(), domains.square()}) == 2


def test_bad_bounds_in_make_params():
    cfg = EnvConfig()
    for kw in ({"v_max": 0.0}, {"a_max": -1.0}, {"v_max": float("nan")}):
        with pytest.raises(ValueError, match="v_max and a_max"):
            make_params(cfg, domains.square().polygon(), 4, **kw)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"max_agents": 1}, "max_agents"),
        ({"max_agents": 0}, "max_agents"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.1}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"max_steps": 0}, "max_steps"),
        ({"a_max": 0.0}, "a_max"),
        ({"v_max": -1.0}, "v_max"),
        ({"reward": "dense"}, "reward"),
        ({"obs_rays": -1}, "obs_rays"),
        ({"obs_ray_range": 0.0}, "obs_ray_range"),
        ({"obs_ray_range": float("inf")}, "obs_ray_range"),  # a missed ray would read inf
    ],
)
def test_bad_env_config(kw, match):
    with pytest.raises(ValueError, match=match):
        EnvConfig(**kw)


def test_bad_controller_config_and_random_area():
    with pytest.raises(ValueError, match="noise"):
        controller.ControllerConfig(noise=-0.1)
    for area in (0.0, -5.0, float("nan")):
        with pytest.raises(ValueError, match="positive, finite area"):
            domains.random_polygon(1, area=area)


def test_unbounded_dynamics_have_finite_gradients():
    """v_max = a_max = inf (no bound, as in the released code): clip_norm is the identity and
    its gradient is too, not NaN from inf / |x|^2 in the branch it does not take."""
    x = jnp.array([[3.0, -4.0], [0.0, 0.0]])
    jac = jax.jacobian(lambda y: clip_norm(y, jnp.inf))(x)
    np.testing.assert_array_equal(np.asarray(clip_norm(x, jnp.inf)), np.asarray(x))
    np.testing.assert_array_equal(np.asarray(jac).reshape(4, 4), np.eye(4))
    np.testing.assert_allclose(  # a finite bound still clips: |(3, -4)| = 5 -> 1
        np.asarray(clip_norm(x, 1.0)), [[0.6, -0.8], [0.0, 0.0]], rtol=1e-6
    )


# ------------------------------------------------------------------------------------------
# (7) Initial condition
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, n", [("square", 9), ("pentagon", 5), ("random", 7)])
def test_initial_condition_exact_line(name, n):
    """Without jitter: one straight line, at rest, 5..9 below the lowest vertex, centred on
    the domain's x-range, spacing l_d - 1 + 2r with the r that sets the height."""
    dom = _domain(name)
    cfg, params, renv = _setup(dom, n, 9, init_jitter=0.0)
    reset = _fns(cfg)[3]
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    states, obs = _stack([reset(k, params) for k in keys])
    pos = np.asarray(states.pos, np.float64)
    np.testing.assert_array_equal(np.asarray(states.vel), 0.0)
    np.testing.assert_array_equal(pos[:, n:], 0.0)
    assert np.all(np.asarray(states.t) == 0)
    v = renv.verts
    y = pos[:, :n, 1]
    np.testing.assert_allclose(y, y[:, :1].repeat(n, 1), atol=1e-5)
    gap = v[:, 1].min() - y[:, 0]
    assert np.all(gap >= 5.0 - 1e-5) and np.all(gap <= 9.0 + 1e-5)
    r = (gap - 5.0) / 4.0
    assert r.min() < 0.2 and r.max() > 0.8  # r is drawn over [0, 1)
    dx = np.diff(pos[:, :n, 0], axis=1)
    np.testing.assert_allclose(dx, (renv.l_d - 1 + 2 * r)[:, None].repeat(n - 1, 1), atol=1e-4)
    centre = 0.5 * (v[:, 0].min() + v[:, 0].max())
    np.testing.assert_allclose(pos[:, :n, 0].mean(1), centre, atol=1e-4)
    # Everyone starts outside, so the first observation says so.
    np.testing.assert_array_equal(np.asarray(obs.own)[:, :n, 7], 1.0)


def test_initial_condition_with_jitter():
    dom = domains.square()
    n = 9
    cfg, params, renv = _setup(dom, n, 9)  # default init_jitter = 0.1
    reset = _fns(cfg)[3]
    keys = jax.random.split(jax.random.PRNGKey(1), 96)
    states, _ = _stack([reset(k, params) for k in keys])
    pos = np.asarray(states.pos, np.float64)[:, :n]
    np.testing.assert_array_equal(np.asarray(states.vel), 0.0)
    # Fit x = cx + (k - (n-1)/2) * spacing per episode; residuals are the jitter.
    k = np.arange(n) - (n - 1) / 2
    spacing = (pos[:, :, 0] * k).sum(1) / (k * k).sum()
    r_from_spacing = (spacing - renv.l_d + 1) / 2
    r_from_height = (-5.0 - 5.0 - pos[:, :, 1].mean(1)) / 4.0
    np.testing.assert_allclose(r_from_spacing, r_from_height, atol=0.1)
    assert np.all((r_from_spacing > -0.05) & (r_from_spacing < 1.05))
    res = np.concatenate(
        [
            (pos[:, :, 0] - spacing[:, None] * k).ravel(),
            (pos[:, :, 1] - pos[:, :, 1].mean(1, keepdims=True)).ravel(),
        ]
    )
    assert 0.07 < res.std() < 0.13  # jitter std 0.1, a "slight offset" from the line
    assert np.all(pos[:, :, 1] < -5.0 - 4.0)  # well below the bottom edge
    # Adjacent agents never collide at the start.
    assert np.all(np.diff(pos[:, :, 0], axis=1) > renv.l_d - 1 - 0.8)


# ------------------------------------------------------------------------------------------
# (8) Success and convergence time
# ------------------------------------------------------------------------------------------


def test_success_and_time():
    th, dt = metrics.PHI_THRESHOLD, 0.1
    t = 301
    never = np.full(t, 1.0)
    dips = np.full(t, 1.0)
    dips[100:150] = 0.01  # dips below, returns above, ends above
    late = np.full(t, 1.0)
    late[50:60] = 0.0
    late[200:] = 0.1  # dips once, then below from step 200 to the end
    from_t0 = np.full(t, 1.0)
    from_t0[123:] = th - 1e-3
    start = np.full(t, 0.01)
    at_threshold = np.full(t, th)  # "below" is strict
    last_only = np.full(t, 1.0)
    last_only[-1] = 0.0  # below only at t = 30 s: not "before 30 s"
    last_two = np.full(t, 1.0)
    last_two[-2:] = 0.0  # below from t = 29.9 s to the end
    nan_mid = np.full(t, 0.0)
    nan_mid[10] = np.nan  # NaN counts as above
    curves = np.stack(
        [never, dips, late, from_t0, start, at_threshold, last_only, nan_mid, last_two, never]
    )
    ok, time = metrics.success_and_time(jnp.asarray(curves), dt)
    ok, time = np.asarray(ok), np.asarray(time)
    np.testing.assert_array_equal(
        ok, [False, False, True, True, True, False, False, True, True, False]
    )
    assert np.isnan(time[[0, 1, 5, 6, 9]]).all()
    np.testing.assert_allclose(time[[2, 3, 4, 7, 8]], [20.0, 12.3, 0.0, 1.1, 29.9], atol=1e-5)
    # Batched leading axes and a custom threshold.
    ok2, time2 = metrics.success_and_time(jnp.asarray(curves.reshape(2, 5, t)), dt, threshold=0.5)
    assert ok2.shape == (2, 5) and time2.shape == (2, 5)
    np.testing.assert_array_equal(
        np.asarray(ok2).ravel(), [False, False, True, True, True, True, False, True, True, False]
    )
    # On a real controller rollout the metric is consistent with the Phi curve.
    cfg, params, _ = _setup(domains.square(), 9, 9)
    traj = _fns(cfg)[4](jax.random.PRNGKey(0), params)
    phi = np.asarray(traj.phi)
    s, tc = metrics.success_and_time(traj.phi, cfg.dt)
    if bool(s):
        k0 = int(round(float(tc) / cfg.dt))
        assert np.all(phi[k0:] < th) and (k0 == 0 or phi[k0 - 1] >= th)
    else:
        assert phi[-1] >= th or phi[-2] >= th
