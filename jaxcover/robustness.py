"""Execution under sensor and actuation noise (beyond the paper).

The paper evaluates every method with exact positions and velocities and exact accelerations.
On vehicles both are estimates. :func:`with_noise` wraps any policy ``policy(key, obs, params)``
(the controller, a trained actor, the planner expert) so that at every step

* it observes from measured states: positions p + sigma_p eps and velocities v + sigma_v eps
  (white Gaussian, per agent and step); the whole observation is recomputed from them
  (:meth:`jaxcover.env.CoverageEnv.observe`: boundary features, range readings and the others'
  relative positions, sorted), as if each vehicle broadcast its own estimate;
* its commanded acceleration is disturbed: a + sigma_a eps, before the environment's clip to
  a_max (eqn:dynamics).

The environment itself (dynamics, Phi, the success test) stays exact, so the paper's metrics
measure what the noise does to the closed loop. A planned policy (``eval.py --layout``,
:class:`jaxcover.layout.PlannedPolicy`) makes its plan from the exact start line (vehicles at
rest where they were placed), then tracks it, and falls back, from measured states.
``python eval.py --noise pos=0.1,act=0.5`` runs Table 1's protocol with every method wrapped.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxcover.config import parse_settings
from jaxcover.env import CoverageEnv, EnvParams, EnvState, Observation
from jaxcover.layout import wrap_policy


@dataclass(frozen=True)
class NoiseConfig:
    pos: float = 0.0  # m, std of the measured positions' error
    vel: float = 0.0  # m/s, std of the measured velocities' error
    act: float = 0.0  # m/s^2, std of the disturbance added to the commanded acceleration

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and v >= 0 and v < float("inf")):
                raise ValueError(f"noise {f.name} must be a finite std >= 0, got {v!r}")

    def __bool__(self):
        return any(dataclasses.astuple(self))

    def describe(self) -> str:
        return (
            f"sensor noise {self.pos:g} m (positions), {self.vel:g} m/s (velocities); "
            f"actuation noise {self.act:g} m/s^2"
        )


def parse_noise(spec: str) -> NoiseConfig:
    """``"pos=0.1,vel=0.05,act=0.5"`` (any subset; unnamed fields 0) -> :class:`NoiseConfig`."""
    kinds = {f.name: float for f in dataclasses.fields(NoiseConfig)}
    vals = parse_settings(spec, kinds, "noise")
    return NoiseConfig(**vals)


def measured_observation(env: CoverageEnv, obs: Observation, params: EnvParams, key, pos, vel):
    """The observation from positions and velocities measured with stds ``pos``, ``vel``
    (floats or traced scalars). The true ones are read off ``obs`` (every agent's own p and v
    are the first four features of s^i, Sec. IV-A), so no environment state is needed."""
    k_p, k_v = jax.random.split(key)
    mask = obs.agent_mask
    p, v = obs.own[:, 0:2], obs.own[:, 2:4]
    p = p + pos * jax.random.normal(k_p, p.shape, p.dtype)
    v = v + vel * jax.random.normal(k_v, v.shape, v.dtype)
    zero = lambda x: jnp.where(mask[:, None], x, 0.0)
    state = EnvState(pos=zero(p), vel=zero(v), t=jnp.zeros((), jnp.int32), agent_mask=mask)
    return env.observe(state, params)


def with_noise(env: CoverageEnv, policy, pos=0.0, vel=0.0, act=0.0):
    """``policy`` run under sensor noise (stds ``pos``, ``vel``) and actuation noise (std
    ``act``); the stds may be traced scalars, so one compiled program can sweep them. The
    policy gets its own key, split off the step's; with all stds 0 a deterministic policy acts
    as unwrapped, to float32 rounding (its observation is recomputed in another compiled
    expression; at zero noise a 1000-episode Table 1 evaluation through this wrapper gives the
    unwrapped rows to the digit). A planned
    policy becomes a :class:`jaxcover.layout.WrappedPlanned`: the same plans (from the exact
    start state), every action (the tracking law, the fallback, the whole call) from the
    measured states."""

    def wrap(fn):
        def noisy(key, obs: Observation, params: EnvParams, *plan, **kw):
            k_pol, k_obs, k_act = jax.random.split(key, 3)
            seen = measured_observation(env, obs, params, k_obs, pos, vel)
            a = fn(k_pol, seen, params, *plan, **kw)
            a = a + act * jax.random.normal(k_act, a.shape, a.dtype)
            return jnp.where(obs.agent_mask[:, None], a, 0.0)

        return noisy

    return wrap_policy(policy, wrap)


def noisy_policies(env: CoverageEnv, policies: dict, noise: NoiseConfig) -> dict:
    """Every method of ``policies`` ({name: policy}) under the same ``noise``."""
    return {k: with_noise(env, p, noise.pos, noise.vel, noise.act) for k, p in policies.items()}
