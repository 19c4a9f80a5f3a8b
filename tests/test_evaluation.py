"""Evaluation end to end on a tiny setting, the lower bound, feasibility filtering, CLI errors."""

import json
import os
import re

import numpy as np
import pytest

from jaxcover import domains as D
from jaxcover import evaluation as EV
from jaxcover import metrics, parallel, tasks
from jaxcover.evalcli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
nan = float("nan")


def test_min_time_rest_to_rest_analytic():
    # bang-bang: d = a t^2 / 4  ->  t = 2 sqrt(d / a)
    assert float(EV.min_time_rest_to_rest(4.0, 1.0, 100.0)) == pytest.approx(4.0)
    # cruise: accelerate to v (v/a), cruise, decelerate: t = d / v + v / a
    assert float(EV.min_time_rest_to_rest(100.0, 1.0, 2.0)) == pytest.approx(52.0)
    assert float(EV.min_time_rest_to_rest(0.0, 1.0, 2.0)) == 0.0
    # from rest, arriving at any speed: d = a t^2 / 2, or accelerate (v / a) and cruise
    assert float(EV.min_time_from_rest(4.0, 2.0, 100.0)) == pytest.approx(2.0)
    assert float(EV.min_time_from_rest(100.0, 1.0, 2.0)) == pytest.approx(51.0)
    assert float(EV.min_time_from_rest(-1.0, 1.0, 2.0)) == 0.0


def test_strict_lower_bound_is_what_success_implies():
    """The strict bound's distance is [[d]] + l_d/2 - sqrt(0.15): an agent that close to the
    domain already has 2 U_h = 0.15 (eqn:Vh), the most a success allows."""
    import jax
    import jax.numpy as jnp

    from jaxcover.env import CoverageEnv, EnvConfig, u_h

    env = CoverageEnv(EnvConfig(max_agents=2))
    params = tasks.params_for(env.config, [(D.square(), 2)])
    params = jax.tree.map(lambda x: x[0], params)
    mask = jnp.array([True, True])
    ld = float(params.l_d)
    d = 3.0  # the farther agent is d outside the square's right edge (x = 5)
    pos = jnp.array([[0.0, 0.0], [5.0 + d, 0.0]])
    want = d + ld / 2 - np.sqrt(0.15)
    got = float(EV.strict_travel_lower_bound(pos, mask, params))
    assert got == pytest.approx(float(EV.min_time_from_rest(want, params.a_max, params.v_max)))
    # at that distance from the domain an agent's own term is the threshold itself
    sd_after = d - want  # its signed distance after travelling `want` towards the square
    assert 2 * float(u_h(sd_after, ld)) == pytest.approx(0.15, rel=1e-5)
    assert got < float(EV.travel_lower_bound(pos, mask, params))


def test_intervals():
    """Wilson for the success rate; Student's t for the mean time, none from one time."""
    lo, hi = metrics.wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    assert metrics.wilson_interval(0, 0) != metrics.wilson_interval(0, 0)  # NaNs
    m, lo, hi = metrics.mean_interval([25.9, nan])
    assert m == pytest.approx(25.9) and np.isnan(lo) and np.isnan(hi)
    m, lo, hi = metrics.mean_interval([1.0, 3.0])  # sd sqrt(2), t_{0.975, 1} = 12.706
    assert (lo, hi) == pytest.approx((2.0 - 12.706, 2.0 + 12.706))
    x = np.random.default_rng(0).normal(10.0, 2.0, 500)
    m, lo, hi = metrics.mean_interval(x)
    half = 1.9647 * x.std(ddof=1) / np.sqrt(500)  # t_{0.975, 499}
    assert (lo, hi) == pytest.approx((m - half, m + half), rel=1e-4)
    assert metrics.t_quantile_975(31) == pytest.approx(2.0395, abs=2e-4)
    assert metrics.t_quantile_975(120) == pytest.approx(1.9799, abs=2e-4)


def test_feasible_domains_filter():
    doms = [D.square(), D.pentagon()]
    table = {
        "square:5": {"min_phi": 0.44, "feasible": False},
        "pentagon:5": {"min_phi": 0.0, "feasible": True},
    }
    keep, drop = EV.feasible_domains(doms, 5, table)
    assert [d.name for d in keep] == ["pentagon"] and [d.name for d in drop] == ["square"]
    keep, drop = EV.feasible_domains(doms, 5, None)
    assert len(keep) == 2 and not drop
    # a domain the table does not cover is kept (no estimate, no exclusion)
    keep, drop = EV.feasible_domains(doms, 5, {"square:5": {"feasible": False}})
    assert [d.name for d in keep] == ["pentagon"] and [d.name for d in drop] == ["square"]


def test_eval_cli_controller_json(tmp_path, capsys):
    out_json = tmp_path / "r.json"
    main(
        [
            "--policy",
            "controller",
            "--episodes",
            "6",
            "--agents",
            "6,9",
            "--domains",
            "square,pentagon",
            "--no-figures",
            "--no-feasibility",
            "--separation",
            "1.5",
            "--out",
            str(tmp_path / "out"),
            "--json",
            str(out_json),
        ]
    )
    data = json.loads(out_json.read_text())
    assert data["seed"] == 0 and data["feasibility"] is False  # what reproduces the episodes
    rows = data["rows"]
    assert [(r["method"], r["agents"]) for r in rows] == [("controller", 6), ("controller", 9)]
    for r in rows:
        assert r["episodes"] == 6
        assert 0.0 <= r["success_rate"] <= 1.0
        assert r["success_ci_low"] <= r["success_rate"] <= r["success_ci_high"]
        for k in ("convergence_time_mean", "lower_bound_mean", "lower_bound_ratio"):
            assert k in r
        assert r["paired_episodes"] == 0 and r["paired_time_ratio"] is None  # no other method
        per = r["per_domain"]  # where the failures are: one entry per evaluated domain
        assert sorted(per) == ["pentagon", "square"]
        assert sum(e["episodes"] for e in per.values()) == r["episodes"]
        wins = sum(round(e["success_rate"] * e["episodes"]) for e in per.values())
        assert wins == round(r["success_rate"] * r["episodes"])
        # motion over all episodes (beyond the paper), at the --separation given
        sep = (r["min_separation_min"], r["min_separation_p05"], r["min_separation_median"])
        assert 0 < sep[0] <= sep[1] <= sep[2] and r["close_approach_distance"] == 1.5
        assert r["close_approach_rate"] in {k / 6 for k in range(7)}
        assert (r["close_approach_rate"] > 0) == (sep[0] < 1.5)
        assert r["path_length_mean"] > 0 and r["effort_mean"] > 0
        assert 0 < r["outside_share_mean"] < 1  # from below the domain, into it
    table = (tmp_path / "out" / "table.md").read_text()
    assert table.startswith("| agents |") and "| 9 | pentagon | - | 3 |" in table
    assert "Motion, over all episodes" in table and "episodes closer than 1.5 m" in table
    assert (tmp_path / "out" / "results.csv").exists()
    out = capsys.readouterr().out
    assert "controller" in out and "closer than 1.5 m" in out
    for bad in ("0", "-1", "inf"):
        with pytest.raises(SystemExit):
            main(["--policy", "controller", "--separation", bad, "--no-figures"])
    assert "--separation must be a finite distance > 0" in capsys.readouterr().err


