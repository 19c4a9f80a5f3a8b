"""Is an l_d-subcover attainable? Minimum of the total potential Phi for a (domain, n) pair.

The paper (Sec. V-B) counts an episode as a success when Phi < 0.15 until the end. Whether any
configuration of ``n`` agents reaches that level depends on the domain: Phi = 0 exactly at an
l_d-subcover (Def. 1, l_d = sqrt(area / n)), and for many pairs none exists. Five agents in the
10 x 10 square are the standard example: the agents must stay l_d/2 = 2.24 from the boundary and
l_d = 4.47 apart, so at best four sit in the corners of the inner 5.53 x 5.53 square and the
fifth overlaps them. With the corners at (+-a, +-a) and the fifth agent at the centre,
Phi(a) = 4 (a - 2.764)^2 + 4 (4.472 - sqrt(2) a)^2 is least at a = 3.03, Phi = 0.423 (often
quoted as "about 0.44"), and the search below finds nothing lower. Nine agents in the same square
reach Phi = 0 on the 3 x 3 grid.

:func:`min_potential` estimates ``min Phi`` by multi-start gradient descent on the positions:
``starts`` initial configurations are drawn uniformly inside the polygon (rejection sampling from
its bounding box), each is descended with Adam on :func:`jaxcover.env.total_potential` under a
cosine-decaying step, all starts in one ``vmap`` inside one ``jit``, and the lowest Phi seen along
any descent is returned. It is an upper bound on the true minimum (a local method). On the 60
(train domain, n = 5..9) pairs, the defaults (64 starts, 2000 steps, seed 0; about 1.3 s per pair
on 2 CPU cores) and a 4x-starts, 2x-steps run with another seed (256, 4000, seed 1) agree to
within 5e-5 on every pair.

:func:`subcover_table` evaluates many pairs and flags the feasible ones (``min Phi < threshold``);
:func:`load_or_compute_table` adds JSON caches keyed by the polygon vertices, n and the
search settings: the package ships the table of the built-in train and held-out domains
(``jaxcover/data/subcover.json``), other domains go to a user cache.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from dataclasses import asdict, dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxcover import geometry
from jaxcover.checkpoint import atomic_write
from jaxcover.env import EnvConfig, EnvParams, make_params, total_potential
from jaxcover.geometry import Polygon
from jaxcover.metrics import PHI_THRESHOLD

DEFAULT_STARTS = 64
DEFAULT_STEPS = 2000
DEFAULT_LR = 0.05


def sample_inside(polygon: Polygon, key, shape, candidates: int = 64) -> jax.Array:
    """Points uniformly inside ``polygon``, shape ``shape + (2,)``.

    Rejection sampling from the bounding box, vectorised: ``candidates`` box points are drawn per
    requested point and the first one inside is kept. For the built-in domains at least ~45% of
    the box lies inside, so a miss of all 64 has probability < 1e-16; a point that still misses
    falls back to the vertex centroid.
    """
    verts, m = polygon.vertices, polygon.mask  # padding repeats vertex 0: min/max unaffected
    lo, hi = jnp.min(verts, axis=0), jnp.max(verts, axis=0)
    centroid = jnp.sum(jnp.where(m[:, None], verts, 0.0), axis=0) / jnp.sum(m)
    u = jax.random.uniform(key, tuple(shape) + (candidates, 2))
    pts = lo + u * (hi - lo)
    inside = geometry.contains(polygon, pts)  # shape + (candidates,)
    first = jnp.argmax(inside, axis=-1)
    chosen = jnp.take_along_axis(pts, first[..., None, None], axis=-2)[..., 0, :]
    ok = jnp.any(inside, axis=-1)
    return jnp.where(ok[..., None], chosen, centroid)


def descend(pos, agent_mask, params: EnvParams, steps: int, lr: float, keep_best: bool = False):
    """``steps`` of Adam on Phi (eqn:energy-total) from ``pos`` (A, 2), the step cosine-decayed
    from ``lr`` to 1e-3 of it; padded agents stay. Returns (positions, Phi): the final ones, or
    with ``keep_best`` those of the lowest Phi seen along the descent (:func:`min_potential`'s
    search; the planner of :mod:`jaxcover.layout` takes the final ones)."""
    phi_fn = lambda p: total_potential(p, agent_mask, params)
    if steps == 0:
        return pos, phi_fn(pos)
    value_and_grad = jax.value_and_grad(phi_fn)
    opt = optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=1e-3))

    def body(carry, _):
        p, state, *best = carry
        phi, g = value_and_grad(p)
        if keep_best:  # best = [lowest Phi so far, its positions]
            better = phi < best[0]
            best = [jnp.where(better, phi, best[0]), jnp.where(better, p, best[1])]
        upd, state = opt.update(g, state, p)
        return (optax.apply_updates(p, upd), state, *best), None

    init = (pos, opt.init(pos)) + ((jnp.asarray(jnp.inf, pos.dtype), pos) if keep_best else ())
    (p, _, *best), _ = jax.lax.scan(body, init, None, length=steps)
    p = jnp.where(agent_mask[:, None], p, pos)
    phi = phi_fn(p)
    if keep_best:
        better = phi < best[0]
        return jnp.where(better, p, best[1]), jnp.where(better, phi, best[0])
    return p, phi


@partial(jax.jit, static_argnames=("n_agents", "starts", "steps", "lr"))
def _descend(params: EnvParams, key, n_agents: int, starts: int, steps: int, lr: float):
    """:func:`descend` from ``starts`` uniform draws inside the polygon, each keeping its best:
    (Phi per start, positions per start)."""
    mask = jnp.ones((n_agents,), bool)
    pos0 = sample_inside(params.polygon, key, (starts, n_agents))
    pos, phi = jax.vmap(lambda p: descend(p, mask, params, steps, lr, keep_best=True))(pos0)
    return phi, pos


def min_potential(
    polygon: Polygon,
    n_agents: int,
    key,
    starts: int = DEFAULT_STARTS,
    steps: int = DEFAULT_STEPS,
    lr: float = DEFAULT_LR,
    return_positions: bool = False,
):
    """Estimated minimum of Phi over positions of ``n_agents`` agents in ``polygon``.

    Multi-start Adam on :func:`jaxcover.env.total_potential` (see module docstring). ``lr`` is the
    initial step in domain units (cosine-decayed to 1e-3 of it). Returns a float, or
    ``(float, positions (n, 2) as NumPy)`` with ``return_positions``.
    """
    n = int(n_agents)
    params = make_params(EnvConfig(max_agents=max(n, 2)), polygon, n)
    phi, pos = _descend(params, key, n, int(starts), int(steps), float(lr))
    k = int(jnp.argmin(phi))
    best = float(phi[k])
    return (best, np.asarray(pos[k])) if return_positions else best


@dataclass(frozen=True)
class SubcoverEntry:
    domain: str
    n_agents: int
    min_phi: float
    feasible: bool  # min_phi < threshold


def subcover_table(
    domains,
    agent_counts,
    key,
    threshold: float = PHI_THRESHOLD,
    starts: int = DEFAULT_STARTS,
    steps: int = DEFAULT_STEPS,
    lr: float = DEFAULT_LR,
) -> dict[tuple[str, int], SubcoverEntry]:
    """``min_potential`` for every (domain, n) pair; keyed by (domain name, n).

    ``domains`` are :class:`jaxcover.domains.Domain` objects. A pair is feasible when its min Phi
    is below ``threshold`` (the paper's success level, 0.15), i.e. the success criterion can be
    met at all. Each pair gets its own key folded from ``key``, the domain's vertices and n
    (:func:`pair_key`), so an estimate does not depend on the list it was asked for in.
    """
    out = {}
    for dom in domains:
        poly = dom.polygon()
        for n in agent_counts:
            k = pair_key(key, dom, int(n))
            phi = min_potential(poly, int(n), k, starts=starts, steps=steps, lr=lr)
            out[(dom.name, int(n))] = SubcoverEntry(dom.name, int(n), phi, phi < threshold)
    return out


def _vertex_hash(domain) -> str:
    v = np.round(np.asarray(domain.vertices, np.float64), 9)
    return hashlib.sha1(v.tobytes()).hexdigest()[:12]


def pair_key(key, domain, n: int):
    """The descent's key for one (domain, n) pair: ``key`` folded with the domain's vertex hash
    and n. The shipped table (``jaxcover/data/subcover.json``) was computed with it."""
    return jax.random.fold_in(jax.random.fold_in(key, int(_vertex_hash(domain)[:7], 16)), n)


# The search's version, part of every cache key: bump it whenever min_potential (or pair_key)
# would compute another value for the same settings, so that cached estimates of the old
# search are recomputed instead of read (and recompute the shipped table).
SEARCH_VERSION = 1


def _cache_key(domain, n: int, starts: int, steps: int, lr: float, seed: int) -> str:
    h = _vertex_hash(domain)
    return (
        f"{domain.name}|{h}|n={n}|starts={starts}|steps={steps}|lr={lr}|seed={seed}"
        f"|v={SEARCH_VERSION}"
    )


SHIPPED_TABLE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "subcover.json")


def user_cache_path() -> str:
    """``$XDG_CACHE_HOME/jaxcover/subcover.json`` (default ``~/.cache/...``)."""
    base = os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache"))
    return os.path.join(base, "jaxcover", "subcover.json")


def _read_cache(path: str | None) -> dict:
    if not path or not os.path.exists(path):
        return {}
    try:
        with open(path) as f:
            data = json.load(f)
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError) as err:
        print(f"warning: ignoring unreadable min-Phi cache {path}: {err}", file=sys.stderr)
        return {}


def load_or_compute_table(
    domains,
    agent_counts,
    cache_path: str | None,
    seed: int = 0,
    threshold: float = PHI_THRESHOLD,
    starts: int = DEFAULT_STARTS,
    steps: int = DEFAULT_STEPS,
    lr: float = DEFAULT_LR,
    shipped_path: str | None = SHIPPED_TABLE,
    write: bool = True,
) -> dict[tuple[str, int], SubcoverEntry]:
    """:func:`subcover_table` with JSON caches.

    Entries are keyed by domain name, a hash of its vertices, n, the search settings, the seed
    and :data:`SEARCH_VERSION`, so a changed domain, setting or search is recomputed; the
    threshold is applied on load.
    ``shipped_path`` (the package's table for the built-in domains) is read only;
    ``cache_path`` (None disables it) is read and, for newly computed pairs, rewritten
    atomically when ``write`` (False on all but one process of a multi-host run).
    """
    domains = list(domains)
    shipped = _read_cache(shipped_path)
    cache = _read_cache(cache_path)
    key = jax.random.PRNGKey(seed)
    keys = {
        (i, int(n)): _cache_key(dom, int(n), starts, steps, lr, seed)
        for i, dom in enumerate(domains)
        for n in agent_counts
    }
    todo = [(i, n) for (i, n), ck in keys.items() if ck not in shipped and ck not in cache]
    if todo:
        print(f"estimating minimum Phi for {len(todo)} (domain, n) pairs ...", file=sys.stderr)
    for i, n in todo:
        k = pair_key(key, domains[i], n)
        cache[keys[(i, n)]] = min_potential(domains[i].polygon(), n, k, starts, steps, lr)
    new = len(todo)
    out = {}
    for (i, n), ck in keys.items():
        phi = float(shipped[ck] if ck in shipped else cache[ck])
        out[(domains[i].name, n)] = SubcoverEntry(domains[i].name, n, phi, phi < threshold)
    if cache_path and new and write:
        _write_cache(cache_path, {keys[t]: cache[keys[t]] for t in todo})
    return out


def _write_cache(path: str, fresh: dict) -> None:
    """Add ``fresh`` entries to the user cache: merged with the file as it is now (another run
    may have added entries since this one read it), written atomically. A cache that cannot
    be written is a warning, as an unreadable one is: the estimates are in the results."""
    try:
        merged = {**_read_cache(path), **fresh}
        atomic_write(path, json.dumps(merged, indent=1, sort_keys=True).encode())
    except OSError as e:
        print(f"warning: cannot write the subcover cache {path!r}: {e}", file=sys.stderr)


def table_to_json(table: dict[tuple[str, int], SubcoverEntry]) -> list[dict]:
    """A JSON-ready list of entries."""
    return [asdict(e) for e in table.values()]
