"""Coverage domains: the square, regular polygons and seeded random non-convex polygons.

Sizes follow the authors' released code: square of side 10, regular pentagon of
circumradius 4.5, regular hexagon of edge 5, regular heptagon of circumradius 5. Random domains
are star-shaped 24-gons with jittered angles and radii, non-convex and non-symmetric, scaled to an
area drawn from the released range (74 to 253).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import numpy as np

from jaxcover.geometry import Polygon, make_polygon, polygon_area_np, validate_vertices

MAX_VERTICES = 24  # every built-in domain fits; user domains may need more


@dataclass(frozen=True, eq=False)
class Domain:
    """A named polygon domain (vertices as a float64 NumPy array, counter-clockwise). Two
    domains are equal when their names and vertices are."""

    name: str
    vertices: np.ndarray

    def _key(self):
        v = np.ascontiguousarray(self.vertices, np.float64)
        return self.name, v.shape, v.tobytes()

    def __eq__(self, other):
        return isinstance(other, Domain) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    @property
    def area(self) -> float:
        return abs(polygon_area_np(self.vertices))

    def polygon(self, max_vertices: int = MAX_VERTICES) -> Polygon:
        return make_polygon(self.vertices, max(max_vertices, len(self.vertices)))


def _ccw(v: np.ndarray) -> np.ndarray:
    return v if polygon_area_np(v) > 0 else v[::-1].copy()


def square(side: float = 10.0) -> Domain:
    h = side / 2
    return Domain("square", np.array([[-h, -h], [h, -h], [h, h], [-h, h]], dtype=np.float64))


def regular_polygon(
    k: int, circumradius: float | None = None, edge: float | None = None, name: str | None = None
) -> Domain:
    """Regular k-gon centred at the origin with a horizontal bottom edge."""
    if (circumradius is None) == (edge is None):
        raise ValueError("give exactly one of circumradius or edge")
    r = circumradius if circumradius is not None else edge / (2 * np.sin(np.pi / k))
    ang = -np.pi / 2 + np.pi / k + 2 * np.pi * np.arange(k) / k
    v = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1)
    return Domain(name or f"regular{k}", v)


def pentagon() -> Domain:
    return regular_polygon(5, circumradius=4.5, name="pentagon")


def hexagon() -> Domain:
    return regular_polygon(6, edge=5.0, name="hexagon")


def heptagon() -> Domain:
    return regular_polygon(7, circumradius=5.0, name="heptagon")


def _is_convex(v: np.ndarray) -> bool:
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    return bool(np.all(cross >= 0) or np.all(cross <= 0))


def random_polygon(
    seed: int,
    n_vertices: int = 24,
    area: float | None = None,
    radius_jitter: float = 0.3,
    angle_jitter: float = 0.35,
    smooth: int = 1,
    name: str | None = None,
) -> Domain:
    """A seeded random star-shaped, non-convex, simple polygon.

    Angles are evenly spaced with jitter (a fraction of the spacing, kept strictly increasing);
    radii are 1 + uniform noise, circularly smoothed ``smooth`` times so the boundary has lobes
    rather than needles; the result is scaled to ``area`` (drawn from [75, 250] if None),
    validated simple, and re-drawn if it happens to be convex.
    """
    if n_vertices < 8:
        raise ValueError(f"random_polygon needs n_vertices >= 8 to be non-convex, got {n_vertices}")
    if area is not None and not (np.isfinite(area) and area > 0):
        raise ValueError(f"random_polygon needs a positive, finite area, got {area}")
    rng = np.random.default_rng(seed)
    for _ in range(100):
        base = 2 * np.pi * np.arange(n_vertices) / n_vertices
        ang = base + angle_jitter * (2 * np.pi / n_vertices) * rng.uniform(-0.5, 0.5, n_vertices)
        ang += rng.uniform(0, 2 * np.pi)
        rad = 1.0 + radius_jitter * rng.uniform(-1, 1, n_vertices)
        for _ in range(smooth):
            rad = 0.5 * rad + 0.25 * (np.roll(rad, 1) + np.roll(rad, -1))
        rad *= 1.0 + radius_jitter * 0.6 * rng.uniform(-1, 1, n_vertices)
        v = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
        target = float(area) if area is not None else float(rng.uniform(75.0, 250.0))
        v *= np.sqrt(target / abs(polygon_area_np(v)))
        v -= v.mean(axis=0)
        if _is_convex(v):
            continue
        try:
            v = validate_vertices(_ccw(v))
        except ValueError:
            continue
        return Domain(name or f"random{seed}", v)
    raise RuntimeError(f"could not draw a valid non-convex polygon for seed {seed}")


# --------------------------------------------------------------------------------------------
# Named sets
# --------------------------------------------------------------------------------------------

TRAIN_RANDOM_SEEDS = (101, 102, 103, 104, 105, 106, 107, 108)
HELDOUT_RANDOM_SEEDS = (9001, 9002, 9003, 9004, 9005, 9006, 9007, 9008)


def train_domains() -> list[Domain]:
    """The 12 training domains: square, pentagon, hexagon, heptagon and 8 random polygons."""
    regular = [square(), pentagon(), hexagon(), heptagon()]
    return regular + [random_polygon(s, name=f"train_random{s}") for s in TRAIN_RANDOM_SEEDS]


def heldout_domains() -> list[Domain]:
    """Unseen random polygons (different seeds) for generalisation tests."""
    return [random_polygon(s, name=f"heldout_random{s}") for s in HELDOUT_RANDOM_SEEDS]


HELDOUT_LARGE_SEEDS = range(2000, 2100)


def heldout_large_domains() -> list[Domain]:
    """100 unseen random polygons, seeds 2000-2099 (the same as ``random:2000-2100``): no shipped
    config trains on them (``tests/test_training.py`` checks). Few of them admit an
    l_d-subcover at a given n, so this is the set that gives the held-out numbers more than one
    or two polygons per agent count."""
    return random_pool(HELDOUT_LARGE_SEEDS.start, HELDOUT_LARGE_SEEDS.stop)


def random_pool(start: int, stop: int) -> list[Domain]:
    """Random polygons with seeds ``start .. stop - 1``, named ``random<seed>`` (the spec
    ``random:START-STOP``): a large, reproducible set of training domains."""
    if not 0 <= start < stop:
        raise ValueError(f"random pool needs 0 <= start < stop, got {start}-{stop}")
    return [random_polygon(s, name=f"random{s}") for s in range(start, stop)]


def regular_domains() -> list[Domain]:
    return [square(), pentagon(), hexagon(), heptagon()]


_BUILTIN = {
    "square": lambda: [square()],
    "pentagon": lambda: [pentagon()],
    "hexagon": lambda: [hexagon()],
    "heptagon": lambda: [heptagon()],
    "regular": regular_domains,
    "train": train_domains,
    "heldout": heldout_domains,
    "heldout_large": heldout_large_domains,
}


def domain_by_name(name: str) -> Domain:
    for d in train_domains() + heldout_domains():
        if d.name == name:
            return d
    if re.fullmatch(r"random\d+", name):
        return random_polygon(int(name[6:]), name=name)
    raise ValueError(f"unknown domain {name!r}")


def unique_domains(domains, where: str) -> list[Domain]:
    """Drop repeats of a domain (same name and vertices, e.g. ``regular,square``); two
    different polygons under one name are an error (results and the planner's targets are
    keyed by name). ``where`` starts the message."""
    seen: dict[str, Domain] = {}
    out = []
    for d in domains:
        first = seen.setdefault(d.name, d)
        if first is d:
            out.append(d)
        elif not np.array_equal(first.vertices, d.vertices):  # False for other shapes too
            raise ValueError(
                f"{where}: two different polygons are named {d.name!r}; domain names must be "
                "unique (results are reported per name)"
            )
    return out


def _check_json_vertices(verts) -> None:
    """A domains file's vertex list is a list of [x, y] pairs of JSON numbers: a string such as
    "10" is refused, not converted (validate_vertices would read it as 10.0)."""
    if not isinstance(verts, list):
        raise ValueError(f"bad polygon: vertices must be a list of [x, y] pairs, got {verts!r}")
    for i, p in enumerate(verts):
        if not isinstance(p, list) or len(p) != 2:
            raise ValueError(f"bad polygon: vertex {i} must be an [x, y] pair, got {p!r}")
        for c, name in zip(p, "xy", strict=True):
            if isinstance(c, bool) or not isinstance(c, int | float):
                hint = " (write it without quotes)" if isinstance(c, str) else ""
                raise ValueError(f"bad polygon: vertex {i} has {name} = {c!r}, not a number{hint}")


def load_domains(spec: str) -> list[Domain]:
    """Resolve a domain spec: a set name (train, heldout, regular, square, ...), a random pool
    ``random:START-STOP``, a single domain name, a comma-separated list of those, or a JSON
    file holding a list of vertex lists (or of {"name": ..., "vertices": ...} objects).
    A domain listed twice is kept once; two different polygons with one name are refused."""
    if spec.endswith(".json"):
        try:
            with open(spec) as f:
                data = json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"cannot read domains file {spec!r}: {e}") from None
        if not isinstance(data, list) or not data:
            kinds = {dict: "an object", str: "a string", bool: "a boolean", type(None): "null"}
            got = "an empty list" if data == [] else kinds.get(type(data), "a number")
            raise ValueError(
                f"domains file {spec!r} must hold a non-empty JSON list of polygons, got {got}; "
                'e.g. [[[0, 0], [2, 0], [0, 2]], {"name": "L", "vertices": [[0, 0], ...]}]'
            )
        out = []
        for k, item in enumerate(data):
            name, verts = f"user{k}", item
            if isinstance(item, dict):
                extra = sorted(set(item) - {"name", "vertices"})
                if "vertices" not in item or extra:
                    what = (
                        'no "vertices" key' if "vertices" not in item else f"unknown keys {extra}"
                    )
                    raise ValueError(
                        f"domains file {spec!r}, polygon {k}: the object has {what}; expected "
                        f'{{"name": ..., "vertices": [[x, y], ...]}} (got keys {sorted(item)})'
                    )
                name, verts = item.get("name", name), item["vertices"]
                if not isinstance(name, str) or not name:
                    raise ValueError(
                        f"domains file {spec!r}, polygon {k}: name must be a non-empty string, "
                        f"got {name!r}"
                    )
            try:
                _check_json_vertices(verts)
                v = _ccw(validate_vertices(verts))
                make_polygon(v)  # as stored: float32 rounding can merge vertices far out
                out.append(Domain(name, v))
            except ValueError as e:
                raise ValueError(f"domains file {spec!r}, polygon {k}: {e}") from None
        return unique_domains(out, f"domains file {spec!r}")
    out = []
    for part in spec.split(","):
        part = part.strip()
        pool = re.fullmatch(r"random:(\d+)-(\d+)", part)
        if part in _BUILTIN:
            out.extend(_BUILTIN[part]())
        elif pool:
            out.extend(random_pool(int(pool[1]), int(pool[2])))
        else:
            try:
                out.append(domain_by_name(part))
            except ValueError:
                known = ", ".join(sorted(_BUILTIN))
                raise ValueError(
                    f"unknown domain set {part!r}: use one of {known}, random:START-STOP, a "
                    "domain name (e.g. random42), or a .json file"
                ) from None
    return unique_domains(out, f"domains {spec!r}")