def test_domain_table_shows_min_phi():
    from jaxcover.evaluation import format_domain_table

    e = {"episodes": 10, "success_rate": 0.5, "convergence_time_mean": 12.0}
    rows = [
        {"method": "policy", "agents": 8, "per_domain": {"pentagon": {**e, "min_phi": 0.1416}}},
        {"method": "controller", "agents": 8, "per_domain": {"pentagon": {**e, "min_phi": 0.1416}}},
    ]
    line = format_domain_table(rows).splitlines()[-1]
    assert line == "| 8 | pentagon | 0.142 | 10 | 50.0% / 12.00 s | 50.0% / 12.00 s |"


@pytest.mark.slow
def test_domains_without_episodes_and_excluded_pairs_in_the_table(tmp_path, capsys):
    """One episode over n = 6's two feasible training domains: the one without episodes shows
    "-" (not nan%) and is not counted; the excluded pairs are listed in table.md too."""
    out = tmp_path / "o"
    main(["--policy", "controller", "--episodes", "1", "--agents", "6", "--no-figures",
          "--out", str(out)])  # fmt: skip
    printed = capsys.readouterr().out
    (row,) = json.loads((out / "results.json").read_text())["rows"]
    assert row["domains"] == 1 and row["per_domain"]["hexagon"]["episodes"] == 0
    table = (out / "table.md").read_text()
    assert "| 6 | hexagon | 0.093 | 0 | - / - |" in table and "nan" not in table
    assert "excluded (no l_d-subcover at that n): square:6" in table
    assert "n=6: 1 episodes over 2 domains, none on hexagon (raise --episodes)" in printed


def _nan_for_null(x):
    """results.json's rows back as evaluate returns them: null -> NaN."""
    if isinstance(x, dict):
        return {k: _nan_for_null(v) for k, v in x.items()}
    return float("nan") if x is None else x


@pytest.mark.slow
def test_unwritable_outputs(tmp_path, monkeypatch, capsys):
    """Every results file is attempted, and the ones that fail are named; a --json file that
    exists but cannot be replaced is refused before the evaluation."""
    quick = ["--policy", "controller", "--episodes", "2", "--agents", "9", "--no-figures"]
    main([*quick, "--out", str(tmp_path / "first")])
    rows = json.loads((tmp_path / "first" / "results.json").read_text())["rows"]
    rows = [_nan_for_null(r) for r in rows]  # as evaluate returns them
    out = tmp_path / "out"
    blocked = tmp_path / "blocked.json"
    blocked.mkdir()  # opening it for writing fails
    with pytest.raises(OSError, match=f"could not write {re.escape(str(blocked))} .*written: "):
        EV.write_results(rows, [], out_json=str(blocked), out_dir=str(out))
    written = json.loads((out / "results.json").read_text())["rows"]  # the rest was written
    assert [r["success_rate"] for r in written] == [r["success_rate"] for r in rows]
    assert (out / "table.md").exists() and (out / "results.csv").exists()
    ro = tmp_path / "ro.json"
    ro.write_text("{}")
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m: False if str(p) == str(ro) else real(p, m))
    with pytest.raises(SystemExit, match="is not writable"):
        main([*quick, "--out", str(tmp_path / "o2"), "--json", str(ro)])
    assert not (tmp_path / "o2").exists() and ro.read_text() == "{}"
    for bad in ("4294967296", "-1", "x"):  # a PRNGKey keeps 32 bits: 2^32 would repeat seed 0
        with pytest.raises(SystemExit):
            main(["--policy", "controller", "--seed", bad, "--no-figures"])
        assert "--seed: must be" in capsys.readouterr().err


@pytest.mark.slow
def test_eval_is_deterministic(tmp_path):
    """Two runs, the same rows (in the default run: test_eval_default_columns' two runs)."""
    args = [
        "--policy",
        "controller",
        "--episodes",
        "4",
        "--agents",
        "6",
        "--domains",
        "square",
        "--no-figures",
        "--no-feasibility",
    ]
    main(args + ["--out", str(tmp_path / "a"), "--json", str(tmp_path / "a.json")])
    main(args + ["--out", str(tmp_path / "b"), "--json", str(tmp_path / "b.json")])
    ra = json.loads((tmp_path / "a.json").read_text())["rows"]
    rb = json.loads((tmp_path / "b.json").read_text())["rows"]
    assert ra == rb


