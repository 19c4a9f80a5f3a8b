"""Polygon geometry in pure JAX: boundary projection, signed distance, point-in-polygon.

A polygon is a padded vertex array. The ``m`` real vertices come first; the padding repeats
vertex 0, so every padded edge is the degenerate segment (v0, v0). A degenerate edge's nearest
point is v0, itself on the boundary, and it never crosses a horizontal ray, so distance and
inside/outside need no mask at all: polygons with different vertex counts batch together.

Conventions (paper, Sec. IV-A): ``d = p - P(p)`` points from the nearest boundary point P(p)
to the agent; the signed distance ``[[d]] = I(p) * |d|`` is positive outside, negative inside;
the indicator ``I(p)`` is +1 outside or on the boundary and -1 strictly inside.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

_TINY = 1e-12


@struct.dataclass
class Polygon:
    """A simple polygon as padded vertices (V, 2) and a mask (V,) of the real ones."""

    vertices: jax.Array
    mask: jax.Array

    @property
    def max_vertices(self) -> int:
        return self.vertices.shape[-2]


# --------------------------------------------------------------------------------------------
# Construction and validation (NumPy, outside jit)
# --------------------------------------------------------------------------------------------


def _segments_intersect(p1, p2, q1, q2, eps) -> bool:
    """Closed-segment intersection test (touching counts), robust to collinear overlap."""

    def orient(a, b, c):
        v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        return 0 if abs(v) <= eps else (1 if v > 0 else -1)

    def on_seg(a, b, c):  # c on segment ab, given collinear
        return (
            min(a[0], b[0]) - eps <= c[0] <= max(a[0], b[0]) + eps
            and min(a[1], b[1]) - eps <= c[1] <= max(a[1], b[1]) + eps
        )

    o1, o2 = orient(p1, p2, q1), orient(p1, p2, q2)
    o3, o4 = orient(q1, q2, p1), orient(q1, q2, p2)
    if o1 != o2 and o3 != o4 and 0 not in (o1, o2, o3, o4):
        return True
    if o1 == 0 and on_seg(p1, p2, q1):
        return True
    if o2 == 0 and on_seg(p1, p2, q2):
        return True
    if o3 == 0 and on_seg(q1, q2, p1):
        return True
    if o4 == 0 and on_seg(q1, q2, p2):
        return True
    return False


def polygon_area_np(vertices) -> float:
    """Signed shoelace area (positive counter-clockwise)."""
    v = np.asarray(vertices, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def validate_vertices(vertices) -> np.ndarray:
    """Check a vertex list describes a simple polygon; return it as float64 (m, 2).

    Accepts clockwise and counter-clockwise order, and a closed ring (last == first, dropped).
    Raises ValueError naming the problem otherwise.
    """
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"bad polygon: vertices are not a numeric array ({e})") from None
    if v.ndim != 2 or v.shape[-1] != 2:
        raise ValueError(f"bad polygon: vertices must have shape (m, 2), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("bad polygon: vertices contain NaN or infinite coordinates")
    if len(v) >= 2 and np.array_equal(v[0], v[-1]):
        v = v[:-1]  # closed ring
    m = len(v)
    if m < 3:
        raise ValueError(f"bad polygon: need at least 3 distinct vertices, got {m}")
    scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
    eps = 1e-12 * scale
    for k in range(m):
        if np.linalg.norm(v[k] - v[(k + 1) % m]) <= eps:
            raise ValueError(
                f"bad polygon: duplicate consecutive vertices at index {k} and {(k + 1) % m} "
                f"({v[k].tolist()})"
            )
    centred = v - v.mean(axis=0)
    if np.linalg.svd(centred, compute_uv=False)[-1] <= 1e-9 * scale * np.sqrt(m):
        raise ValueError("bad polygon: zero area (all vertices are collinear)")
    # Simple: no two non-adjacent edges touch; adjacent edges meet only at their shared vertex.
    oeps = 1e-12 * scale * scale
    for i in range(m):
        a, b = v[i], v[(i + 1) % m]
        for j in range(i + 1, m):
            c, d = v[j], v[(j + 1) % m]
            adjacent = j == i + 1 or (i == 0 and j == m - 1)
            if adjacent:
                # Shared vertex; reject folding back (collinear overlap).
                shared = b if j == i + 1 else a
                u = (a if j == i + 1 else b) - shared
                w = (d if j == i + 1 else c) - shared
                cross = u[0] * w[1] - u[1] * w[0]
                if abs(cross) <= oeps and np.dot(u, w) > 0:
                    raise ValueError(
                        f"bad polygon: edges {i} and {j} overlap (the boundary folds back on itself)"
                    )
                continue
            if _segments_intersect(a, b, c, d, oeps):
                raise ValueError(
                    f"bad polygon: not simple, edge {i} ({a.tolist()}->{b.tolist()}) intersects "
                    f"edge {j} ({c.tolist()}->{d.tolist()})"
                )
    area = abs(polygon_area_np(v))
    if area <= 1e-9 * scale * scale:
        raise ValueError(f"bad polygon: zero (or near-zero) area {area:.3g}")
    return v


def make_polygon(vertices, max_vertices: int | None = None) -> Polygon:
    """Validate ``vertices`` (m, 2) and return a :class:`Polygon` padded to ``max_vertices``,
    its vertices in counter-clockwise order (clockwise input is reversed), so that (e_y, -e_x)
    is the outward normal of every edge e."""
    v = validate_vertices(vertices)
    if polygon_area_np(v) < 0:
        v = v[::-1].copy()
    v = v.astype(np.float32).astype(np.float64)  # as stored; rounding can break simplicity
    try:
        validate_vertices(v)
    except ValueError as e:
        raise ValueError(f"{e} (once the vertices are rounded to float32, as stored)") from None
    m = len(v)
    if max_vertices is None:
        max_vertices = m
    if max_vertices < m:
        raise ValueError(f"bad polygon: {m} vertices do not fit max_vertices={max_vertices}")
    padded = np.concatenate([v, np.repeat(v[:1], max_vertices - m, axis=0)], axis=0)
    mask = np.arange(max_vertices) < m
    return Polygon(vertices=jnp.asarray(padded, jnp.float32), mask=jnp.asarray(mask))


def stack_polygons(polygons) -> Polygon:
    """Stack same-size polygons along a new leading axis (for vmapped environments)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *polygons)


