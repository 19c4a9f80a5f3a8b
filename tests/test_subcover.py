"""Minimum attainable Phi (jaxcover.subcover) on the known square cases."""

import json

import jax
import numpy as np
import pytest

from jaxcover import domains, subcover


def _five_in_square_analytic(side=10.0):
    """Phi of the best symmetric 4-corners + centre layout of 5 agents in the square.

    Corners at (+-a, +-a), one agent at the centre: Phi(a) = 4 (a - (h - l_d/2))^2
    + 4 (l_d - sqrt(2) a)^2 with h = side/2 (U_h doubled per agent, each pair twice);
    minimised in closed form.
    """
    h, ld = side / 2, np.sqrt(side * side / 5)
    b = h - ld / 2
    a = (b + np.sqrt(2) * ld) / 3.0
    return 4 * (a - b) ** 2 + 4 * (ld - np.sqrt(2) * a) ** 2


def test_five_agents_square_not_feasible():
    sq = domains.square().polygon()
    phi = subcover.min_potential(sq, 5, jax.random.PRNGKey(0), starts=16, steps=400)
    ref = _five_in_square_analytic()  # 0.4231
    assert abs(ref - 0.4231) < 1e-3
    assert ref - 1e-3 < phi < ref + 0.02
    assert phi > subcover.PHI_THRESHOLD


def test_nine_agents_square_reaches_zero():
    sq = domains.square().polygon()
    phi, pos = subcover.min_potential(
        sq, 9, jax.random.PRNGKey(0), starts=16, steps=400, return_positions=True
    )
    assert phi < 1e-3
    # The 3x3 grid with spacing l_d = 10/3.
    xs = np.sort(np.round(pos[:, 0] / (10 / 3)))
    np.testing.assert_allclose(np.sort(pos[:, 0]), xs * 10 / 3, atol=0.05)


def test_table_flags():
    table = subcover.subcover_table(
        [domains.square()], [5, 9], jax.random.PRNGKey(1), starts=16, steps=400
    )
    assert not table[("square", 5)].feasible
    assert table[("square", 9)].feasible
    assert len(subcover.table_to_json(table)) == 2


@pytest.mark.slow
def test_estimate_does_not_depend_on_list_position(tmp_path):
    """A domain's min-Phi estimate is the same alone and behind another domain, so a cached
    estimate is the one any later list would have computed."""
    kw = dict(starts=4, steps=50)
    sq, hexa = domains.square(), domains.hexagon()
    alone = subcover.subcover_table([sq], [6], jax.random.PRNGKey(0), **kw)
    second = subcover.subcover_table([hexa, sq], [6], jax.random.PRNGKey(0), **kw)
    assert alone[("square", 6)].min_phi == second[("square", 6)].min_phi
    c1 = subcover.load_or_compute_table([sq], [6], str(tmp_path / "a.json"), **kw)
    c2 = subcover.load_or_compute_table([hexa, sq], [6], str(tmp_path / "b.json"), **kw)
    assert c1[("square", 6)].min_phi == c2[("square", 6)].min_phi == alone[("square", 6)].min_phi


@pytest.mark.slow
def test_shipped_entry_is_what_the_search_computes():
    """A shipped min-Phi entry is reproduced by the search itself (default settings, seed 0,
    no table, no cache), so the package's table is a cache, not a separate source of truth."""
    pent = domains.pentagon()
    shipped = subcover.load_or_compute_table([pent], [6], None)
    fresh = subcover.load_or_compute_table([pent], [6], None, shipped_path=None)
    assert abs(shipped[("pentagon", 6)].min_phi - 0.014) < 1e-3
    assert abs(fresh[("pentagon", 6)].min_phi - shipped[("pentagon", 6)].min_phi) < 1e-5


@pytest.mark.slow
def test_cache_roundtrip(tmp_path):
    path = str(tmp_path / "sub.json")
    kw = dict(starts=8, steps=200)
    t1 = subcover.load_or_compute_table([domains.square()], [9], path, **kw)
    t2 = subcover.load_or_compute_table([domains.square()], [9], path, **kw)
    assert t1[("square", 9)].min_phi == t2[("square", 9)].min_phi


def test_cache_entries_of_another_search_version_are_recomputed(tmp_path, monkeypatch):
    """A cached estimate made by another version of the search is not read: the pair is
    estimated again (and both entries are kept in the file)."""
    calls = []
    monkeypatch.setattr(subcover, "min_potential", lambda *a, **k: calls.append(a) or 0.5)
    path = tmp_path / "sub.json"
    subcover.load_or_compute_table([domains.square()], [9], str(path), shipped_path=None)
    assert len(calls) == 1
    (old_key,) = json.loads(path.read_text())
    assert old_key.endswith(f"|v={subcover.SEARCH_VERSION}")
    subcover.load_or_compute_table([domains.square()], [9], str(path), shipped_path=None)
    assert len(calls) == 1  # same version: read from the cache
    monkeypatch.setattr(subcover, "SEARCH_VERSION", subcover.SEARCH_VERSION + 1)
    got = subcover.load_or_compute_table([domains.square()], [9], str(path), shipped_path=None)
    assert len(calls) == 2 and got[("square", 9)].min_phi == 0.5
    assert len(json.loads(path.read_text())) == 2