@pytest.mark.slow
def test_eval_cli_user_domains_and_errors(tmp_path, capsys):
    good = tmp_path / "polys.json"
    good.write_text(json.dumps([[[0, 0], [8, 0], [8, 8], [0, 8]]]))
    main(
        [
            "--policy",
            "controller",
            "--episodes",
            "2",
            "--agents",
            "4",
            "--domains",
            str(good),
            "--no-figures",
            "--no-feasibility",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([[[0, 0], [1, 1], [1, 0], [0, 1], [0.5, 2]]]))
    with pytest.raises(SystemExit, match="bad polygon"):
        main(["--policy", "controller", "--domains", str(bad), "--no-figures"])
    with pytest.raises(SystemExit, match="unknown domain"):
        main(["--policy", "controller", "--domains", "nosuchdomain", "--no-figures"])
    with pytest.raises(SystemExit, match="wrong agent count"):
        main(["--policy", "controller", "--agents", "12", "--no-figures"])
    with pytest.raises(SystemExit, match="policy file"):
        main(["--policy", str(good), "--no-figures"])
    # outputs that cannot be written are refused before the evaluation, and left as they are
    quick = ["--policy", "controller", "--episodes", "2", "--agents", "9", "--no-figures"]
    with pytest.raises(SystemExit, match="is a file, not a directory"):
        main([*quick, "--out", str(good)])
    with pytest.raises(SystemExit, match="is a directory, not a file"):
        main([*quick, "--out", str(tmp_path / "o"), "--json", str(tmp_path)])
    with pytest.raises(SystemExit, match=r"cannot be created: .*polys.json' is a file"):
        main([*quick, "--out", str(tmp_path / "o2"), "--json", str(good / "r.json")])
    with pytest.raises(SystemExit, match=r"--out .* cannot be created: .*polys.json' is a file"):
        main([*quick, "--out", str(good / "sub")])
    assert not (tmp_path / "o2").exists()
    assert json.loads(good.read_text()) == [[[0, 0], [8, 0], [8, 8], [0, 8]]]
    for agents, match in (("6,,8", "comma-separated integers"), ("6,6", "more than once")):
        with pytest.raises(SystemExit):  # argparse: usage and the message on stderr
            main(["--policy", "controller", "--agents", agents, "--no-figures"])
        assert match in capsys.readouterr().err
    with pytest.raises(SystemExit, match="admits an l_d-subcover"):  # square/5: none
        main([*quick[:-3], "--agents", "5", "--domains", "square", "--no-figures"])
    shipped = os.path.join(ROOT, "policies", "residual.msgpack")
    with pytest.raises(SystemExit, match="more than once"):
        main(["--policy", f"{shipped},{shipped}", "--no-figures"])


def test_broken_policy_files_are_named(tmp_path):
    """A policy file whose config is missing, or whose weights its config cannot have built."""
    from flax import serialization

    from jaxcover import checkpoint as ckpt

    raw = serialization.msgpack_restore(
        open(os.path.join(ROOT, "policies", "residual.msgpack"), "rb").read()
    )
    no_cfg = tmp_path / "no_config.msgpack"
    no_cfg.write_bytes(
        serialization.msgpack_serialize({k: v for k, v in raw.items() if k != "config"})
    )
    with pytest.raises(ValueError, match="broken policy file .*no_config.msgpack.*no 'config'"):
        ckpt.load_policy(str(no_cfg))
    cfg = json.loads(raw["config"])
    cfg["network"]["lstm_hidden"] = 8  # the stored LSTM has 32 units
    other = tmp_path / "other_net.msgpack"
    other.write_bytes(serialization.msgpack_serialize({**raw, "config": json.dumps(cfg)}))
    with pytest.raises(ValueError, match="has shape .* its network config builds"):
        ckpt.load_policy(str(other))
    with pytest.raises(SystemExit, match="other_net.msgpack"):
        main(["--policy", str(other), "--no-figures"])


def test_old_policy_files_load_and_removed_options_are_refused(tmp_path):
    """Every shipped policy file loads. A saved config that holds a removed option at its old
    default loads as if it did not (the same actor); at another value it is refused in one line
    naming the option. A config without a layout section gets the default layout."""
    import glob

    import jax
    from flax import serialization

    from jaxcover import checkpoint as ckpt
    from jaxcover.config import REMOVED_OPTIONS, LayoutConfig, load_config, to_dict

    files = sorted(glob.glob(os.path.join(ROOT, "policies", "*.msgpack")))
    assert len(files) >= 3
    for path in files:
        params, cfg, _ = ckpt.load_policy(path)
        assert cfg.layout == LayoutConfig()  # saved without a layout section
    path = os.path.join(ROOT, "policies", "residual.msgpack")
    raw = serialization.msgpack_restore(open(path, "rb").read())
    saved = json.loads(raw["config"])
    assert "layout" not in saved
    params, cfg, _ = ckpt.load_policy(path)

    def write(config, name):
        f = tmp_path / name
        f.write_bytes(serialization.msgpack_serialize({**raw, "config": json.dumps(config)}))
        return str(f)

    old = json.loads(raw["config"])
    for key, value in REMOVED_OPTIONS.items():
        section, name = key.split(".")
        old[section][name] = value
    params2, cfg2, _ = ckpt.load_policy(write(old, "old.msgpack"))
    assert cfg2 == cfg
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(params2), strict=True):
        np.testing.assert_array_equal(a, b)
    for key, value in (("network.residual_settle", 0.5), ("network.ld_units", 1)):
        section, name = key.split(".")
        bad = json.loads(raw["config"])
        bad[section][name] = value
        with pytest.raises(ValueError, match=re.escape(f"'{key}' sets a removed option")) as e:
            ckpt.load_policy(write(bad, "bad.msgpack"))
        assert "\n" not in str(e.value)
    # a run's config.yaml likewise; the layout section is saved with the rest
    cfg_yaml = tmp_path / "config.yaml"
    cfg_yaml.write_text("network:\n  actor_encoder: lstm\nlayout:\n  restarts: 4\n")
    got = load_config(str(cfg_yaml))
    assert got.layout.restarts == 4 and to_dict(got)["layout"]["restarts"] == 4
    cfg_yaml.write_text("network:\n  actor_encoder: set\n")
    with pytest.raises(ValueError, match="'network.actor_encoder' sets a removed option"):
        load_config(str(cfg_yaml))
    # a renamed option reads as its new key: fast_ppo.msgpack was saved with
    # per_timestep_advantage: true, which is advantage_norm: timestep
    fast = ckpt.load_policy(os.path.join(ROOT, "policies", "fast_ppo.msgpack"))[1]
    assert fast.ppo.advantage_norm == "timestep"
    assert load_config(None, ["ppo.per_timestep_advantage=false"]).ppo.advantage_norm == "batch"
    with pytest.raises(ValueError, match="per_timestep_advantage.*ppo.advantage_norm is 'env'"):
        load_config(None, ["ppo.per_timestep_advantage=true", "ppo.advantage_norm=env"])
    with pytest.raises(ValueError, match="layout select must be one of"):
        load_config(None, ["layout.select=best"])
    with pytest.raises(ValueError, match="unknown config key 'layout.grids'"):
        load_config(None, ["layout.grids=4"])


