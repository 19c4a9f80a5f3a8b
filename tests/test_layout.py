"""Lloyd layouts (jaxcover.layout): the plan, the planned policy in rollouts, and eval.py --layout."""

from __future__ import annotations

import dataclasses
import json
import re

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref

from jaxcover import domains, layout, tasks
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig, make_params
from jaxcover.evalcli import main
from jaxcover.rollout import rollout, start_state

CFG = layout.LayoutConfig()


def _line(n, y=-7.0):
    return np.stack([np.linspace(-1.0, 1.0, n), np.full(n, y)], axis=-1).astype(np.float32)


def test_plan_of_nine_in_the_square_is_the_grid_and_ignores_padding():
    """From a line outside the square the layout is the 3x3 grid (an exact l_d-subcover, Phi = 0),
    one target per cell; padded agent slots change nothing and keep their own positions."""
    sq = domains.square()
    grid = ref.square_grid(sq.vertices)
    plans = []
    for max_agents in (9, 12):
        params = make_params(EnvConfig(max_agents=max_agents), sq.polygon(), 9)
        pos = np.zeros((max_agents, 2), np.float32)
        pos[:9] = _line(9)
        pos[9:] = 50.0  # padded slots, far away: must not own any cell
        mask = jnp.arange(max_agents) < 9
        plan = jax.jit(layout.make_plan, static_argnums=3)(jnp.asarray(pos), mask, params, CFG)
        chex.assert_shape(plan.targets, (max_agents, 2))
        t = np.asarray(plan.targets)
        np.testing.assert_array_equal(t[9:], pos[9:])
        plans.append((t[:9], float(plan.phi), bool(plan.usable)))
    for t, phi, usable in plans:
        assert usable and phi < 1e-4, phi
        d = np.linalg.norm(t[:, None, :] - grid[None], axis=-1)
        assert sorted(np.argmin(d, axis=1)) == list(range(9)) and d.min(axis=1).max() < 0.05
    np.testing.assert_allclose(plans[0][0], plans[1][0], atol=1e-5)


def test_lloyd_matches_a_numpy_lloyd_on_a_nonconvex_polygon():
    """layout.lloyd's cells (a running nearest-agent minimum) against a plain NumPy Lloyd (full
    distance matrix, argmin, weighted centroids, an empty cell to its nearest inside point),
    on an L-shaped lattice with one generator far outside (an empty cell) and one padded slot."""
    verts = np.array([[0, 0], [4, 0], [4, 2], [2, 2], [2, 4], [0, 4]], np.float32)
    u = (np.arange(16, dtype=np.float32) + 0.5) / 16 * 4
    pts = np.stack(np.meshgrid(u, u), axis=-1).reshape(-1, 2)
    w = np.array([ref.crossing_number_inside(p, verts) for p in pts], np.float32)
    rng = np.random.default_rng(0)
    pos = rng.uniform(0.2, 3.8, (6, 2)).astype(np.float32)
    pos[4] = [30.0, 30.0]  # owns no inside point: jumps to the nearest one
    mask = np.array([True] * 5 + [False])

    def np_lloyd(p, iters):
        p = p.copy()
        for _ in range(iters):
            d2 = ((pts[:, None] - p[None]) ** 2).sum(-1)
            d2[:, ~mask] = np.inf
            owner = np.argmin(d2, axis=1)
            new = p.copy()
            for a in np.flatnonzero(mask):
                wa = w * (owner == a)
                if wa.sum() > 0:
                    new[a] = (wa[:, None] * pts).sum(0) / wa.sum()
                else:
                    new[a] = pts[np.argmin(np.where(w > 0, d2[:, a], np.inf))]
            p = new
        return p

    for iters in (1, 3):
        got = layout.lloyd(jnp.asarray(pos), jnp.asarray(mask), pts, w, iters)
        np.testing.assert_allclose(np.asarray(got), np_lloyd(pos, iters), atol=1e-4)
    assert np.allclose(np.asarray(got)[5], pos[5])  # the padded slot stays


