"""An independent plain-NumPy (float64) re-implementation of the coverage environment.

Written from the paper (Secs. II, IV-A, IV-B, eqn:fi) and the authors' released code,
deliberately without importing or calling any jaxcover code, so the tests compare two
implementations rather than one implementation with itself. Everything is float64 and
loop-clear rather than fast.

Conventions:
  * d = p - P(p) points from the nearest boundary point to the agent (paper eqn:hi).
  * I(p) = +1 outside or on the boundary, -1 strictly inside (crossing-number rule; a point at
    distance exactly zero from the boundary is "on the boundary").
  * signed distance [[d]] = I(p) |d|, positive outside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ------------------------------------------------------------------------------------------
# Geometry
# ------------------------------------------------------------------------------------------


def polygon_signed_area(verts) -> float:
    """Shoelace area, positive for counter-clockwise vertices."""
    v = np.asarray(verts, np.float64)
    x, y = v[:, 0], v[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    return 0.5 * float(np.sum(x * yn - xn * y))


def polygon_area(verts) -> float:
    """Unsigned shoelace area."""
    return abs(polygon_signed_area(verts))


def project_to_segment(p, a, b):
    """Nearest point to p on the closed segment [a, b]."""
    p, a, b = (np.asarray(x, np.float64) for x in (p, a, b))
    ab = b - a
    den = float(ab @ ab)
    if den == 0.0:
        return a.copy()
    t = float((p - a) @ ab) / den
    t = min(1.0, max(0.0, t))
    return a + t * ab


def project_to_boundary(p, verts):
    """(P(p), |p - P(p)|): nearest point on the polygon boundary, by brute force over edges."""
    v = np.asarray(verts, np.float64)
    m = len(v)
    best_q, best_d = None, np.inf
    for k in range(m):
        q = project_to_segment(p, v[k], v[(k + 1) % m])
        dd = float(np.hypot(*(np.asarray(p, np.float64) - q)))
        if dd < best_d:
            best_q, best_d = q, dd
    return best_q, best_d


def crossing_number_inside(p, verts) -> bool:
    """Odd number of crossings of the ray from p towards +x (half-open rule on y)."""
    x, y = float(p[0]), float(p[1])
    v = np.asarray(verts, np.float64)
    m = len(v)
    count = 0
    for k in range(m):
        (x1, y1), (x2, y2) = v[k], v[(k + 1) % m]
        if (y1 > y) != (y2 > y):
            x_int = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if x < x_int:
                count += 1
    return count % 2 == 1


@dataclass
class Boundary:
    """Boundary quantities for points (N, 2)."""

    proj: np.ndarray  # P(p), (N, 2)
    d: np.ndarray  # p - P(p), (N, 2)
    dist: np.ndarray  # |d|, (N,)
    inside: np.ndarray  # strictly inside, (N,) bool
    indicator: np.ndarray  # +1 outside / on boundary, -1 inside
    signed: np.ndarray  # indicator * dist
    unit: np.ndarray  # d / |d| (the outward normal when |d| = 0)
    ambiguity: np.ndarray  # distance gap to the nearest *different* candidate point (N,)


def boundary(points, verts) -> Boundary:
    """Vectorised over points and edges; the same rules as the scalar functions above."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    v = np.asarray(verts, np.float64)
    a = v[None, :, :]  # (1, M, 2)
    b = np.roll(v, -1, axis=0)[None, :, :]
    p = pts[:, None, :]  # (N, 1, 2)
    ab = b - a
    den = np.sum(ab * ab, axis=-1)
    t = np.where(den > 0, np.sum((p - a) * ab, axis=-1) / np.where(den > 0, den, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    q = a + t[..., None] * ab  # (N, M, 2)
    dq = np.hypot(p[..., 0] - q[..., 0], p[..., 1] - q[..., 1])  # (N, M)
    k = np.argmin(dq, axis=1)
    rows = np.arange(len(pts))
    proj = q[rows, k]
    dist = dq[rows, k]
    # Ambiguity: how much farther the nearest candidate that is a *different* point lies.
    other = np.linalg.norm(q - proj[:, None, :], axis=-1) > 1e-9 * (1.0 + np.abs(v).max())
    ambiguity = np.min(np.where(other, dq, np.inf), axis=1) - dist
    # Crossing number with the ray towards +x.
    y1, y2 = a[..., 1], b[..., 1]
    straddle = (y1 > p[..., 1]) != (y2 > p[..., 1])
    dy = np.where(straddle, y2 - y1, 1.0)
    x_int = a[..., 0] + (p[..., 1] - y1) * (b[..., 0] - a[..., 0]) / dy
    odd = np.sum(straddle & (p[..., 0] < x_int), axis=1) % 2 == 1
    inside = odd & (dist > 0)
    d = pts - proj
    indicator = np.where(inside, -1.0, 1.0)
    # on the boundary (|d| = 0): the nearest edge's outward unit normal, the limit of d/|d|
    # from outside (rotate the edge by -90 degrees for counter-clockwise vertices)
    e = ab[0, k]
    ccw = 1.0 if polygon_signed_area(v) > 0 else -1.0
    unit = ccw * np.stack([e[:, 1], -e[:, 0]], axis=-1) / np.linalg.norm(e, axis=-1)[:, None]
    nz = dist > 0
    unit[nz] = d[nz] / dist[nz, None]
    return Boundary(proj, d, dist, inside, indicator, indicator * dist, unit, ambiguity)


def signed_distance(points, verts):
    return boundary(points, verts).signed


def square_grid(verts, k: int = 3) -> np.ndarray:
    """Centres of the k x k cells of an axis-aligned square, row by row (x fastest): (k^2, 2).

    With n = k^2 agents l_d = side / k, so every agent is l_d / 2 from the boundary or deeper and
    neighbours are exactly l_d apart: an exact l_d-subcover, Phi = 0 (the analytic test case).
    """
    v = np.asarray(verts, np.float64)
    lo, side = v.min(axis=0), float(np.ptp(v[:, 0]))
    c = (np.arange(k) + 0.5) * side / k
    xs, ys = np.meshgrid(lo[0] + c, lo[1] + c)
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


# ------------------------------------------------------------------------------------------
# Potentials and reward (eqn:Vh, eqn:VI, eqn:energy-i, eqn:energy-total, eqn:reward-i)
# ------------------------------------------------------------------------------------------


def U_h(signed, l_d):
    s = np.asarray(signed, np.float64)
    return np.where(s > -l_d / 2, 0.5 * (s + l_d / 2) ** 2, 0.0)


def U_I(r, l_d):
    r = np.asarray(r, np.float64)
    return np.where(r < l_d, 0.5 * (r - l_d) ** 2, 0.0)


def individual_potentials(pos, verts, l_d):
    """Phi^i = 2 U_h(p^i) + sum_{j != i} U_I(p^{ij}) for the real agents pos (n, 2)."""
    pos = np.asarray(pos, np.float64)
    n = len(pos)
    b = boundary(pos, verts)
    phi = 2.0 * U_h(b.signed, l_d)
    for i in range(n):
        for j in range(n):
            if j != i:
                phi[i] += float(U_I(np.hypot(*(pos[i] - pos[j])), l_d))
    return phi


def total_potential(pos, verts, l_d):
    return float(np.sum(individual_potentials(pos, verts, l_d)))


def sup_potential(area, n):
    """M = sup{Phi : all agents inside}: every U_h at its inside maximum (l_d/2)^2/2 and every
    ordered pair at the U_I maximum l_d^2/2, both attained with all agents at one boundary
    point: n * 2 * l_d^2/8 + n (n-1) l_d^2/2 with l_d^2 = area/n."""
    l2 = area / n
    return n * 2 * l2 / 8 + n * (n - 1) * l2 / 2


def rewards(pos, verts, l_d, scheme, area=None, outside_penalty=20.0, inside_scale=0.5):
    """R^i at the new state: paper (-M outside, -Phi^i inside) or released (-20, -0.5 Phi^i)."""
    pos = np.asarray(pos, np.float64)
    n = len(pos)
    phi = individual_potentials(pos, verts, l_d)
    inside = boundary(pos, verts).inside
    if scheme == "paper":
        area = polygon_area(verts) if area is None else area
        return np.where(inside, -phi, -sup_potential(area, n))
    if scheme == "released":
        return np.where(inside, -inside_scale * phi, -outside_penalty)
    raise ValueError(scheme)


# ------------------------------------------------------------------------------------------
# Observation (Sec. IV-A)
# ------------------------------------------------------------------------------------------


def own_features(pos, vel, verts):
    """s^i = (p, v, unit, |d|, I) per real agent, (n, 8)."""
    pos = np.asarray(pos, np.float64)
    vel = np.asarray(vel, np.float64)
    b = boundary(pos, verts)
    return np.concatenate([pos, vel, b.unit, b.dist[:, None], b.indicator[:, None]], axis=1)


def sorted_others(pos, max_agents):
    """o~^i for the n real agents, padded to (max_agents, max_agents-1, 2) and a mask.

    Row i holds p^i - p^j for the other real agents, by descending |p^i - p^j| (Python's
    stable sort, so ties go by increasing j), preceded by (max_agents - n) zero/invalid
    entries. Padded rows are all invalid.
    """
    pos = np.asarray(pos, np.float64)
    n = len(pos)
    others = np.zeros((max_agents, max_agents - 1, 2))
    mask = np.zeros((max_agents, max_agents - 1), bool)
    for i in range(n):
        js = [j for j in range(n) if j != i]
        js = sorted(js, key=lambda j: -float(np.sum((pos[i] - pos[j]) ** 2)))
        start = (max_agents - 1) - len(js)
        for k, j in enumerate(js):
            others[i, start + k] = pos[i] - pos[j]
            mask[i, start + k] = True
    return others, mask


# ------------------------------------------------------------------------------------------
# Dynamics and the classical controller (eqn:dynamics, eqn:fi)
# ------------------------------------------------------------------------------------------


def clip_norm(x, max_norm):
    x = np.asarray(x, np.float64)
    nrm = np.linalg.norm(x, axis=-1, keepdims=True)
    scale = np.where(nrm > max_norm, max_norm / np.where(nrm > 0, nrm, 1.0), 1.0)
    return x * scale


def dynamics(pos, vel, action, dt, v_max, a_max):
    """Bounded double integrator: a clipped to |a| <= a_max, v' = clip(v + a dt, v_max),
    p' = p + (v + v') dt / 2."""
    a = clip_norm(action, a_max)
    v_new = clip_norm(np.asarray(vel, np.float64) + a * dt, v_max)
    p_new = np.asarray(pos, np.float64) + 0.5 * (vel + v_new) * dt
    return p_new, v_new


def controller(pos, vel, verts, l_d, a_max, c=0.5, a_h=1.0, a_i=1.0):
    """a^i = -a_h relu([[d]] + l_d/2) n_out + a_I sum_j relu(l_d - r) (p^i - p^j)/r - c v^i,
    clipped to a_max; n_out = I d/|d| is the outward unit normal (grad of [[d]])."""
    pos = np.asarray(pos, np.float64)
    vel = np.asarray(vel, np.float64)
    n = len(pos)
    b = boundary(pos, verts)
    n_out = b.indicator[:, None] * b.unit
    a = -a_h * np.maximum(b.signed + l_d / 2, 0.0)[:, None] * n_out
    for i in range(n):
        for j in range(n):
            if j == i:
                continue
            rel = pos[i] - pos[j]
            r = float(np.hypot(*rel))
            if 0 < r < l_d:
                a[i] += a_i * (l_d - r) * rel / r
    a -= c * vel
    return clip_norm(a, a_max)


# ------------------------------------------------------------------------------------------
# A whole environment
# ------------------------------------------------------------------------------------------


@dataclass
class RefEnv:
    """Plain float64 environment over the n real agents (no padding)."""

    verts: np.ndarray
    n: int
    dt: float = 0.1
    v_max: float = 5.0
    a_max: float = 3.0
    reward: str = "paper"
    outside_penalty: float = 20.0
    inside_scale: float = 0.5

    def __post_init__(self):
        self.verts = np.asarray(self.verts, np.float64)
        self.area = polygon_area(self.verts)
        self.l_d = float(np.sqrt(self.area / self.n))

    def observe(self, pos, vel, max_agents):
        own = np.zeros((max_agents, 8))
        own[: self.n] = own_features(pos, vel, self.verts)
        others, mask = sorted_others(pos, max_agents)
        return own, others, mask

    def step(self, pos, vel, action):
        """-> (pos', vel', reward (n,), phi_i (n,), inside (n,))."""
        pos, vel = dynamics(pos, vel, action, self.dt, self.v_max, self.a_max)
        phi_i = individual_potentials(pos, self.verts, self.l_d)
        inside = boundary(pos, self.verts).inside
        if self.reward == "paper":
            r = np.where(inside, -phi_i, -sup_potential(self.area, self.n))
        else:
            r = np.where(inside, -self.inside_scale * phi_i, -self.outside_penalty)
        return pos, vel, r, phi_i, inside

    def controller(self, pos, vel, **gains):
        return controller(pos, vel, self.verts, self.l_d, self.a_max, **gains)