@pytest.mark.slow
def test_lower_bound_below_achieved_times():
    """Every successful episode's convergence time is at least its physical lower bound."""
    import jax

    from jaxcover.controller import make_controller_policy
    from jaxcover.env import CoverageEnv, EnvConfig

    env = CoverageEnv(EnvConfig(max_agents=9))
    fn = EV.make_episode_fn(env, make_controller_policy())
    res = EV.run_episodes(env, fn, jax.random.PRNGKey(0), [D.pentagon(), D.hexagon()], 6, 16)
    assert np.all(res.lower_bound > 0)
    ok = res.success
    assert np.all(res.time[ok] >= res.lower_bound[ok])


@pytest.mark.slow
def test_fast_paths_match_plain_path():
    """Evaluation's shortcuts change nothing: trimming the padding (policy rows) and the
    batch-minor controller give the episodes of the padded, vmapped path."""
    import jax

    from jaxcover.controller import make_controller_policy
    from jaxcover.env import CoverageEnv, EnvConfig
    from jaxcover.networks import NetworkConfig, init_networks, make_actor_policy

    env = CoverageEnv(EnvConfig(max_agents=9))
    env6 = EV.trimmed_env(env, 6)
    assert env6.config.max_agents == 6 and EV.trimmed_env(env, 9) is env
    with pytest.raises(ValueError, match="exceed"):
        EV.trimmed_env(env, 10)
    doms, key = [D.pentagon(), D.hexagon()], jax.random.PRNGKey(4)

    # the padding does not move the real agents (partitionable threefry)
    from jaxcover import tasks

    p9 = tasks.params_for(env.config, [(doms[0], 6)])
    p6 = tasks.params_for(env6.config, [(doms[0], 6)])
    s9 = env.reset(key, jax.tree.map(lambda x: x[0], p9))[0]
    s6 = env6.reset(key, jax.tree.map(lambda x: x[0], p6))[0]
    np.testing.assert_array_equal(np.asarray(s9.pos[:6]), np.asarray(s6.pos))

    ctrl = make_controller_policy()
    fast = EV.make_episode_fn(env, ctrl)
    assert EV._is_controller(fast)
    plain = EV.make_episode_fn(env, lambda k, o, p: ctrl(k, o, p))
    assert not EV._is_controller(plain)
    # The same 8 episodes both ways (as run_episodes builds them; one compile per path). The
    # two are different XLA programs: the kernel's one-step and whole-episode agreement with the
    # vmapped env is tests/test_batched.py's; here the wiring (reset keys, start, Phi's first
    # sample, bounds). The closed loop amplifies last-bit differences (1e-4 relative in Phi by
    # step 100 at ~1e-7 of the episode's largest Phi), so: the start exactly, the
    # first 40 steps to 1e-5 relative, the episode to 1e-5 of its largest Phi, times to a step.
    params = tasks.params_for(env.config, [(doms[i % 2], 6) for i in range(8)])
    (phi_a, lb_a, m_a), (phi_b, lb_b, m_b) = fast(key, params), plain(key, params)
    sa, ta = (np.asarray(x) for x in metrics.success_and_time(phi_a, env.config.dt))
    sb, tb = (np.asarray(x) for x in metrics.success_and_time(phi_b, env.config.dt))
    assert sa.any()  # the comparison covers successful episodes
    np.testing.assert_array_equal(sa, sb)
    np.testing.assert_allclose(ta, tb, atol=0.11)
    np.testing.assert_allclose(np.asarray(lb_a), np.asarray(lb_b), rtol=1e-6)
    phi_a, phi_b = np.asarray(phi_a), np.asarray(phi_b)
    np.testing.assert_array_equal(phi_a[:, 0], phi_b[:, 0])
    np.testing.assert_allclose(phi_a[:, :40], phi_b[:, :40], rtol=1e-5)
    scale = phi_b.max(axis=1, keepdims=True)
    np.testing.assert_array_less(np.abs(phi_a - phi_b), np.broadcast_to(1e-5 * scale, phi_a.shape))
    # a wiring mistake is far outside that: another key's starts
    phi_c = np.asarray(plain(jax.random.PRNGKey(5), params)[0])
    assert np.abs(phi_c - phi_b).max() > 1e-2 * scale.max()
    # the motion statistics too (the kernel sums them in its own layout)
    assert set(m_a) == set(m_b) == set(EV.MOTION_FIELDS)
    for k in EV.MOTION_FIELDS:
        np.testing.assert_allclose(np.asarray(m_a[k]), np.asarray(m_b[k]), rtol=1e-3, atol=1e-4)

    ncfg = NetworkConfig(lstm_hidden=8, lstm_embed=8, actor_hidden=(16,), residual=True)
    actor_params, _ = init_networks(ncfg, jax.random.PRNGKey(1), 9)
    pol = make_actor_policy(ncfg, actor_params)
    r9 = EV.run_episodes(env, EV.make_episode_fn(env, pol), key, doms, 6, 8)
    r6 = EV.run_episodes(env6, EV.make_episode_fn(env6, pol), key, doms, 6, 8)
    np.testing.assert_array_equal(r9.success, r6.success)
    np.testing.assert_allclose(r9.final_phi, r6.final_phi, rtol=1e-3, atol=1e-4)


