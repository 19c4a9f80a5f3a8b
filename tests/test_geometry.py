"""jaxcover.geometry against shapely (and the NumPy reference) on thousands of polygons.

All JAX queries go through a few jitted functions with fixed shapes (polygons padded to
``V`` vertices, point batches padded to ``P``), so the whole file compiles only a handful of
times. Tolerances are 1e-5 of the domain size (float32 arithmetic on float32 vertices), and
far-away points are compared relative to their distance.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference_numpy as ref
import shapely
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from jaxcover import batched, domains, env, geometry

V = 64  # vertex padding for every polygon in the batch tests
P = 128  # points per polygon
B = 64  # polygons per jitted batch call
TOL = 1e-5  # relative to domain size

_bf_batch = jax.jit(jax.vmap(geometry.boundary_features))  # (B, V) polygons x (B, P) points
_bf_one = jax.jit(geometry.boundary_features)  # one polygon x (P,) points


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def _pad_points(pts, size=P):
    pts = np.asarray(pts, np.float32)
    assert len(pts) <= size
    return np.concatenate([pts, np.repeat(pts[:1], size - len(pts), axis=0)])


def _scale(v):
    return float(np.ptp(v, axis=0).max())


def _sample_points(v, rng, n_far=8):
    """Points of several kinds for polygon v (m, 2) float32-exact; returns (pts, kind)."""
    v = np.asarray(v, np.float64)
    m, s = len(v), _scale(v)
    c = v.mean(axis=0)
    w = np.roll(v, -1, axis=0)
    kinds, pts = [], []

    def add(kind, x):
        pts.append(np.asarray(x, np.float64))
        kinds.extend([kind] * len(x))

    k = rng.integers(0, m, 16)
    add("vertex", v[k])
    k = rng.integers(0, m, 16)
    t = rng.uniform(0, 1, (16, 1))
    add("edge", v[k] + t * (w[k] - v[k]))
    k = rng.integers(0, m, 32)
    t = rng.uniform(0, 1, (32, 1))
    e = w[k] - v[k]
    nrm = np.stack([-e[:, 1], e[:, 0]], 1) / np.linalg.norm(e, axis=1, keepdims=True)
    off = rng.choice([-1, 1], (32, 1)) * 10 ** rng.uniform(-4, -1, (32, 1)) * s
    add("near", v[k] + t * e + off * nrm)
    lo, hi = v.min(0) - 0.2 * s, v.max(0) + 0.2 * s
    add("box", rng.uniform(lo, hi, (P - 64 - n_far, 2)))
    ang = rng.uniform(0, 2 * np.pi, n_far)
    rad = 10 ** rng.uniform(1, np.log10(1e6 / max(s, 1e-3)), n_far) * s
    add("far", c + rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))
    pts = np.concatenate(pts).astype(np.float32)
    return pts, np.array(kinds)


def _outward_normals(v):
    """(V, 2) outward unit normals (e_y, -e_x) of the edges of counter-clockwise vertices v."""
    e = np.roll(v, -1, axis=0) - v
    return np.stack([e[:, 1], -e[:, 0]], 1) / np.linalg.norm(e, axis=1)[:, None]


def _edge_lines(v):
    """The polygon's edges as shapely LineStrings (edge k from vertex k to k + 1)."""
    w = np.roll(v, -1, axis=0)
    return np.array([shapely.LineString([a, b]) for a, b in zip(v, w, strict=True)])