@pytest.mark.slow
def test_plan_is_unusable_where_no_subcover_exists():
    """Five agents in the square admit no l_d-subcover (min Phi 0.423): the plan says so."""
    sq = domains.square()
    params = make_params(EnvConfig(max_agents=5), sq.polygon(), 5)
    plan = layout.make_plan(jnp.asarray(_line(5)), jnp.ones(5, bool), params, CFG)
    assert not bool(plan.usable) and float(plan.phi) > 0.4


@pytest.mark.slow
def test_restarts_keep_the_lowest_layout():
    """select="lowest", restarts = 4 plans from four offset draws (the first is restarts = 1's) and keeps the lowest
    Phi: never above the single plan, and lower on some heptagon/7 start lines (where a single
    layout often puts all seven agents on the ring)."""
    hep = domains.heptagon()
    env = CoverageEnv(EnvConfig(max_agents=7))
    params = make_params(env.config, hep.polygon(), 7)
    pos = jax.vmap(lambda k: env.reset(k, params)[0].pos)(
        jax.random.split(jax.random.PRNGKey(0), 8)
    )
    mask = jnp.ones(7, bool)

    def phis(restarts):
        cfg = layout.LayoutConfig(restarts=restarts, select="lowest")
        return np.asarray(jax.vmap(lambda p: layout.make_plan(p, mask, params, cfg).phi)(pos))

    one, four = phis(1), phis(4)
    assert np.all(four <= one + 1e-6), (one, four)
    assert np.any(four < one - 1e-2), (one, four)


# a small planner (cheap to compile) whose plans are usable on some start lines and not others
SMALL = layout.LayoutConfig(grid=16, lloyd_iters=8, descent_steps=40, restarts=4)


def _starts(n=7, episodes=12, max_steps=300):
    """eval-like start lines at n over the heptagon and two training polygons."""
    env = CoverageEnv(EnvConfig(max_agents=n, max_steps=max_steps))
    doms = [domains.heptagon(), *domains.load_domains("train")[-2:]]
    params = tasks.params_for(env.config, [(doms[i % 3], n) for i in range(episodes)])
    keys = jax.random.split(jax.random.PRNGKey(5), episodes)
    state = jax.vmap(lambda k, p: start_state(env, k, p))(keys, params)
    return env, keys, params, state


def _assert_same_assigned_layouts(got, want, pos0, use, atol=1e-3):
    """Usable plans' targets equal to ``atol``; or, where rounding sent the swap search to
    another local optimum (plan_batch's docstring), the same layout points in another order at
    nearly the same assignment cost (sum of |p - t|^4)."""
    g, w, p = (np.asarray(x)[use] for x in (got.targets, want.targets, pos0))
    for gi, wi, pi in zip(g, w, p, strict=True):
        if np.allclose(gi, wi, atol=atol):
            continue
        d = np.linalg.norm(gi[:, None] - wi[None], axis=-1)
        assert np.all(d.min(axis=1) < atol) and len(set(d.argmin(axis=1))) == len(gi), d
        cost = lambda t, pi=pi: np.sum(np.sum((t - pi) ** 2, axis=-1) ** 2)
        np.testing.assert_allclose(cost(gi), cost(wi), rtol=1e-3)


@pytest.mark.parametrize(
    "select",
    [pytest.param("first", marks=pytest.mark.slow), "lowest"],  # "first": ~16 s
)
@pytest.mark.slow
def test_plan_batch_equals_make_plan_per_episode(select):
    """layout.plan_batch (host-side chunks of (episode, restart) lanes for "first", one vmapped
    program for "lowest") makes the plans that make_plan makes for one episode at a time,
    whatever the chunk: tiny chunks pad and draw ahead several restarts per episode, a large one
    does not."""
    cfg = dataclasses.replace(SMALL, select=select)
    _, _, params, st = _starts()
    one = jax.jit(lambda s, p: layout.make_plan(s.pos, s.agent_mask, p, cfg))
    per = [one(*jax.tree.map(lambda x, i=i: x[i], (st, params))) for i in range(len(st.pos))]
    want = jax.tree.map(lambda *xs: np.stack(xs), *per)
    assert 0 < float(np.mean(want.usable)) < 1  # both kinds of episode
    use = np.asarray(want.usable)
    for chunk in (5, 64):
        got = layout.plan_batch(st.pos, st.agent_mask, params, cfg, chunk=chunk)
        np.testing.assert_array_equal(np.asarray(got.usable), use)
        # the same draws; batch shapes round differently, which Lloyd amplifies most in the
        # layouts that are no subcover (unusable: their targets are never followed)
        gphi, wphi = np.asarray(got.phi), np.asarray(want.phi)
        np.testing.assert_allclose(gphi[use], wphi[use], atol=1e-4)
        np.testing.assert_allclose(gphi[~use], wphi[~use], rtol=1e-2)
        _assert_same_assigned_layouts(got, want, st.pos, use)
    with pytest.raises(ValueError, match="chunk >= 1"):
        layout.plan_batch(st.pos, st.agent_mask, params, cfg, chunk=0)