def test_repeated_domains_are_kept_once_and_clashing_names_refused(tmp_path):
    """Results and the feasibility filter are keyed by name: a repeat is dropped, two polygons
    under one name are an error, not a silent mix-up."""
    both = D.load_domains("regular,square,random3,random:2-4")
    names = [d.name for d in both]
    assert names == ["square", "pentagon", "hexagon", "heptagon", "random3", "random2"]
    sq = D.square().vertices.tolist()
    f = tmp_path / "clash.json"
    f.write_text(json.dumps([{"name": "a", "vertices": sq}, {"name": "a", "vertices": sq[::-1]}]))
    assert [d.name for d in D.load_domains(str(f))] == ["a"]  # the same polygon, either order
    f.write_text(
        json.dumps(
            [{"name": "a", "vertices": sq}, {"name": "a", "vertices": [[0, 0], [1, 0], [0, 1]]}]
        )
    )
    with pytest.raises(ValueError, match="two different polygons are named 'a'"):
        D.load_domains(str(f))
    for data, match in (
        ([{"name": "L", "verts": sq}], 'no "vertices" key'),
        ([{"name": "L", "vertices": sq, "area": 3}], "unknown keys ['area']"),
        ([{"name": 7, "vertices": sq}], "name must be a non-empty string, got 7"),
    ):
        f.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=re.escape("polygon 0: ") + ".*" + re.escape(match)):
            D.load_domains(str(f))
    for data, got in (({"domains": [sq]}, "an object"), ([], "an empty list"), (3, "a number")):
        f.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=f"non-empty JSON list of polygons, got {got}"):
            D.load_domains(str(f))


def test_random_pool_specs_and_trajectory_spread():
    pool = D.load_domains("random:1000-1004")
    assert [d.name for d in pool] == ["random1000", "random1001", "random1002", "random1003"]
    np.testing.assert_array_equal(D.domain_by_name("random1002").vertices, pool[2].vertices)
    train_ids = {d.vertices.tobytes() for d in D.train_domains() + D.heldout_domains()}
    assert not train_ids & {d.vertices.tobytes() for d in pool}
    with pytest.raises(ValueError, match="start < stop"):
        D.load_domains("random:5-5")
    with pytest.raises(ValueError, match="names 4 domains"):
        tasks.parse_spec("random:1000-1004:8")
    assert tasks.count_envs(["square:9", "random:1000-1004:8", "train:6"], 2) == 2 * (1 + 4 + 12)
    # each spec gets an equal share, spread evenly over a set's domains
    got = [(d.name, n) for d, n in tasks.spread_specs(["square:9", "random:1000-1004:8"], 11)]
    assert got[:6] == [("square", 9)] * 6
    counts = {name: sum(g == (name, 8) for g in got) for name in [d.name for d in pool]}
    assert counts == {"random1000": 2, "random1001": 1, "random1002": 1, "random1003": 1}
    with pytest.raises(ValueError, match="give 'random:1000-1004:8' 3, fewer than its 4 domains"):
        tasks.spread_specs(["square:9", "random:1000-1004:8"], 7)  # no domain silently dropped


@pytest.mark.slow
def test_eval_cli_planner_expert(tmp_path):
    """``--policy planner``: the expert's rows beside the controller's (square/8, where the
    planner covers every episode, tests/test_planner.py)."""
    out = tmp_path / "p.json"
    main(
        ["--policy", "planner", "--episodes", "4", "--agents", "8", "--domains", "square"]
        + ["--no-figures", "--out", str(tmp_path / "o"), "--json", str(out)]
    )
    rows = {r["method"]: r for r in json.loads(out.read_text())["rows"]}
    assert set(rows) == {"planner", "controller"}
    assert rows["planner"]["episodes"] == 4 and rows["planner"]["success_rate"] == 1.0
    # paired against the controller on the starts both solve (the planner solves all four)
    wins = round(4 * rows["controller"]["success_rate"])
    assert rows["planner"]["paired_episodes"] == wins
    if wins:
        ratio = rows["planner"]["paired_time_mean"] / rows["planner"]["paired_ref_time_mean"]
        assert rows["planner"]["paired_time_ratio"] == pytest.approx(ratio)
    assert rows["controller"]["paired_episodes"] == 0
    # the paper's comparison, per row and in table.md
    p, c = rows["planner"], rows["controller"]
    if c["convergence_time_mean"] is not None:
        ratio = p["convergence_time_mean"] / c["convergence_time_mean"]
        assert p["time_ratio"] == pytest.approx(ratio)
        assert p["meets_paper_claim"] == (ratio <= 0.8)  # the planner solves all four
    assert "time_ratio" not in c and "meets_paper_claim" not in c
    table = (tmp_path / "o" / "table.md").read_text()
    assert "planner vs controller (at least its success, at most 0.8x its mean time): n=8 " in table
    # with figures, the planner also gets targets for the figures' episodes (square/9, ...)
    from jaxcover.env import EnvConfig
    from jaxcover.figures import figure_cases
    from jaxcover.methods import planner_pairs

    got = {(d.name, n) for d, n in planner_pairs(EnvConfig(), "square", (8,), figures=True)}
    assert got == {("square", 8)} | {(d.name, n) for d, n in figure_cases(EnvConfig()).values()}
    assert [(d.name, n) for d, n in planner_pairs(EnvConfig(), "square", (8,))] == [("square", 8)]


def test_paired_times_on_hand_made_episodes():
    """Only episodes that both methods solve enter the paired ratio; the methods' own means
    (the paper's metric) average over different episodes."""

    def res(success, time):
        n = len(success)
        return EV.EpisodeResults(
            success=np.array(success),
            time=np.array(time),
            lower_bound=np.ones(n),
            final_phi=np.zeros(n),
            domain_index=np.zeros(n, int),
            strict_lower_bound=np.ones(n),
        )

    # the policy also solves a hard start (slowly), the controller an easy one it fails
    policy = res([True, True, True, False], [8.0, 9.0, 25.0, nan])
    ctrl = res([True, True, False, True], [10.0, 10.0, nan, 5.0])
    p = EV.paired_times(policy, ctrl)
    assert p["paired_episodes"] == 2
    assert p["paired_time_mean"] == pytest.approx(8.5)
    assert p["paired_ref_time_mean"] == pytest.approx(10.0)
    assert p["paired_time_ratio"] == pytest.approx(0.85)
    # the paper's per-method means say the opposite: 14.0 s against 8.33 s
    assert metrics.summarize(policy.success, policy.time)["convergence_time_mean"] == 14.0
    assert metrics.summarize(ctrl.success, ctrl.time)["convergence_time_mean"] < 8.4
    none = EV.paired_times(policy, res([False] * 4, [nan] * 4))
    assert none["paired_episodes"] == 0 and np.isnan(none["paired_time_ratio"])