def _check_against_shapely(v32, pts, kinds, feats):
    """One polygon: v32 the float32 vertices (as float64), pts (P, 2) float32, feats numpy."""
    s = _scale(v32)
    poly = shapely.Polygon(v32)
    ring = poly.exterior
    p64 = pts.astype(np.float64)
    d_ref = shapely.distance(shapely.points(p64), ring)
    far = kinds == "far"
    tol = TOL * (s + np.where(far, d_ref, 0.0))
    # Distance and the projection (distance of P(p) to the ring, and |p - P(p)|).
    np.testing.assert_array_less(np.abs(feats.dist - d_ref), tol)
    proj = p64 - feats.d.astype(np.float64)
    on_ring = shapely.distance(shapely.points(proj), ring)
    np.testing.assert_array_less(on_ring, tol)
    np.testing.assert_array_less(np.abs(np.linalg.norm(p64 - proj, axis=1) - d_ref), tol)
    # Internal consistency.
    for x in (feats.d, feats.dist, feats.unit, feats.signed, feats.indicator):
        assert np.all(np.isfinite(x))
    np.testing.assert_array_equal(feats.indicator, np.where(feats.inside, -1.0, 1.0))
    np.testing.assert_allclose(feats.signed, feats.indicator * feats.dist, rtol=0, atol=0)
    np.testing.assert_allclose(np.linalg.norm(feats.unit, axis=1), 1.0, atol=1e-5)
    # on the boundary (within the library's float32 tolerance of an edge, |d| = 0 included):
    # the outward normal of an edge through the point
    normals = _outward_normals(v32)  # counter-clockwise (make_polygon)
    mag = np.maximum(np.abs(p64).max(axis=1), np.abs(proj).max(axis=1))
    for i in np.flatnonzero(feats.dist <= 1e-6 * mag):
        through = shapely.distance(shapely.points(p64[i]), _edge_lines(v32)) <= TOL * s
        gap = np.abs(normals[through] - feats.unit[i]).max(axis=1).min()
        assert gap < 1e-5, (i, p64[i], feats.unit[i])
    # Exact vertices: distance exactly zero, and on the boundary counts as outside.
    vert = kinds == "vertex"
    np.testing.assert_array_equal(feats.dist[vert], 0.0)
    np.testing.assert_array_equal(feats.indicator[vert], 1.0)
    # Inside/outside away from the boundary.
    clear = d_ref > TOL * s
    inside_ref = shapely.contains_xy(poly, p64[:, 0], p64[:, 1])
    np.testing.assert_array_equal(feats.inside[clear], inside_ref[clear])
    assert not np.any(feats.inside[far])
    return clear.sum()


def _run_batch(polys_np, seed):
    """polys_np: list of float64 (m, 2) vertex arrays. Checks every polygon; returns #checked."""
    rng = np.random.default_rng(seed)
    checked = 0
    for start in range(0, len(polys_np), B):
        chunk = polys_np[start : start + B]
        padded = chunk + [chunk[0]] * (B - len(chunk))
        pgons = [geometry.make_polygon(v, V) for v in padded]
        v32 = [geometry.polygon_vertices_np(pg).astype(np.float64) for pg in pgons]
        samples = [_sample_points(v, rng) for v in v32]
        pts = np.stack([p for p, _ in samples])
        feats = _np(_bf_batch(geometry.stack_polygons(pgons), jnp.asarray(pts)))
        for b in range(len(chunk)):
            fb = jax.tree.map(lambda x, b=b: x[b], feats)
            checked += _check_against_shapely(v32[b], pts[b], samples[b][1], fb)
    return checked


# ------------------------------------------------------------------------------------------
# Bulk comparisons against shapely
# ------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_random_domains_vs_shapely():
    """1024 seeded random polygons (10..48 vertices), both orientations."""
    polys = []
    for seed in range(1024):
        v = domains.random_polygon(seed, n_vertices=10 + seed % 39).vertices
        polys.append(v[::-1].copy() if seed % 2 else v)  # CW for odd seeds
    assert _run_batch(polys, seed=1) > 1024 * 50


def _random_convex(rng):
    s = 10 ** rng.uniform(-1, 2)
    c = rng.uniform(-3, 3, 2) * s
    k = int(rng.integers(3, 40))
    pts = c + s * rng.normal(size=(k, 2)) * rng.uniform(0.2, 1.0, 2)
    hull = shapely.MultiPoint(pts).convex_hull
    v = np.asarray(hull.exterior.coords)[:-1]
    return v if rng.uniform() < 0.5 else v[::-1].copy()