def test_cache_writes_merge_and_never_fail_the_caller(tmp_path, monkeypatch, capsys):
    """Entries another run wrote since this one read the cache are kept; a cache that cannot
    be written is a warning, and the estimates are still returned."""
    monkeypatch.setattr(subcover, "min_potential", lambda *a, **k: 0.5)
    path = tmp_path / "sub.json"
    path.write_text("{}")
    real_read = subcover._read_cache

    def read_then_other_writer(p):  # another process adds an entry right after this one reads
        out = real_read(p)
        if p == str(path) and not out:
            path.write_text(json.dumps({"other|entry": 0.25}))
        return out

    monkeypatch.setattr(subcover, "_read_cache", read_then_other_writer)
    subcover.load_or_compute_table([domains.square()], [9], str(path), shipped_path=None)
    data = json.loads(path.read_text())
    assert data["other|entry"] == 0.25 and len(data) == 2
    a_file = tmp_path / "afile"
    a_file.write_text("keep")
    got = subcover.load_or_compute_table(
        [domains.square()], [7], str(a_file / "sub.json"), shipped_path=None
    )
    assert got[("square", 7)].min_phi == 0.5 and a_file.read_text() == "keep"
    assert "cannot write the subcover cache" in capsys.readouterr().err


def test_shipped_table_covers_builtin_domains(tmp_path, monkeypatch):
    """The package's table answers every built-in (domain, n <= 9) pair, so `python eval.py`
    estimates nothing; an unreadable user cache is ignored with a warning, never fatal."""
    builtin = domains.train_domains() + domains.heldout_domains() + domains.heldout_large_domains()
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    called = []
    monkeypatch.setattr(subcover, "min_potential", lambda *a, **k: called.append(a) or 0.0)
    table = subcover.load_or_compute_table(builtin, range(5, 10), str(bad), write=False)
    assert not called and len(table) == 5 * len(builtin)
    assert table[("square", 9)].feasible and not table[("square", 5)].feasible
    assert abs(table[("square", 5)].min_phi - 0.423) < 1e-3  # corners + centre, exact
    # a domain the package does not know is estimated and cached (atomically) in the user cache
    tri = domains.Domain("tri", np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]]))
    out = subcover.load_or_compute_table([tri], [4], str(tmp_path / "c.json"))
    assert called and out[("tri", 4)].min_phi == 0.0
    assert "tri|" in (tmp_path / "c.json").read_text()


@pytest.mark.slow
def test_descend_final_and_best_points_and_padding():
    """subcover.descend: the final point (the layout planner's) or the lowest Phi seen along
    the same descent (the search's); Phi is the env's at the returned positions; padded agents
    stay where they are; 0 steps return the start. (Phi to float32 rounding: the descent's
    compiled program may fuse the potential's multiply-adds where the eager call does not.)"""
    import jax.numpy as jnp

    from jaxcover.env import EnvConfig, make_params, total_potential

    params = make_params(EnvConfig(max_agents=6), domains.pentagon().polygon(), 5)
    mask = jnp.arange(6) < 5
    pos0 = jax.random.uniform(jax.random.PRNGKey(3), (6, 2), minval=-2.0, maxval=2.0)
    # a large step (10 m, 10 steps): Adam overshoots, so the final point is not the best seen
    run = jax.jit(
        lambda p, best: subcover.descend(p, mask, params, 10, 10.0, keep_best=best),
        static_argnums=1,
    )
    (p_fin, phi_fin), (p_best, phi_best) = run(pos0, False), run(pos0, True)
    phi_start = float(total_potential(pos0, mask, params))
    for p, phi in ((p_fin, phi_fin), (p_best, phi_best)):
        assert float(phi) == pytest.approx(float(total_potential(p, mask, params)), rel=1e-6)
        np.testing.assert_array_equal(np.asarray(p)[5], np.asarray(pos0)[5])  # padded agent
    assert float(phi_best) < float(phi_fin) and float(phi_best) < phi_start
    p0, phi0 = subcover.descend(pos0, mask, params, 0, 1.0)
    np.testing.assert_array_equal(np.asarray(p0), np.asarray(pos0))
    assert float(phi0) == pytest.approx(phi_start, rel=1e-6)


def test_cache_entries_of_other_search_settings_are_recomputed(tmp_path, monkeypatch):
    """The cache key holds the search settings: another steps, starts, lr or seed is a new
    estimate, the same ones are read back."""
    calls = []
    monkeypatch.setattr(subcover, "min_potential", lambda *a, **k: calls.append(a) or 0.5)
    path = str(tmp_path / "sub.json")
    table = lambda **kw: subcover.load_or_compute_table(
        [domains.square()], [9], path, shipped_path=None, **kw
    )
    settings = [{"steps": 50}, {"steps": 60}, {"starts": 3}, {"lr": 0.1}, {"seed": 1}]
    for i, kw in enumerate(settings):
        table(**kw)
        assert len(calls) == i + 1, kw
        table(**kw)
        assert len(calls) == i + 1, kw  # read back
    assert len(json.loads(open(path).read())) == len(settings)


@pytest.mark.slow  # ~11 s: a multi-start descent
def test_min_potential_keeps_the_best_point_seen():
    """With a step far too large the descent overshoots; the estimate is still at most Phi at
    the start point, which counts as seen."""
    from jaxcover.env import EnvConfig, make_params, total_potential

    poly, key = domains.square().polygon(), jax.random.PRNGKey(0)
    params = make_params(EnvConfig(max_agents=9), poly, 9)
    start = subcover.sample_inside(params.polygon, key, (1, 9))[0]
    phi0 = float(total_potential(start, np.ones(9, bool), params))
    for lr in (5.0, 20.0):
        got = subcover.min_potential(poly, 9, key, starts=1, steps=3, lr=lr)
        assert got <= phi0 + 1e-4, (lr, got, phi0)