def test_summary_across_seeds_averages_paired_ratios():
    from jaxcover.report import format_seed_table, summarize_across_seeds

    def row(m, s, t, ratio):
        return {
            "method": m,
            "agents": 7,
            "episodes": 100,
            "success_rate": s,
            "convergence_time_mean": t,
            "final_phi_median": 0.1,
            "paired_time_ratio": ratio,
        }

    rows = [row("a", 0.5, 14.0, 0.9), row("b", 0.7, 15.0, 1.1), row("controller", 0.6, 14.5, nan)]
    (summ,) = summarize_across_seeds(rows, ["a", "b"])
    assert summ["policies"] == 2
    assert summ["paired_time_ratio_mean"] == pytest.approx(1.0)
    assert summ["paired_time_ratio_sd"] == pytest.approx(np.std([0.9, 1.1], ddof=1))
    line = format_seed_table([summ], [rows[-1]]).splitlines()[-1]
    assert "| 1.00 ± 0.14 |" in line and line.endswith("| 60.0% |")
    # no policy converged: no mean time, no paired ratio, a dash instead of nan
    (summ,) = summarize_across_seeds([row("a", 0.0, nan, nan), row("b", 0.0, nan, nan)], ["a", "b"])
    line = format_seed_table([summ]).splitlines()[-1]
    assert "nan" not in line and "| 0.0-0.0% | - | - | 0.100 ± 0.000 | - |" in line


def test_meets_bar():
    """The issues' bar per count: success >= controller's and >= 90%, time <= 0.8x."""
    ctrl = {"success_rate": 0.7, "convergence_time_mean": 20.0}

    def row(s, t):
        return {"success_rate": s, "convergence_time_mean": t}

    assert EV.meets_bar(row(0.95, 16.0), ctrl)  # 0.8x exactly is allowed
    assert not EV.meets_bar(row(0.95, 16.1), ctrl)  # too slow
    assert not EV.meets_bar(row(0.89, 10.0), ctrl)  # below 90%
    assert not EV.meets_bar(row(0.95, 10.0), {"success_rate": 0.97, "convergence_time_mean": 20})
    assert not EV.meets_bar(row(0.95, float("nan")), ctrl)  # no episode converged
    weak = {"success_rate": 0.4, "convergence_time_mean": 20.0}
    assert EV.meets_bar(row(0.5, 10.0), weak, min_success=0.5, time_ratio=0.5)
    assert not EV.meets_bar(row(0.5, 10.1), weak, min_success=0.5, time_ratio=0.5)


def test_versus_controller_and_claim_lines():
    """The paper's claim per count (at least the controller's success, at most 0.8x its mean
    time), from rows with the means only; no ratio without successes on either side."""
    nan = float("nan")

    def row(m, n, s, t):
        return {"method": m, "agents": n, "success_rate": s, "convergence_time_mean": t}

    ctrl = [row("controller", 5, 0.441, 11.0), row("controller", 7, 0.684, 14.0)]
    ctrl.append(row("controller", 9, 0.0, nan))
    pol = [row("policy", 5, 0.5, 9.35), row("policy", 7, 0.466, 10.0), row("policy", 9, 1.0, 9.0)]
    for p, c in zip(pol, ctrl, strict=True):
        p.update(EV.versus_controller(p, c))
    assert pol[0]["time_ratio"] == pytest.approx(0.85) and not pol[0]["meets_paper_claim"]
    assert not pol[1]["meets_paper_claim"]  # fast but less successful
    assert np.isnan(pol[2]["time_ratio"]) and pol[2]["meets_paper_claim"] is None  # no times
    zero = EV.versus_controller(row("policy", 7, 0.0, nan), ctrl[1])
    assert np.isnan(zero["time_ratio"]) and zero["meets_paper_claim"] is False
    pol[0].update(EV.versus_controller(row("policy", 5, 0.5, 8.8), ctrl[0]))
    assert pol[0]["meets_paper_claim"]  # 0.8x exactly is allowed
    line = EV.format_claim_lines(pol + ctrl)
    assert line == (
        "policy vs controller (at least its success, at most 0.8x its mean time): "
        "n=5 yes (50.0% vs 44.1%, 0.80x), n=7 no (46.6% vs 68.4%, 0.71x), "
        "n=9 n/a (100.0% vs 0.0%, no time ratio)"
    )
    assert EV.format_claim_lines(ctrl) == ""


def test_table_marks_missing_values_with_a_dash():
    """A method without successes has no mean time, time interval, bounds or paired ratio: the
    Markdown table shows "-" there (JSON has null), and the numbers where they exist."""
    nan = float("nan")
    keys = ("convergence_time_mean", "convergence_time_ci_low", "convergence_time_ci_high")
    keys += ("lower_bound_mean", "lower_bound_ratio", "strict_lower_bound_mean")
    none = dict.fromkeys(keys + ("strict_lower_bound_ratio",), nan)
    row = {"agents": 6, "method": "policy", "episodes": 50, "success_rate": 0.0}
    row |= {"success_ci_low": 0.0, "success_ci_high": 0.071, **none}
    some = dict(
        row, method="controller", success_rate=1.0, success_ci_low=0.929, success_ci_high=1.0
    )
    some |= dict(zip(keys, (11.41, 10.75, 12.07, 6.02, 1.95, 5.33), strict=True))
    some |= {"strict_lower_bound_ratio": 2.21, "paired_time_ratio": 0.8, "paired_episodes": 12}
    table = EV.format_table([row, some]).splitlines()
    assert "nan" not in "\n".join(table)
    assert table[2] == "| 6 | policy | 50 | 0.0% | 0.0-7.1% | - | - | - | - | - | - | - |"
    assert table[3] == (
        "| 6 | controller | 50 | 100.0% | 92.9-100.0% | 11.41 | 10.75-12.07 | 6.02 | 1.95 "
        "| 5.33 | 2.21 | 0.80 (12) |"
    )


def test_policy_labels_never_take_a_baseline_name():
    """A file named controller.msgpack would otherwise be overwritten by the controller's row."""
    from jaxcover.methods import policy_labels

    got = policy_labels(
        ["runs/a/policy.msgpack", "runs/a/policy_seed1.msgpack", "x/controller.msgpack"]
    )
    assert got == ["policy", "policy_seed1", "x/controller"]
    assert policy_labels(["a/p.msgpack", "b/p.msgpack"]) == ["a/p", "b/p"]


