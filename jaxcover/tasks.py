"""Tasks: (domain, agent count) pairs turned into batched :class:`EnvParams`."""

from __future__ import annotations

import jax
import numpy as np

from jaxcover import domains as D
from jaxcover.env import EnvConfig, EnvParams, make_params, stack_params


def split_spec(spec: str) -> tuple[str, int]:
    """'square:9' -> ('square', 9): the syntax of an environment spec (the domain name after
    the last colon is not looked up here)."""
    name, sep, n = str(spec).rpartition(":")
    if not sep or not name:
        raise ValueError(
            f"environment spec {spec!r} must look like 'domain:agents', e.g. 'square:9'"
        )
    try:
        return name, int(n)
    except ValueError:
        raise ValueError(
            f"environment spec {spec!r}: agent count {n!r} is not an integer"
        ) from None


def expand_spec(spec: str) -> list[tuple[D.Domain, int]]:
    """'square:9' -> [(square, 9)]; a set: 'train:9', 'random:1000-1100:8' -> one pair per domain."""
    name, n_agents = split_spec(spec)
    return [(d, n_agents) for d in D.load_domains(name)]


def parse_spec(spec: str) -> tuple[D.Domain, int]:
    """'square:9' -> (square domain, 9); the spec must name one domain."""
    pairs = expand_spec(spec)
    if len(pairs) != 1:
        raise ValueError(f"environment spec {spec!r} names {len(pairs)} domains, expected one")
    return pairs[0]


def expand_specs(specs) -> list[tuple[D.Domain, int]]:
    return [p for s in specs for p in expand_spec(s)]


def count_envs(specs, repeat: int = 1) -> int:
    """Size of the batch :func:`params_from_specs` builds (sets expanded)."""
    return len(expand_specs(specs)) * int(repeat)


def _split(items, total: int) -> list:
    q, r = divmod(int(total), len(items))
    return [(x, q + (k < r)) for k, x in enumerate(items)]


def spread_specs(specs, total: int) -> list[tuple[D.Domain, int]]:
    """``total`` (domain, n) entries, spec by spec: each spec gets an equal share (the first
    ``total % len(specs)`` one more), spread evenly over the domains of a set spec. So
    'random:1000-1100:9' weighs as much as 'square:9' (BC trajectories). Every domain gets at
    least one entry: a ``total`` too small for that is an error, not a silent drop."""
    out = []
    for spec, count in _split(list(specs), total):
        pairs = expand_spec(spec)
        if count < len(pairs):
            raise ValueError(
                f"{total} trajectories over {len(specs)} specs give {spec!r} {count}, fewer "
                f"than its {len(pairs)} domains: raise bc.trajectories to at least "
                f"{len(specs) * len(pairs)} (or list fewer domains)"
            )
        for pair, c in _split(pairs, count):
            out.extend([pair] * c)
    return out


def params_for(config: EnvConfig, pairs, max_vertices: int | None = None) -> EnvParams:
    """Stacked params for a list of (Domain, n) pairs, polygons padded to one size.

    Each distinct pair is validated and built once, then gathered, so thousands of repeats
    (BC trajectories, evaluation episodes) cost one construction per pair.
    """
    pairs = list(pairs)
    if not pairs:
        raise ValueError("no (domain, agents) pairs given")
    mv = max(max_vertices or 0, D.MAX_VERTICES, *(len(d.vertices) for d, _ in pairs))
    slot: dict = {}
    built, index = [], []
    for d, n in pairs:
        key = (d.name, d.vertices.tobytes(), int(n))
        if key not in slot:
            slot[key] = len(built)
            built.append(make_params(config, d.polygon(mv), n))
        index.append(slot[key])
    # the distinct pairs copied to the host once, then stacked there by stack_params (an eager
    # device gather would compile a program per shape)
    host = [jax.tree.map(np.asarray, b) for b in built]
    return stack_params([host[i] for i in index])


def params_from_specs(config: EnvConfig, specs, repeat: int = 1) -> EnvParams:
    """Params for 'domain:agents' specs (sets expanded, :func:`expand_spec`), each pair
    repeated ``repeat`` times (episodes per env)."""
    pairs = expand_specs(specs)
    return params_for(config, [p for p in pairs for _ in range(repeat)])