@pytest.mark.slow
def test_random_convex_vs_shapely():
    rng = np.random.default_rng(7)
    polys = []
    while len(polys) < 1024:
        v = _random_convex(rng)
        try:
            geometry.validate_vertices(v)
        except ValueError:
            continue
        polys.append(v)
    assert _run_batch(polys, seed=2) > 1024 * 50


def test_builtin_domains_vs_shapely():
    polys = [d.vertices for d in domains.train_domains() + domains.heldout_domains()]
    assert _run_batch(polys, seed=3) > 0


@st.composite
def star_polygons(draw):
    """Star-shaped polygons: increasing angles, positive radii, any scale and offset."""
    n = draw(st.integers(3, V))
    w = np.array(draw(st.lists(st.floats(0.05, 1.0), min_size=n, max_size=n)))
    rad = np.array(draw(st.lists(st.floats(0.05, 1.0), min_size=n, max_size=n)))
    phase = draw(st.floats(0, 2 * np.pi))
    scale = 10 ** draw(st.floats(-2, 3))
    offset = np.array(draw(st.tuples(st.floats(-3, 3), st.floats(-3, 3))))
    ang = phase + 2 * np.pi * np.cumsum(w) / np.sum(w)
    v = scale * (offset + rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))
    if draw(st.booleans()):
        v = v[::-1].copy()
    return v


def _polygon_or_skip(v):
    """The padded polygon of a drawn vertex list and its float32 vertices as float64; drawn
    lists that make_polygon rejects (e.g. a collinear star) are skipped."""
    try:
        pg = geometry.make_polygon(v, V)
    except ValueError:
        assume(False)
    return pg, geometry.polygon_vertices_np(pg).astype(np.float64)


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@pytest.mark.slow
@given(v=star_polygons(), seed=st.integers(0, 2**32 - 1))
def test_star_polygons_vs_shapely_and_reference(v, seed):
    pg, v32 = _polygon_or_skip(v)
    pts, kinds = _sample_points(v32, np.random.default_rng(seed))
    feats = _np(_bf_one(pg, jnp.asarray(pts)))
    _check_against_shapely(v32, pts, kinds, feats)
    # The independent NumPy reference agrees too (float64 on the same float32 inputs).
    r = ref.boundary(pts.astype(np.float64), v32)
    s = _scale(v32)
    tol = TOL * (s + np.where(kinds == "far", r.dist, 0.0))
    np.testing.assert_array_less(np.abs(feats.dist - r.dist), tol)
    clear = r.dist > TOL * s
    np.testing.assert_array_equal(feats.inside[clear], r.inside[clear])


def test_reference_matches_shapely():
    """Sanity check of the NumPy reference itself."""
    rng = np.random.default_rng(0)
    for seed in range(50):
        v = domains.random_polygon(seed + 500).vertices
        pts = rng.uniform(v.min(0) - 3, v.max(0) + 3, (200, 2))
        r = ref.boundary(pts, v)
        poly = shapely.Polygon(v)
        np.testing.assert_allclose(
            r.dist, shapely.distance(shapely.points(pts), poly.exterior), atol=1e-12
        )
        np.testing.assert_array_equal(r.inside, shapely.contains_xy(poly, pts[:, 0], pts[:, 1]))
        for p in pts[:10]:  # scalar helpers agree with the vectorised ones
            q, dd = ref.project_to_boundary(p, v)
            assert abs(dd - shapely.distance(shapely.Point(p), poly.exterior)) < 1e-12
            assert ref.crossing_number_inside(p, v) == poly.contains(shapely.Point(p))
    assert abs(ref.polygon_area(v) - poly.area) < 1e-9


# ------------------------------------------------------------------------------------------
# Special points
# ------------------------------------------------------------------------------------------


def _square_and_random():
    return [domains.square().polygon(V), domains.random_polygon(5).polygon(V)]