@pytest.mark.slow
def test_motion_statistics_match_numpy_on_recorded_positions():
    """Trajectory.motion (summed inside the scan) against NumPy on the recorded positions:
    closest approach over all samples, path per agent, mean |dv/dt| (velocities recovered from
    the trapezoidal position update p' = p + (v + v') dt / 2 from rest), share of agent-steps
    outside (the reference point-in-polygon test). And analytic cases: agents that never move
    keep the start line's spacing, drive 0 m and stay outside; one creeping toward its
    neighbour drives a t^2 / 2 and comes closest at the last sample."""
    import jax
    import jax.numpy as jnp
    import reference_numpy as ref

    from jaxcover.controller import make_controller_policy
    from jaxcover.env import CoverageEnv, EnvConfig, make_params
    from jaxcover.rollout import rollout

    env = CoverageEnv(EnvConfig(max_agents=7, max_steps=120))
    poly = D.pentagon().polygon()
    params = make_params(env.config, poly, n_agents=6)
    run = lambda pol: jax.jit(
        lambda k: rollout(env, pol, k, params, record_positions=True, motion=True)
    )(jax.random.PRNGKey(3))
    traj = run(make_controller_policy())
    pos = np.asarray(traj.pos, np.float64)[:, :6]  # (T+1, 6, 2), the padded slot dropped
    dt, steps = env.config.dt, env.config.max_steps
    r = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    r[:, np.arange(6), np.arange(6)] = np.inf
    step = np.linalg.norm(np.diff(pos, axis=0), axis=-1)  # (T, 6)
    vel = np.zeros_like(pos)
    for t in range(steps):
        vel[t + 1] = 2 * (pos[t + 1] - pos[t]) / dt - vel[t]
    effort = np.linalg.norm(np.diff(vel, axis=0), axis=-1) / dt
    verts = np.asarray(poly.vertices)[np.asarray(poly.mask)]
    inside = np.array([ref.boundary(p, verts).inside for p in pos[1:]])
    m = traj.motion
    assert float(m.min_separation) == pytest.approx(r.min(), rel=1e-5)
    assert float(m.path_length) == pytest.approx(step.sum() / 6, rel=1e-4)
    assert float(m.effort) == pytest.approx(effort.mean(), rel=1e-3)
    assert float(m.outside) == pytest.approx((~inside).mean(), abs=1e-6)
    assert 0 < float(m.outside) < 0.5 and float(m.path_length) > 5  # it did drive in
    assert r.min() < r[0].min()  # the closest approach came after the start

    still = run(lambda k, obs, p: jnp.zeros((7, 2)))
    start = np.asarray(still.pos)[0, :6]
    gaps = np.linalg.norm(start[:, None] - start[None], axis=-1) + np.diag(np.full(6, np.inf))
    assert float(still.motion.min_separation) == pytest.approx(gaps.min(), rel=1e-6)
    assert float(still.motion.path_length) == 0.0 and float(still.motion.effort) == 0.0
    assert float(still.motion.outside) == 1.0
    # one agent creeping at a constant 0.01 m/s^2 toward its neighbour: 0.72 m in 12 s, the
    # closest approach at the last sample, effort a on one agent of six
    creep = run(lambda k, obs, p: jnp.zeros((7, 2)).at[0, 0].set(0.01))
    moved = start.copy()
    moved[0, 0] += 0.5 * 0.01 * (steps * dt) ** 2
    gaps = np.linalg.norm(moved[:, None] - moved[None], axis=-1) + np.diag(np.full(6, np.inf))
    assert float(creep.motion.min_separation) == pytest.approx(gaps.min(), rel=1e-5)
    assert gaps.min() < np.linalg.norm(start[0] - start[1]) - 0.7  # closest at the end
    assert float(creep.motion.path_length) == pytest.approx(0.72 / 6, rel=1e-4)
    assert float(creep.motion.effort) == pytest.approx(0.01 / 6, rel=1e-4)


@pytest.mark.slow
def test_controller_gains_option(tmp_path, capsys):
    """--controller sets the baseline column's gains (eqn:fi) and records them."""
    from jaxcover.controller import ControllerConfig
    from jaxcover.methods import parse_controller

    assert parse_controller("paper") == ControllerConfig(c=0.5, a_h=1.0, a_i=1.0)
    assert parse_controller("calibrated") == ControllerConfig()
    assert parse_controller("a_h=2, c=0.2") == ControllerConfig(c=0.2, a_h=2.0)
    for bad, msg in [
        ("gain=1", "unknown controller setting 'gain'"),
        ("c", "controller setting c needs a float value"),
        ("c=1,c=2", "c given twice"),
        ("a_i=x", "a_i needs a float value"),
        ("a_h=nan", "finite and >= 0"),
        ("c=0", "damping c must be > 0"),
        ("", "empty"),
    ]:
        with pytest.raises(ValueError, match=msg):
            parse_controller(bad)
    with pytest.raises(
        SystemExit, match="--controller: unknown controller setting 'obs_direction'"
    ):
        main(["--controller", "obs_direction=inward", "--no-figures"])
    data, _ = _run_controller_gains(tmp_path, "controller", "--controller", "paper")
    assert data["controller"] == {"c": 0.5, "a_h": 1.0, "a_i": 1.0, "noise": 0.0}
    assert "controller column runs eqn:fi with c=0.5, a_h=1, a_i=1" in capsys.readouterr().out


def _run_controller_gains(tmp_path, policy, *extra):
    out = tmp_path / f"r{len(extra)}.json"
    args = ["--policy", policy, "--episodes", "3", "--agents", "9", "--domains", "square"]
    main([*args, "--no-figures", "--out", str(tmp_path / "o"), "--json", str(out), *extra])
    data = json.loads(out.read_text())
    return data, {r["method"]: r for r in data["rows"]}


