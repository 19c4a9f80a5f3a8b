"""Tasks: (domain, agent count) pairs turned into batched :class:`EnvParams`."""

from __future__ import annotations

import jax
import numpy as np

from jaxcover import domains as D
from jaxcover.env import EnvConfig, EnvParams, make_params, stack_params


def parse_spec(spec: str) -> tuple[D.Domain, int]:
    """'square:9' -> (square domain, 9)."""
    if ":" not in spec:
        raise ValueError(
            f"environment spec {spec!r} must look like 'domain:agents', e.g. 'square:9'"
        )
    name, n = spec.rsplit(":", 1)
    try:
        n_agents = int(n)
    except ValueError:
        raise ValueError(
            f"environment spec {spec!r}: agent count {n!r} is not an integer"
        ) from None
    return D.load_domains(name)[0], n_agents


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
    stacked = stack_params(built)
    return jax.tree.map(lambda x: x[np.asarray(index)], stacked)


def params_from_specs(config: EnvConfig, specs, repeat: int = 1) -> EnvParams:
    """Params for 'domain:agents' specs, each repeated ``repeat`` times (episodes per env)."""
    pairs = [parse_spec(s) for s in specs]
    return params_for(config, [p for p in pairs for _ in range(repeat)])