def test_points_on_vertices_and_edges_finite():
    for pg in _square_and_random():
        v = geometry.polygon_vertices_np(pg)
        w = np.roll(v, -1, axis=0)
        mids = 0.5 * (v + w)
        thirds = v + (w - v) / 3.0
        pts = np.concatenate([v, mids, thirds]).astype(np.float32)
        f = _np(_bf_one(pg, jnp.asarray(_pad_points(pts))))
        for x in jax.tree.leaves(f):
            assert np.all(np.isfinite(np.asarray(x, np.float64)))
        s = _scale(v)
        assert np.all(f.dist[: len(pts)] <= TOL * s)
        np.testing.assert_array_equal(f.dist[: len(v)], 0.0)
        np.testing.assert_array_equal(f.indicator[: len(v)], 1.0)
        # on a vertex d/|d| is undefined: the outward normal of one of its two edges
        normal = _outward_normals(v)
        for i in range(len(v)):
            near = [np.abs(f.unit[i] - normal[j]).max() for j in (i, i - 1)]
            assert min(near) < 1e-5, (i, f.unit[i])


def test_unit_on_the_boundary_is_the_outward_normal():
    """|d| = 0 exactly: the unit vector is the edge's outward normal (the limit of d/|d| from
    outside), for counter-clockwise and clockwise input alike; the NumPy reference agrees."""
    sq = domains.square().vertices
    pts = np.array([[5.0, 0.5], [-5.0, -1.25], [2.5, 5.0], [0.0, -5.0]], np.float32)
    want = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    for verts in (sq, sq[::-1]):
        pg = geometry.make_polygon(verts)
        assert geometry.polygon_area_np(geometry.polygon_vertices_np(pg)) > 0  # stored ccw
        f = _np(geometry.boundary_features(pg, jnp.asarray(pts)))
        np.testing.assert_array_equal(f.dist, 0.0)
        np.testing.assert_allclose(f.unit, want, atol=1e-7)
        np.testing.assert_allclose(ref.boundary(pts, verts).unit, want, atol=1e-12)
        # Two ulps inside an edge counts as on it (I = +1): the unit vector is the outward
        # normal there too, not d/|d| (inward), so U_h's force does not push the agent out.
        inner = pts - 2 * (np.spacing(np.abs(pts)) * want).astype(np.float32)
        g = _np(geometry.boundary_features(pg, jnp.asarray(inner)))
        assert np.all(g.dist > 0) and np.all(g.indicator == 1.0)
        np.testing.assert_allclose(g.unit, want, atol=1e-7)


def test_signed_distance_gradient_on_the_boundary_is_the_outward_normal():
    """[[d]] is C^1 across an edge: at |d| = 0 exactly its gradient is the outward normal (not
    the zero gradient of |d| at 0), as just inside and just outside."""
    pg = geometry.make_polygon(domains.square().vertices)
    pts = jnp.asarray([[5.0, 0.5], [-5.0, -1.25], [2.5, 5.0], [0.0, -5.0]], jnp.float32)
    want = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    grad = jax.jit(jax.grad(lambda x: jnp.sum(geometry.signed_distance(pg, x))))
    np.testing.assert_array_equal(_np(geometry.boundary_features(pg, pts)).dist, 0.0)
    for shift in (0.0, -1e-3, 1e-3):  # on, inside, outside
        np.testing.assert_allclose(np.asarray(grad(pts + shift * want)), want, atol=1e-6)


def test_signed_distance_gradient_within_the_tolerance_band_is_the_outward_normal():
    """Within float32 rounding of an edge (on the boundary by the tolerance, but |d| > 0) the
    gradient is the normal alone: adding the normal to |d|'s own gradient gave 2n just outside
    and about 0 just inside."""
    pg = geometry.make_polygon(domains.square().vertices)
    grad = jax.jit(jax.grad(lambda x: jnp.sum(geometry.signed_distance(pg, x))))
    for y in (-5.0 - 2e-6, -5.0 - 5e-7, -5.0 + 5e-7, -5.0 + 2e-6):
        p = jnp.asarray([0.3, y], jnp.float32)
        f = _np(geometry.boundary_features(pg, p))
        assert f.dist > 0 and f.indicator == 1.0  # inside the band, not on the edge exactly
        np.testing.assert_allclose(np.asarray(grad(p)), [0.0, -1.0], atol=1e-6)