@pytest.mark.slow
def test_controller_gains_leave_a_residual_actor_unchanged(tmp_path):
    """A residual actor keeps the base it was trained with, so its rows do not change."""
    from jaxcover.methods import RESIDUAL_POLICY

    if not os.path.exists(RESIDUAL_POLICY):
        pytest.skip("no shipped policy")
    base, rows = _run_controller_gains(tmp_path, RESIDUAL_POLICY)
    paper, rows_p = _run_controller_gains(tmp_path, RESIDUAL_POLICY, "--controller", "paper")
    assert base["controller"] == {"c": 2.0, "a_h": 8.0, "a_i": 8.0, "noise": 0.0}
    assert paper["controller"] == {"c": 0.5, "a_h": 1.0, "a_i": 1.0, "noise": 0.0}
    # the residual actor runs on its own base: only its comparisons with the column change
    vs_column = lambda k: "ratio" in k or "paired" in k or k == "meets_paper_claim"
    own = lambda r: {k: v for k, v in r.items() if not vs_column(k)}
    assert {"success_rate", "convergence_time_mean", "per_domain"} <= set(own(rows["policy"]))
    assert own(rows_p["policy"]) == own(rows["policy"])
    assert (
        rows_p["controller"]["convergence_time_mean"] != rows["controller"]["convergence_time_mean"]
    )


@pytest.mark.slow
def test_eval_default_columns(tmp_path, monkeypatch):
    """The default table: the controller beside each shipped method, named by how it was
    trained; an actor without the range sensor runs on the first 8 columns of s^i and gets the
    numbers it gets alone."""
    from jaxcover import evalcli

    pols = os.path.join(os.path.dirname(os.path.dirname(__file__)), "policies")
    no_rays, rays = os.path.join(pols, "fast_ppo.msgpack"), os.path.join(pols, "residual.msgpack")
    monkeypatch.setattr(evalcli, "DEFAULT_COLUMNS", (("A (BC + PPO)", no_rays), ("B", rays)))
    args = ["--episodes", "4", "--agents", "6", "--domains", "pentagon", "--no-figures"]
    both, alone = tmp_path / "both.json", tmp_path / "alone.json"
    main(args + ["--out", str(tmp_path / "o1"), "--json", str(both)])
    main(args + ["--policy", no_rays, "--out", str(tmp_path / "o2"), "--json", str(alone)])
    rows = {r["method"]: r for r in json.loads(both.read_text())["rows"]}
    assert set(rows) == {"controller", "A (BC + PPO)", "B"}
    single = {r["method"]: r for r in json.loads(alone.read_text())["rows"]}
    for k in ("success_rate", "convergence_time_mean"):
        assert rows["A (BC + PPO)"][k] == single["policy"][k]
    # every number of the controller's: two runs of main give the same row (deterministic)
    assert rows["controller"] == single["controller"]
    with pytest.raises(SystemExit, match="one policy"):
        main(args + ["--layout", "switch"])


def test_controller_names():
    from jaxcover.controller import ControllerConfig
    from jaxcover.methods import controller_name

    assert controller_name(ControllerConfig()) == "controller"
    assert controller_name(ControllerConfig(c=0.5, a_h=1, a_i=1)) == "controller (paper gains)"
    assert controller_name(ControllerConfig(c=1.0)) == "controller (c=1, a_h=8, a_i=8, noise=0)"


@pytest.mark.slow
def test_eval_default_columns_with_another_base(tmp_path, monkeypatch):
    """A residual column on other controller gains than the table's controller comes with its
    base controller's column, whose row is the one ``--policy`` alone gives."""
    from jaxcover import evalcli
    from jaxcover.methods import MAPPO_POLICY, RESIDUAL_POLICY

    cols = (("M (BC + PPO)", MAPPO_POLICY), ("R", RESIDUAL_POLICY))
    monkeypatch.setattr(evalcli, "DEFAULT_COLUMNS", cols)
    args = ["--episodes", "4", "--agents", "6", "--domains", "pentagon", "--no-figures"]
    both, alone = tmp_path / "both.json", tmp_path / "alone.json"
    main(args + ["--out", str(tmp_path / "o1"), "--json", str(both)])
    main(args + ["--policy", MAPPO_POLICY, "--out", str(tmp_path / "o2"), "--json", str(alone)])
    rows = {r["method"]: r for r in json.loads(both.read_text())["rows"]}
    assert list(rows) == ["controller", "controller (paper gains)", "M (BC + PPO)", "R"]
    single = {r["method"]: r for r in json.loads(alone.read_text())["rows"]}
    for k in ("success_rate", "convergence_time_mean"):
        assert rows["controller (paper gains)"][k] == single["controller"][k]
        assert rows["M (BC + PPO)"][k] == single["policy"][k]


def test_compilation_cache_dir_follows_the_environment():
    assert parallel.compilation_cache_dir({"JAXCOVER_XLA_CACHE": "/x/y"}) == "/x/y"
    for off in ("off", "", "0", " OFF "):
        assert parallel.compilation_cache_dir({"JAXCOVER_XLA_CACHE": off}) is None
    assert parallel.compilation_cache_dir({"XDG_CACHE_HOME": "/c"}) == "/c/jaxcover/xla"


def test_concurrent_evaluation_gives_the_sequential_rows():
    """evaluate launches every (n, method) before reading results, planned methods in threads:
    the rows are those of one-after-the-other evaluation, value for value."""
    import jax

    from jaxcover.controller import make_controller_policy
    from jaxcover.env import CoverageEnv, EnvConfig
    from jaxcover.layout import LayoutConfig, PlannedPolicy

    env = CoverageEnv(EnvConfig(max_agents=6))
    ctrl = make_controller_policy()
    small = LayoutConfig(grid=16, lloyd_iters=8, descent_steps=40, restarts=4)
    pols = {
        "controller": ctrl,
        "plain": lambda k, o, p: ctrl(k, o, p),  # the vmapped-env path
        "planned": PlannedPolicy("switch", small, policy=ctrl),
    }
    doms, key = [D.pentagon(), D.hexagon()], jax.random.PRNGKey(3)
    run = lambda c: EV.evaluate(env, pols, doms, (4, 6), 6, key, concurrent=c)[0]
    seq, con = run(False), run(True)
    assert [(r["method"], r["agents"]) for r in seq] == [(r["method"], r["agents"]) for r in con]
    assert len(seq) == 6 and any(r["success_rate"] > 0 for r in seq)
    for a, b in zip(seq, con, strict=True):
        assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