@pytest.mark.slow
def test_first_usable_restart_is_kept_and_usability_does_not_depend_on_select():
    """select="first" keeps the first restart in draw order whose Phi is below 0.15 less the
    margin (each draw recomputed alone by plan_restart), or the lowest Phi if none is; "lowest"
    is usable on the same episodes, never at a higher Phi."""
    _, _, params, st = _starts()
    per = np.stack(
        [
            np.asarray(
                jax.vmap(lambda s, p, k=k: layout.plan_restart(s.pos, s.agent_mask, p, SMALL, k))(
                    st, params
                )[1]
            )
            for k in range(SMALL.restarts)
        ],
        axis=1,
    )
    ok = per < 0.15 - SMALL.margin
    want = np.where(ok.any(1), per[np.arange(len(per)), np.argmax(ok, 1)], per.min(1))
    first = layout.plan_batch(st.pos, st.agent_mask, params, SMALL)
    low = layout.plan_batch(
        st.pos, st.agent_mask, params, dataclasses.replace(SMALL, select="lowest")
    )
    fphi, use = np.asarray(first.phi), ok.any(1)
    np.testing.assert_allclose(fphi[use], want[use], atol=1e-4)
    np.testing.assert_allclose(fphi[~use], want[~use], rtol=1e-2)  # rounding, as above
    np.testing.assert_array_equal(np.asarray(first.usable), ok.any(1))
    np.testing.assert_array_equal(np.asarray(first.restart)[use], np.argmax(ok, 1)[use])
    np.testing.assert_array_equal(np.asarray(low.restart)[use], np.argmin(per, 1)[use])
    np.testing.assert_array_equal(np.asarray(low.usable), ok.any(1))
    # "lowest" plans in one vmapped make_plan, "first" in lanes: other rounding (as above)
    lphi = np.asarray(low.phi)
    assert np.all(lphi[use] <= fphi[use] + 1e-4)
    np.testing.assert_allclose(lphi[~use], fphi[~use], rtol=1e-2)  # both: the lowest of all
    assert np.any(ok.sum(1) > 1) and np.any(np.argmax(ok, 1)[ok.any(1)] > 0)  # a real choice


@pytest.mark.slow
def test_a_margin_makes_usability_stricter():
    """LayoutConfig.margin: a plan is usable below 0.15 - margin; with a wide margin fewer
    episodes are, each of them below the stricter level (more restarts drawn for the rest)."""
    _, _, params, st = _starts()
    plain = layout.plan_batch(st.pos, st.agent_mask, params, SMALL)
    strict_cfg = dataclasses.replace(SMALL, margin=0.125)
    strict = layout.plan_batch(st.pos, st.agent_mask, params, strict_cfg)
    u0, u1 = np.asarray(plain.usable), np.asarray(strict.usable)
    assert strict_cfg.usable_below == pytest.approx(0.025)
    assert np.all(u1 <= u0) and u1.sum() < u0.sum()
    assert np.all(np.asarray(strict.phi)[u1] < 0.025)
    with pytest.raises(ValueError, match="margin, settle >= 0"):
        layout.LayoutConfig(margin=-0.01)