def pad_polygon(polygon: Polygon, max_vertices: int) -> Polygon:
    """Re-pad an unbatched polygon to ``max_vertices`` (>= its current size)."""
    v = np.asarray(polygon.vertices)[np.asarray(polygon.mask)]
    return make_polygon(v, max_vertices)


def polygon_vertices_np(polygon: Polygon) -> np.ndarray:
    """The real vertices of an unbatched polygon as NumPy (m, 2)."""
    return np.asarray(polygon.vertices)[np.asarray(polygon.mask)]


# --------------------------------------------------------------------------------------------
# Pure JAX queries
# --------------------------------------------------------------------------------------------


def polygon_area(polygon: Polygon) -> jax.Array:
    """Unsigned shoelace area; padded (degenerate) edges add zero."""
    v = polygon.vertices
    w = jnp.roll(v, -1, axis=-2)
    return 0.5 * jnp.abs(jnp.sum(v[..., 0] * w[..., 1] - w[..., 0] * v[..., 1], axis=-1))


def _edges(polygon: Polygon):
    a = polygon.vertices
    return a, jnp.roll(a, -1, axis=-2)


def _closest_on_segment(p, a, b):
    """Nearest point to p on segment [a, b] (degenerate segments give a)."""
    ab = b - a
    t = jnp.dot(p - a, ab) / jnp.maximum(jnp.dot(ab, ab), _TINY)
    return a + jnp.clip(t, 0.0, 1.0) * ab


def _crosses(p, a, b):
    """Does the ray from p towards +x cross edge [a, b]? (crossing-number rule)"""
    straddle = (a[1] > p[1]) != (b[1] > p[1])
    dy = jnp.where(straddle, b[1] - a[1], 1.0)
    x_int = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / dy
    return straddle & (p[0] < x_int)


def _point_query(polygon: Polygon, p):
    """For one point: (nearest boundary point, squared distance, odd crossing parity, the
    nearest edge's vector b - a)."""
    a, b = _edges(polygon)
    q = jax.vmap(_closest_on_segment, in_axes=(None, 0, 0))(p, a, b)
    d2 = jnp.sum((q - p) ** 2, axis=-1)
    k = jnp.argmin(d2)
    odd = jnp.sum(jax.vmap(_crosses, in_axes=(None, 0, 0))(p, a, b)) % 2 == 1
    return q[k], d2[k], odd, b[k] - a[k]


def _map_points(fn, polygon: Polygon, points):
    points = jnp.asarray(points)
    flat = points.reshape(-1, 2)
    out = jax.vmap(fn, in_axes=(None, 0))(polygon, flat)
    lead = points.shape[:-1]
    return jax.tree.map(lambda x: x.reshape(lead + x.shape[1:]), out)


def safe_sqrt(sq):
    """sqrt of a non-negative ``sq``: 0 at 0 with a finite gradient there."""
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def safe_norm(x, axis=-1, keepdims=False):
    """Euclidean norm with a finite gradient at zero."""
    return safe_sqrt(jnp.sum(x * x, axis=axis, keepdims=keepdims))


def boundary_projection(polygon: Polygon, points) -> jax.Array:
    """Nearest boundary points P(p), shape (..., 2), for points of shape (..., 2)."""
    return _map_points(lambda poly, p: _point_query(poly, p)[0], polygon, points)


def contains(polygon: Polygon, points) -> jax.Array:
    """Strictly inside (crossing-number rule, boundary points count as outside), shape (...)."""
    q = boundary_features(polygon, points)
    return q.inside