def test_points_on_an_edge_through_the_origin_count_as_on_the_boundary():
    """The rounding of the nearest point scales with the edge's endpoints, not with the point:
    float32 points on the edge (5, 8) -> (0, 0) near the origin were read as inside, with d / |d|
    rounding noise along the edge instead of the outward normal."""
    pg = geometry.make_polygon([[0.0, 0.0], [10.0, 0.0], [5.0, 8.0]])
    s = np.sort(10 ** np.random.default_rng(0).uniform(-3, 0, 400))
    pts = (s[:, None] * np.array([5.0, 8.0])).astype(np.float32)
    f = _np(jax.jit(geometry.boundary_features)(pg, jnp.asarray(pts)))
    normal = np.array([-8.0, 5.0]) / np.hypot(8.0, 5.0)
    np.testing.assert_array_equal(f.indicator, 1.0)
    np.testing.assert_allclose(f.unit, np.broadcast_to(normal, f.unit.shape), atol=1e-5)
    # the batch-minor kernel reads them the same way
    cfg = env.EnvConfig(max_agents=2)
    bp = batched.from_env_params(env.stack_params([env.make_params(cfg, pg, 2)] * len(pts)))
    xy = np.stack([pts, pts[::-1]])  # (A, B, 2)
    z = jnp.zeros(xy.shape[:2])
    px, py = jnp.asarray(xy[..., 0]), jnp.asarray(xy[..., 1])
    _, inside, _ = batched._observe(cfg, bp, px, py, z, z, jnp.ones_like(z, bool))
    assert not np.any(np.asarray(inside))


def test_gradient_finite_on_boundary():
    pg = domains.random_polygon(5).polygon(V)
    v = geometry.polygon_vertices_np(pg)
    pts = np.concatenate([v[:4], 0.5 * (v[:4] + v[1:5])]).astype(np.float32)
    g = jax.jit(jax.grad(lambda x: jnp.sum(geometry.signed_distance(pg, x))))(jnp.asarray(pts))
    assert np.all(np.isfinite(np.asarray(g)))


