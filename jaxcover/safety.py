"""A separation layer for any policy (beyond the paper).

The paper's agents are points: only U_I (eqn:VI), a soft term of the potential, pushes two of
them apart, and the motion statistics of :mod:`jaxcover.metrics` show the faster methods
passing within a few decimetres of each other. :func:`with_avoidance` wraps any policy
``policy(key, obs, params)`` (the controller, a trained actor, a planned policy) with an
override that takes over from it as two agents close in on a separation D:

* for each pair, the gap they need to stop: b = w^2 / (4 a_max) + w dt, where
  w = -(v^i - v^j) . e^{ij} >= 0 is the speed at which they close and e^{ij} the unit vector
  from j to i (both brake at a_max; one step of latency);
* its weight s = clip((1.5 D + b - |p^{ij}|) / (0.5 D), 0, 1): 0 from 1.5 D + b apart, 1 from
  D + b (so at rest the layer starts at 1.5 D and pushes at full strength below D);
* the agent's action a^i = (1 - lam) a_policy + lam a_max u, lam = max_j s, u the unit vector
  of sum_j s e^{ij} (away from the nearest threats).

It reads only the agents' own positions and velocities, which every observation holds (its
first four features); the weights are symmetric, so both agents of a pair yield. Where no two
agents are within 1.5 D plus their stopping gap it changes nothing, so a configuration whose
agents are farther apart (an l_d-subcover: U_I keeps them near l_d) is untouched. It is a
heuristic, not a guarantee (several neighbours can pull u apart, and the clip to a_max of
eqn:dynamics applies). ``python eval.py --avoid D`` evaluates every method with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp

from jaxcover.env import EnvParams, Observation, pair_mask
from jaxcover.geometry import safe_norm
from jaxcover.layout import wrap_policy


@dataclass(frozen=True)
class AvoidConfig:
    distance: float = 0.0  # m: the separation D the layer defends; 0 turns it off

    def __post_init__(self):
        d = self.distance
        if not (isinstance(d, int | float) and 0 <= d < float("inf")):
            raise ValueError(f"avoid distance must be finite and >= 0 (m), got {d!r}")

    def __bool__(self):
        return self.distance > 0

    def describe(self) -> str:
        return f"a separation layer defending {self.distance:g} m"


def parse_avoid(spec: str) -> AvoidConfig:
    """``"D"`` (metres) -> :class:`AvoidConfig`."""
    try:
        d = float(spec)
    except ValueError:
        raise ValueError(f"avoid must be a distance in m, got {spec!r}") from None
    return AvoidConfig(d)


def separation_override(pos, vel, mask, distance, a_max, dt):
    """(weight lam (A,), override acceleration a_max u (A, 2)) for positions and velocities
    (A, 2) and mask (A,): see the module docstring."""
    rel = pos[:, None, :] - pos[None, :, :]  # p^i - p^j
    r = safe_norm(rel)
    e = rel / jnp.maximum(r, 1e-6)[..., None]
    w = jnp.maximum(-jnp.sum((vel[:, None, :] - vel[None, :, :]) * e, axis=-1), 0.0)
    gap = w * w / (4.0 * a_max) + w * dt
    s = jnp.clip((1.5 * distance + gap - r) / jnp.maximum(0.5 * distance, 1e-9), 0.0, 1.0)
    s = jnp.where(pair_mask(mask) & (distance > 0), s, 0.0)  # D = 0 (may be traced): off
    away = jnp.sum(s[..., None] * e, axis=1)
    u = away / jnp.maximum(safe_norm(away), 1e-6)[..., None]
    lam = jnp.where(mask, jnp.max(s, axis=1), 0.0)
    return lam, a_max * u


def with_avoidance(policy, distance, dt: float):
    """``policy`` under :func:`separation_override` (``dt``: the environment's step; a planned
    policy's parts alike, :class:`jaxcover.layout.WrappedPlanned`). ``distance`` may be a
    traced scalar, so one compiled program can sweep it; at 0 the action is the policy's."""

    def wrap(fn):
        def avoiding(key, obs: Observation, params: EnvParams, *plan, **kw):
            a = fn(key, obs, params, *plan, **kw)
            p, v, mask = obs.own[:, 0:2], obs.own[:, 2:4], obs.agent_mask
            lam, a_safe = separation_override(p, v, mask, distance, params.a_max, dt)
            a = (1.0 - lam[:, None]) * a + lam[:, None] * a_safe
            return jnp.where(mask[:, None], a, 0.0)

        return avoiding

    return wrap_policy(policy, wrap)


def avoiding_policies(policies: dict, cfg: AvoidConfig, dt: float) -> dict:
    """Every method of ``policies`` ({name: policy}) with the same separation layer."""
    return {k: with_avoidance(p, cfg.distance, dt) for k, p in policies.items()}