@struct.dataclass
class BoundaryFeatures:
    """Per-point boundary quantities of the paper's Sec. IV-A."""

    d: jax.Array  # p - P(p), (..., 2)
    dist: jax.Array  # |d|, (...)
    inside: jax.Array  # strictly inside, bool (...)
    indicator: jax.Array  # I(p): +1 outside or on the boundary, -1 inside
    signed: jax.Array  # [[d]] = I(p) * |d|, positive outside
    unit: jax.Array  # d / |d|; on the boundary (within tolerance) the nearest edge's outward normal


def boundary_features(polygon: Polygon, points) -> BoundaryFeatures:
    """All boundary quantities in one pass over the edges."""

    def one(poly, p):
        q, d2, odd, e = _point_query(poly, p)
        d = p - q
        dist = safe_norm(d)
        # Points within float32 rounding of an edge count as on the boundary (outside). The
        # tolerance is relative to the magnitude of the point and of the polygon's vertices (no
        # absolute floor), so it holds for domains of any size: the rounding of q = a + t (b - a)
        # scales with the edge's endpoints, which may be far larger than q (an edge through the
        # origin). Padded vertices repeat vertex 0, so they do not change the maximum.
        scale = jnp.maximum(jnp.max(jnp.abs(p)), jnp.max(jnp.abs(poly.vertices)))
        on_boundary = dist <= 1e-6 * scale
        inside = odd & ~on_boundary
        ind = jnp.where(inside, -1.0, 1.0)
        # d/|d| is undefined on the boundary, and within the tolerance it can point inward while
        # I = +1; its limit from outside is the outward normal (counter-clockwise vertices:
        # (e_y, -e_x)), so there U_h's force (eqn:Vh) pushes inward, as just outside
        normal = jnp.stack([e[1], -e[0]]) / jnp.maximum(safe_norm(e), _TINY)
        unit = jnp.where(on_boundary, normal, d / jnp.where(on_boundary, 1.0, dist))
        # [[d]] is C^1 across the boundary with gradient the outward normal, but |d| has a zero
        # gradient at d = 0 (safe_norm) and, within the tolerance, a gradient of either sign:
        # on the boundary the value is kept (stop_gradient) and d.n - stop_gradient(d.n), exactly
        # 0 in value, carries the normal as the whole gradient (autodiff users: subcover
        # descent, differentiable rollouts).
        dn = jnp.dot(d, normal)
        # (written so that the forward expression is the one without the gradient fix)
        sg = jax.lax.stop_gradient
        kept = jnp.where(on_boundary, sg(ind * dist), ind * dist)
        signed = kept + jnp.where(on_boundary, dn - sg(dn), 0.0)
        return BoundaryFeatures(
            d=d, dist=dist, inside=inside, indicator=ind, signed=signed, unit=unit
        )

    return _map_points(one, polygon, points)


def signed_distance(polygon: Polygon, points) -> jax.Array:
    """Signed distance to the boundary, positive outside, shape (...)."""
    return boundary_features(polygon, points).signed


def ray_directions(n_rays: int) -> jax.Array:
    """(K, 2) unit vectors at angles 2 pi k / K (world frame, k = 0 points along +x)."""
    ang = 2.0 * jnp.pi * jnp.arange(n_rays) / n_rays
    return jnp.stack([jnp.cos(ang), jnp.sin(ang)], axis=-1)


def _cross(x, y):
    return x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0]


def ray_distances(polygon: Polygon, points, n_rays: int, max_range: float) -> jax.Array:
    """Distance along each of ``n_rays`` rays from each point to the first boundary crossing,
    capped at ``max_range`` (a range sensor; beyond the paper). Shape (..., K).

    Ray p + t u meets edge a + s (b - a) at t = (w x e) / (u x e), s = (w x u) / (u x e) with
    w = a - p, e = b - a; hits need t >= 0 and 0 <= s <= 1. Degenerate (padding) edges and
    edges parallel to the ray never hit. Finite for any finite input.
    """
    dirs = ray_directions(n_rays)

    def one(poly, p):
        a, b = _edges(poly)
        e = b - a  # (E, 2)
        w = a - p
        den = _cross(dirs[:, None, :], e[None])  # (K, E)
        scale = jnp.sqrt(jnp.sum(e * e, axis=-1))[None]
        ok = jnp.abs(den) > 1e-9 * jnp.maximum(scale, _TINY)
        safe = jnp.where(ok, den, 1.0)
        t = _cross(w, e)[None] / safe
        s = _cross(w[None], dirs[:, None, :]) / safe
        # a ray through a vertex must not slip between its two edges by rounding
        hit = ok & (t >= 0.0) & (s >= -1e-6) & (s <= 1.0 + 1e-6)
        return jnp.minimum(jnp.min(jnp.where(hit, t, jnp.inf), axis=-1), max_range)

    return _map_points(one, polygon, points)