def test_exact_edge_points_count_as_outside():
    pg = domains.square().polygon(V)
    x = np.random.default_rng(0).uniform(-5, 5, P // 2).astype(np.float32)
    bottom = np.stack([x, np.full_like(x, -5)], 1)  # e.g. (1.3696169, -5) is reported inside
    left = np.stack([np.full_like(x, -5), x], 1)
    pts = np.concatenate([bottom, left])
    f = _np(_bf_one(pg, jnp.asarray(pts)))
    np.testing.assert_array_equal(f.indicator, 1.0)


def test_exact_edge_points_have_zero_distance_axis_aligned():
    """Axis-aligned edges: the distance error is at most one float32 ulp of the coordinate."""
    pg = domains.square().polygon(V)
    x = np.linspace(-5, 5, 41, dtype=np.float32)
    pts = np.concatenate(
        [np.stack([x, np.full_like(x, -5)], 1), np.stack([np.full_like(x, 5), x], 1)]
    )[:P]
    f = _np(_bf_one(pg, jnp.asarray(_pad_points(pts))))
    assert np.all(f.dist[: len(pts)] <= 2 * np.spacing(np.float32(5)))


def test_far_points_finite_and_outside():
    for pg in _square_and_random():
        v = geometry.polygon_vertices_np(pg).astype(np.float64)
        ang = np.linspace(0, 2 * np.pi, P, endpoint=False)
        pts = (1e6 * np.stack([np.cos(ang), np.sin(ang)], 1)).astype(np.float32)
        f = _np(_bf_one(pg, jnp.asarray(pts)))
        for x in jax.tree.leaves(f):
            assert np.all(np.isfinite(np.asarray(x, np.float64)))
        assert not f.inside.any()
        np.testing.assert_array_equal(f.indicator, 1.0)
        d_ref = shapely.distance(shapely.points(pts.astype(np.float64)), shapely.LinearRing(v))
        np.testing.assert_allclose(f.dist, d_ref, rtol=1e-5)
        np.testing.assert_allclose(np.linalg.norm(f.unit, axis=1), 1.0, atol=1e-5)
        # The unit vector points away from the domain.
        assert np.all(np.sum(f.unit * pts, axis=1) > 0)


# ------------------------------------------------------------------------------------------
# API properties: jit/vmap, padding, orientation, shapes
# ------------------------------------------------------------------------------------------


def _probe_points(v, seed=0):
    return _sample_points(np.asarray(v, np.float64), np.random.default_rng(seed))[0]


def _assert_features_close(a, b, s):
    """Same features up to float32 rounding (jit fuses ops differently from eager); the
    inside flag and the unit vector are compared only off the boundary."""
    np.testing.assert_allclose(a.dist, b.dist, rtol=1e-6, atol=TOL * s)
    np.testing.assert_allclose(a.d, b.d, rtol=1e-6, atol=TOL * s)
    clear = (a.dist > TOL * s) & (b.dist > TOL * s)
    np.testing.assert_array_equal(a.inside[clear], b.inside[clear])
    np.testing.assert_array_equal(a.indicator[clear], b.indicator[clear])
    np.testing.assert_allclose(a.signed[clear], b.signed[clear], rtol=1e-6, atol=TOL * s)
    np.testing.assert_allclose(a.unit[clear], b.unit[clear], rtol=0, atol=1e-3)


def test_jit_vmap_and_eager_agree():
    pgons = [domains.random_polygon(s).polygon(V) for s in range(4)]
    verts = [geometry.polygon_vertices_np(pg) for pg in pgons]
    pts = np.stack([_probe_points(v, k) for k, v in enumerate(verts)])
    batched = _np(_bf_batch(geometry.stack_polygons(pgons), jnp.asarray(pts)))
    for k, pg in enumerate(pgons):
        one = _np(_bf_one(pg, jnp.asarray(pts[k])))
        eager = _np(geometry.boundary_features(pg, jnp.asarray(pts[k])))
        row = jax.tree.map(lambda x, k=k: x[k], batched)
        # vmapped and single jitted calls compile to the same per-point arithmetic.
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(row), strict=True):
            np.testing.assert_array_equal(a, b)
        _assert_features_close(one, eager, _scale(verts[k]))


def test_leading_shapes_and_wrappers():
    pg = domains.pentagon().polygon(V)
    pts = jnp.asarray(np.random.default_rng(0).uniform(-6, 6, (3, 5, 2)), jnp.float32)

    @jax.jit
    def all_queries(pg, pts):
        return (
            geometry.boundary_features(pg, pts),
            geometry.signed_distance(pg, pts),
            geometry.contains(pg, pts),
            geometry.boundary_projection(pg, pts),
            geometry.signed_distance(pg, pts[0, 0]),
        )

    f, sd, inside, proj, one = _np(all_queries(pg, pts))
    assert f.d.shape == (3, 5, 2) and f.dist.shape == (3, 5) and f.unit.shape == (3, 5, 2)
    assert f.inside.dtype == bool and f.indicator.shape == (3, 5)
    np.testing.assert_array_equal(sd, f.signed)
    np.testing.assert_array_equal(inside, f.inside)
    np.testing.assert_allclose(proj, np.asarray(pts) - f.d, atol=1e-6)
    assert one.shape == () and float(one) == float(f.signed[0, 0])


_bf_by_size: dict[int, object] = {}


def _bf_sized(pg, pts):
    fn = _bf_by_size.setdefault(pg.max_vertices, jax.jit(geometry.boundary_features))
    return _np(fn(pg, pts))