@pytest.mark.slow  # ~22 s: compiles the planned evaluation path and the generic rollout
def test_planned_episode_fn_equals_the_vmapped_rollout():
    """evaluation's host-side path for a planned policy (plans first; then the tracking law
    alone where the plan is usable and the wrapped policy elsewhere) gives the Phi curves of
    rollout() vmapped over the same keys, where every episode plans and runs both."""
    from jaxcover import evaluation as EV
    from jaxcover.networks import NetworkConfig, init_networks, make_actor_policy

    env, keys, params, _ = _starts(max_steps=25)
    net = NetworkConfig(lstm_hidden=8, lstm_embed=8, actor_hidden=(8,), residual=True)
    pa, _ = init_networks(net, jax.random.PRNGKey(0), 7)
    actor = make_actor_policy(net, pa, True, ControllerConfig())
    pol = layout.PlannedPolicy("switch", SMALL, policy=actor)
    key = jax.random.PRNGKey(5)  # _starts' keys are split(key)
    phi, lb, stats = EV.make_episode_fn(env, pol)(key, params)
    want = jax.jit(jax.vmap(lambda k, p: rollout(env, pol, k, p).phi))(keys, params)
    chex.assert_shape(phi, (12, 26))
    chex.assert_shape(lb, (12, 2))
    # the plans' statistics: usable where vmap(init_plan) is, restarts drawn up to the kept one
    st = jax.vmap(lambda k, p: start_state(env, k, p))(keys, params)
    plans = jax.vmap(pol.init_plan)(st, params)
    use = np.asarray(plans.usable)
    assert 0 < use.mean() < 1
    np.testing.assert_array_equal(stats["plan_usable"], use)
    draws = np.where(use, np.asarray(plans.restart) + 1, SMALL.restarts)
    np.testing.assert_array_equal(stats["plan_draws"], draws)
    np.testing.assert_allclose(phi, np.asarray(want), rtol=1e-4, atol=1e-4)


@pytest.mark.slow
def test_planned_controller_tracks_its_layout_in_a_rollout():
    """rollout() makes the plan at the start; 'switch' on the controller drives 9 agents to the
    grid and holds it (Phi ~ 0 at the end, agents on their targets and nearly at rest)."""
    sq = domains.square()
    env = CoverageEnv(EnvConfig(max_agents=9))
    params = make_params(env.config, sq.polygon(), 9)
    ctrl = make_controller_policy(ControllerConfig())
    planned = layout.PlannedPolicy("switch", CFG, policy=ctrl)
    tr = jax.jit(lambda k: rollout(env, planned, k, params))(jax.random.PRNGKey(3))
    assert float(tr.phi[-1]) < 1e-3, float(tr.phi[-1])
    grid = ref.square_grid(sq.vertices)
    end = np.asarray(tr.final_state.pos)
    assert np.linalg.norm(end[:, None] - grid[None], axis=-1).min(axis=1).max() < 0.05
    # at rest: the settle profile (LayoutConfig.settle) ends the sqrt profile's chatter
    assert float(jnp.abs(tr.final_state.vel).max()) < 1e-3


def test_settle_profile_removes_the_tracking_chatter():
    """planner.tracking_action on the env's sampled double integrator (dt = 0.1 s, a_max = v_max
    = 2): the sqrt braking profile alone ends in a limit cycle of millimetres around the
    target; with LayoutConfig's settle profile the agent comes to rest on it, no later."""
    from jaxcover.planner import tracking_action

    env = CoverageEnv(EnvConfig(max_agents=2))
    params = make_params(env.config, domains.square().polygon(), 2)
    mask = jnp.ones(2, bool)
    target = jnp.array([[5.0, 0.3], [-3.0, -1.0]])

    def run(settle):
        def body(pv, _):
            p, v = pv
            a, _ = tracking_action(target - p, v, 2.0, 2.0, CFG.gain, CFG.alpha, settle)
            p, v = env.dynamics(p, v, a, mask, params)
            return (p, v), jnp.linalg.norm(target - p, axis=-1)

        (_, v), err = jax.lax.scan(body, (jnp.zeros((2, 2)), jnp.zeros((2, 2))), None, 300)
        err = np.asarray(err)
        return err[-100:].max(), float(jnp.abs(v).max()), int(np.argmax(err.max(1) < 0.01))

    chatter, v0, t0 = run(0.0)
    still, v1, t1 = run(CFG.settle)
    assert CFG.settle > 0 and chatter > 1e-3 and v0 > 1e-2, (chatter, v0)
    assert still < 1e-5 and v1 < 1e-5, (still, v1)
    assert t1 <= t0 + 1, (t0, t1)  # within 1 cm no more than a step later


