"""The separation layer (jaxcover.safety): inactive far apart, keeps colliding agents apart."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcover import domains, layout
from jaxcover import safety as S
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig, make_params
from jaxcover.evalcli import main
from jaxcover.rollout import rollout

ENV = CoverageEnv(EnvConfig(max_agents=4, max_steps=80))
PARAMS = make_params(ENV.config, domains.square().polygon(), n_agents=3)
DT = ENV.config.dt


def _charge(key, obs, params):
    """Agents 0 and 1 accelerate at a_max straight at each other; the rest stand still."""
    p = obs.own[:, 0:2]
    d = p[1] - p[0]
    u = d / jnp.linalg.norm(d)
    return jnp.zeros_like(p).at[0].set(params.a_max * u).at[1].set(-params.a_max * u)


def _run(policy, pos):
    pos = np.zeros((4, 2), np.float32) + np.pad(pos, ((0, 4 - len(pos)), (0, 0)))  # padded slot
    start, _ = ENV.reset_to(jnp.asarray(pos), PARAMS)
    traj = rollout(ENV, policy, jax.random.PRNGKey(0), PARAMS, start=start, motion=True)
    return traj.motion


@pytest.mark.slow
def test_head_on_agents_are_kept_apart():
    """Two agents charging at each other from 8 m pass through one another unprotected; under
    the layer the closest approach stays near D, the bystander far away is untouched."""
    pos = [[-4.0, 0.0], [4.0, 0.0], [0.0, 4.0]]
    assert float(_run(_charge, pos).min_separation) < 0.2
    for d in (0.3, 0.5, 1.0):
        m = _run(S.with_avoidance(_charge, d, DT), pos)
        assert 0.8 * d < float(m.min_separation) < 1.6 * d, d


@pytest.mark.slow
def test_layer_changes_nothing_where_agents_are_apart():
    """Beyond 1.5 D plus the stopping gap the override's weight is exactly 0, so the action is
    the policy's bit for bit; within it the two agents of a pair get opposite overrides."""
    _, obs = ENV.reset_to(jnp.asarray([[-3.0, 0.0], [3.0, 0.0], [0.0, 4.0], [0, 0]]), PARAMS)
    pol = make_controller_policy()
    key = jax.random.PRNGKey(1)
    a = pol(key, obs, PARAMS)
    np.testing.assert_array_equal(S.with_avoidance(pol, 0.5, DT)(key, obs, PARAMS), a)
    # D = 0 is off, also traced (a sweep's level), even with agents on top of each other
    _, near = ENV.reset_to(jnp.asarray([[0.0, 0.0], [0.01, 0.0], [0.0, 4.0], [0, 0]]), PARAMS)
    off = jax.jit(lambda d: S.with_avoidance(pol, d, DT)(key, near, PARAMS))
    np.testing.assert_array_equal(off(0.0), pol(key, near, PARAMS))
    assert not np.allclose(off(0.5), pol(key, near, PARAMS))

    pos = jnp.asarray([[0.0, 0.0], [0.4, 0.0], [0.0, 5.0], [0.0, 0.0]])
    vel = jnp.asarray([[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    mask = jnp.asarray([True, True, True, False])
    lam, a_safe = S.separation_override(pos, vel, mask, 0.5, 2.0, DT)
    np.testing.assert_allclose(np.asarray(lam), [1.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(a_safe[0]), [-2.0, 0.0], atol=1e-6)  # away from 1
    np.testing.assert_allclose(np.asarray(a_safe[1]), [2.0, 0.0], atol=1e-6)
    # closing speed widens the zone: at rest 0.9 m apart is outside 1.5 D = 0.75 m, closing at
    # 2 m/s (gap 0.5 + 0.2 m) it is inside
    pos = jnp.asarray([[0.0, 0.0], [0.9, 0.0], [0.0, 5.0], [0.0, 0.0]])
    assert float(S.separation_override(pos, 0 * vel, mask, 0.5, 2.0, DT)[0][0]) == 0.0
    assert float(S.separation_override(pos, vel, mask, 0.5, 2.0, DT)[0][0]) > 0.0


def test_planned_policy_parts_are_wrapped():
    """A planned policy keeps its plans; its tracking law and fallback get the layer too."""
    cfg = layout.LayoutConfig(grid=16, lloyd_iters=4, descent_steps=10, restarts=1)
    hybrid = layout.PlannedPolicy("switch", cfg, policy=_charge)
    safe = S.with_avoidance(hybrid, 0.5, DT)
    assert isinstance(safe, layout.WrappedPlanned) and safe.make_plans == hybrid.make_plans
    pos = [[-4.0, 0.0], [4.0, 0.0], [0.0, 4.0]]
    assert float(_run(safe.policy, pos).min_separation) > 0.4  # the fallback is protected
    assert float(_run(hybrid.policy, pos).min_separation) < 0.2


@pytest.mark.slow
def test_parse_and_cli(tmp_path, capsys):
    assert S.parse_avoid("0.5") == S.AvoidConfig(0.5) and not S.AvoidConfig()
    for bad in ("x", "-1", "inf", "0.5:2"):
        with pytest.raises(ValueError, match="avoid"):
            S.parse_avoid(bad)
        with pytest.raises(SystemExit):
            main(["--policy", "controller", "--avoid", bad, "--no-figures"])
    out = tmp_path / "r.json"
    args = ["--policy", "controller", "--episodes", "2", "--agents", "9", "--domains", "square"]
    main(
        [*args, "--avoid", "0.5", "--no-figures", "--out", str(tmp_path / "o"), "--json", str(out)]
    )
    data = json.loads(out.read_text())
    assert data["avoid"] == {"distance": 0.5}
    assert (
        (tmp_path / "o" / "table.md")
        .read_text()
        .startswith("Every method with a separation layer defending 0.5 m (jaxcover.safety).")
    )
    assert data["rows"][0]["min_separation_min"] > 0.4


def test_override_weight_includes_the_stopping_gap():
    """Two agents closing at w = 2 m/s (a_max 2, dt 0.1): gap w^2/(4 a_max) + w dt = 0.7 m, so
    with D = 0.5 the weight is clip((1.5 D + 0.7 - r) / (0.5 D), 0, 1); a third agent far away
    and a padded one on top of agent 0 get none."""
    vel = jnp.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    mask = jnp.array([True, True, True, False])
    for r, want in ((1.325, 0.5), (1.5, 0.0), (1.2, 1.0)):
        pos = jnp.array([[-r / 2, 0.0], [r / 2, 0.0], [0.0, 5.0], [-r / 2, 0.0]])
        lam, acc = S.separation_override(pos, vel, mask, 0.5, 2.0, 0.1)
        np.testing.assert_allclose(lam, [want, want, 0.0, 0.0], atol=1e-5, err_msg=f"r = {r}")
        if want > 0:  # away from each other, at a_max
            np.testing.assert_allclose(acc[:2], [[-2.0, 0.0], [2.0, 0.0]], atol=1e-5)