@pytest.mark.parametrize(
    "dom", [domains.square(), domains.random_polygon(11)], ids=lambda d: d.name
)
def test_padding_gives_identical_results(dom):
    m = len(dom.vertices)
    pts = jnp.asarray(_probe_points(dom.vertices))
    base = _bf_sized(geometry.make_polygon(dom.vertices), pts)
    for mv in (m + 1, 2 * m, V):
        pg = geometry.make_polygon(dom.vertices, mv)
        assert pg.max_vertices == mv and int(pg.mask.sum()) == m
        out = _bf_sized(pg, pts)
        for a, b in zip(jax.tree.leaves(base), jax.tree.leaves(out), strict=True):
            np.testing.assert_array_equal(a, b)
    # Area is unaffected by padding too.
    areas = [float(geometry.polygon_area(geometry.make_polygon(dom.vertices, mv))) for mv in (m, V)]
    np.testing.assert_allclose(areas, dom.area, rtol=1e-6)
    # pad_polygon re-pads to the same thing.
    np.testing.assert_array_equal(
        geometry.pad_polygon(geometry.make_polygon(dom.vertices), V).vertices,
        geometry.make_polygon(dom.vertices, V).vertices,
    )


def test_cw_and_ccw_agree():
    for seed in range(8):
        v = domains.random_polygon(seed + 40).vertices
        ccw, cw = geometry.make_polygon(v, V), geometry.make_polygon(v[::-1], V)
        assert geometry.polygon_area_np(v) > 0 > geometry.polygon_area_np(v[::-1])
        pts = jnp.asarray(_probe_points(v, seed))
        a, b = _np(_bf_one(ccw, pts)), _np(_bf_one(cw, pts))
        s = _scale(v)
        np.testing.assert_allclose(a.dist, b.dist, atol=TOL * s)
        clear = a.dist > TOL * s
        np.testing.assert_array_equal(a.inside[clear], b.inside[clear])
        np.testing.assert_allclose(
            float(geometry.polygon_area(ccw)), float(geometry.polygon_area(cw)), rtol=1e-6
        )


# ------------------------------------------------------------------------------------------
# make_polygon validation
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "verts, match",
    [
        ([[0, 0], [1, 0]], "at least 3"),
        ([[0, 0], [1, 0], [0, 0]], "at least 3"),  # closed ring of 2
        ([[0, 0], [1, 0], [np.nan, 1]], "NaN or infinite"),
        ([[0, 0], [1, 0], [np.inf, 1]], "NaN or infinite"),
        ([[0, 0], [1, 1], [2, 2]], "zero"),
        ([[0, 0], [1, 1], [2, 2], [3, 3]], "zero"),
        # The symmetric bow-tie has zero signed area and is reported as such.
        ([[0, 0], [1, 1], [1, 0], [0, 1]], "not simple|zero"),
        ([[0, 0], [2, 2], [2, 0], [0, 1]], "not simple"),  # asymmetric bow-tie
        ([[0, 0], [2, 0], [2, 2], [1, -1], [0, 2]], "not simple"),
        ([[0, 0], [1, 0], [1, 0], [0, 1]], "duplicate consecutive"),
        ([[0, 0], [1, 0], [1, 1], [0, 1], [0, 1]], "duplicate consecutive"),
        # simple in float64, but two vertices coincide once stored as float32
        ([[0, 0], [1000, 0], [1000.00001, 1000], [1000, 1000.00001], [0, 1000]], "float32"),
        ([[0, 0, 0], [1, 0, 0], [1, 1, 0]], "shape"),
        ([0.0, 1.0, 2.0, 3.0], "shape"),
        ([[[0, 0], [1, 0], [0, 1]]], "shape"),
        ([["a", "b"], ["c", "d"], ["e", "f"]], "numeric"),
    ],
)
def test_make_polygon_rejects(verts, match):
    with pytest.raises(ValueError, match=match):
        geometry.make_polygon(verts)


def test_make_polygon_max_vertices_too_small():
    with pytest.raises(ValueError, match="max_vertices"):
        geometry.make_polygon(domains.square().vertices, 3)