def test_planned_policy_checks_its_arguments():
    ctrl = make_controller_policy(ControllerConfig())
    with pytest.raises(ValueError, match="unknown plan mode"):
        layout.PlannedPolicy("track", CFG, policy=ctrl)
    with pytest.raises(ValueError, match="'observe' an actor"):
        layout.PlannedPolicy("observe", CFG, policy=ctrl)
    with pytest.raises(ValueError, match="lloyd_iters"):
        layout.LayoutConfig(lloyd_iters=0)
    with pytest.raises(ValueError, match="restarts"):
        layout.LayoutConfig(restarts=0)


def test_layout_section_of_the_config_reads_fields_and_names_bad_ones():
    """The config's layout section (TrainConfig.layout, layout.LayoutConfig): defaults, set
    fields, and bad values named."""
    from jaxcover.config import ConfigError, TrainConfig, load_config

    assert TrainConfig().layout == layout.LayoutConfig()
    cfg = load_config(None, ["layout.grid=64", "layout.lloyd_iters=60", "layout.jitter=0.1"])
    assert (cfg.layout.grid, cfg.layout.lloyd_iters, cfg.layout.jitter) == (64, 60, 0.1)
    assert cfg.layout.restarts == layout.LayoutConfig().restarts  # not named: the default
    for override, match in (
        ("layout.grids=64", "unknown config key 'layout.grids'"),
        ("layout.grid=6.5", "'layout.grid' must be an integer"),
        ("layout.restarts=0", "restarts >= 1"),
        ("layout.select=best", "select must be one of"),
        ("layout.margin=.nan", "'layout.margin' must be a finite number"),
    ):
        with pytest.raises(ConfigError, match=re.escape(match)):
            load_config(None, [override])
    assert load_config(None, ["layout.select=lowest"]).layout.select == "lowest"
    # a NaN margin or lr made every plan unusable and the hybrid its fallback, silently
    for name in ("margin", "lr", "jitter", "gain"):
        with pytest.raises(ValueError, match=f"\\['{name}'\\] must be finite"):
            layout.LayoutConfig(**{name: float("nan")})


@pytest.mark.slow
def test_eval_cli_layout_switch_on_the_controller(tmp_path, capsys):
    """eval.py --policy controller --layout switch: a "policy" row (the controller on its Lloyd
    layouts) beside the plain controller; 9 agents in the square are all covered."""
    out_json = tmp_path / "r.json"
    argv = ["--policy", "controller", "--layout", "switch", "--episodes", "4", "--agents", "9"]
    argv += ["--domains", "square", "--no-figures", "--out", str(tmp_path / "o")]
    main([*argv, "--json", str(out_json)])
    data = json.loads(out_json.read_text())
    rows = {r["method"]: r for r in data["rows"]}
    assert set(rows) == {"policy", "controller"} and data["layout"] == "switch"
    assert data["layout_config"] == dataclasses.asdict(layout.LayoutConfig())
    assert rows["policy"]["success_rate"] == 1.0
    # every start line's layout is the 3x3 grid: usable, the tracking law ran every episode
    assert rows["policy"]["plan_usable_rate"] == 1.0 and rows["policy"]["plan_draws_mean"] >= 1
    assert rows["policy"]["per_domain"]["square"]["plan_usable_rate"] == 1.0
    assert "plan_usable_rate" not in rows["controller"]
    assert (
        "policy: usable plans (restarts drawn per episode): n=9 100.0%" in capsys.readouterr().out
    )
    table = (tmp_path / "o" / "table.md").read_text()
    assert "policy: usable plans (restarts drawn per episode): n=9 100.0%" in table
    header, *lines = (tmp_path / "o" / "results.csv").read_text().splitlines()
    col = header.split(",").index("plan_usable_rate")
    assert [ln.split(",")[col] for ln in lines] == ["1.0", "nan"]
    with pytest.raises(SystemExit):  # argparse: invalid choice
        main(["--policy", "controller", "--layout", "base", "--no-figures"])
    with pytest.raises(SystemExit, match="not the planner"):
        main(["--policy", "planner", "--layout", "switch", "--no-figures"])