def test_make_polygon_accepts_closed_ring_and_both_orientations():
    sq = domains.square().vertices
    a = geometry.make_polygon(np.concatenate([sq, sq[:1]]))
    assert a.max_vertices == 4
    np.testing.assert_array_equal(a.vertices, geometry.make_polygon(sq).vertices)
    b = geometry.make_polygon(sq[::-1])
    assert bool(b.mask.all()) and b.vertices.dtype == jnp.float32


_rays_one = jax.jit(geometry.ray_distances, static_argnums=(2, 3))


def _shapely_rays(ring, pts, n_rays, max_range):
    """Reference range readings: nearest intersection of each ray segment with the boundary
    ``ring`` (a shapely LinearRing)."""
    ang = 2 * np.pi * np.arange(n_rays) / n_rays
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    out = np.full((len(pts), n_rays), max_range)
    for i, p in enumerate(pts):
        for k, u in enumerate(dirs):
            hit = shapely.LineString([p, p + max_range * u]).intersection(ring)
            xy = shapely.get_coordinates(hit)
            if len(xy):
                out[i, k] = np.min(np.linalg.norm(xy - p, axis=1))
    return out


def _grazing(verts, pts, n_rays, tol):
    """(P, K) rays that touch a vertex without crossing there: within ``tol`` of a vertex whose
    two neighbours lie on the same side of the ray. The first hit jumps there (the reading is
    the tip's distance or the next edge's), so float32 rounding decides it and no reference
    can: shapely on the float64 ray missed a tip 3.6e-7 away that the kernel counted (0.079
    against 3.087) in one hypothesis draw."""
    ang = 2 * np.pi * np.arange(n_rays) / n_rays
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)  # (K, 2)
    prev, nxt = np.roll(verts, 1, 0), np.roll(verts, -1, 0)
    cross = lambda u, w: u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0]
    out = np.zeros((len(pts), n_rays), bool)
    for i, p in enumerate(pts):
        w = verts - p  # (V, 2)
        for k, u in enumerate(dirs):
            along = w @ u
            near = (along > 0) & (np.abs(cross(u, w)) < tol)  # the ray passes the vertex
            same_side = cross(u, prev - p) * cross(u, nxt - p) > 0  # tangent there
            out[i, k] = np.any(near & same_side)
    return out


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(v=star_polygons(), seed=st.integers(0, 2**32 - 1))
def test_ray_distances_vs_shapely(v, seed):
    pg, v32 = _polygon_or_skip(v)
    s = _scale(v32)
    rng = np.random.default_rng(seed)
    lo, hi = v32.min(0) - 0.5 * s, v32.max(0) + 0.5 * s
    pts = rng.uniform(lo, hi, (24, 2)).astype(np.float32).astype(np.float64)
    ring = shapely.LinearRing(v32)
    pts = pts[[ring.distance(shapely.Point(p)) > 1e-3 * s for p in pts]]
    assume(len(pts) > 0)
    max_range = 2.0 * s
    got = np.asarray(_rays_one(pg, jnp.asarray(pts, jnp.float32), 16, max_range))
    want = _shapely_rays(ring, pts, 16, max_range)
    ok = ~_grazing(v32.astype(np.float64), pts, 16, 1e-5 * s)  # every other ray is compared
    np.testing.assert_allclose(got[ok], want[ok], atol=1e-4 * s, rtol=0)
    assert np.isfinite(got).all()


def test_ray_distances_square_and_padding():
    """Readings from the square's centre and a corner region; padding vertices change nothing."""
    sq = domains.square().polygon()
    pts = jnp.array([[0.0, 0.0], [4.0, -3.0], [20.0, 0.0]])
    r = np.asarray(geometry.ray_distances(sq, pts, 4, 30.0))
    np.testing.assert_allclose(r[0], [5, 5, 5, 5], atol=1e-5)
    np.testing.assert_allclose(r[1], [1, 8, 9, 2], atol=1e-5)
    np.testing.assert_allclose(r[2], [30, 30, 15, 30], atol=1e-5)  # outside: the -x ray hits
    padded = geometry.pad_polygon(sq, 40)
    np.testing.assert_allclose(np.asarray(geometry.ray_distances(padded, pts, 4, 30.0)), r)
