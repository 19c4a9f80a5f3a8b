"""The classical coverage controller of Chacon, Chen and Fetecau (paper, eqn:fi).

    a^i = -a_h grad U_h(p^i) - a_I sum_j grad U_I(p^{ij}) - c v^i,   |a^i| <= a_max

with grad U_h = ([[d]] + l_d/2)_+ grad [[d]] and grad [[d]] the outward unit normal I(p) d/|d|,
grad_i U_I = (|p^{ij}| - l_d)_- p^{ij}/|p^{ij}|. The paper uses unit gains (a_h = a_I = 1); the
original MATLAB code uses a_h = 2. The controller reads only the agent's own observation, so it
is decentralised and has the signature of a learned policy: ``policy(key, obs, params) -> a``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxcover import geometry
from jaxcover.envdefs import EnvParams, Observation, clip_norm


@dataclass(frozen=True)
class ControllerConfig:
    """Gains of eqn:fi. Defaults from bench/calibrate_controller.py (see docs/results.md, Controller calibration).

    The paper writes the law with unit gains; scaling both potentials' gradients by 8 with
    damping c = 2 is the calibrated best (success 69% vs 58%, mean convergence time 15.0 s vs
    21.0 s for the best unit-gain setting c = 0.5, over n = 5..9): ``ControllerConfig(c=0.5,
    a_h=1, a_i=1)`` is the paper's unit-gain law.
    """

    c: float = 2.0  # velocity damping
    a_h: float = 8.0  # boundary gain (paper: 1, MATLAB code: 2)
    a_i: float = 8.0  # interaction gain (paper and MATLAB code: 1)
    noise: float = 0.0  # std of Gaussian symmetry-breaking noise added to the action

    def __post_init__(self):
        if self.noise < 0:
            raise ValueError(f"noise must be >= 0, got {self.noise}")


# Where two agents coincide, grad U_I has no direction (p^{ij} = 0) and, by symmetry, every
# force on them is equal, so they never separate. The tie-break gives each coincident pair the
# force's limit magnitude l_d along TIE_DIRECTION, signed by agent index: +1 on i from j < i,
# -1 on i from j > i.
TIE_DIRECTION = (1.0, 0.0)


def coincident_ties(pos, agent_mask):
    """sum over the real agents j != i at exactly agent i's position of sign(i - j), (A,).
    Zero for an agent that shares its position with no one (the middle one of three, too)."""
    a = pos.shape[0]
    idx = jnp.arange(a)
    same = jnp.all(pos[:, None, :] == pos[None, :, :], axis=-1)
    same = same & agent_mask[:, None] & agent_mask[None, :] & (idx[:, None] != idx[None, :])
    sign = jnp.where(idx[:, None] > idx[None, :], 1.0, -1.0)
    return jnp.sum(jnp.where(same, sign, 0.0), axis=1)


def potential_terms(obs: Observation, l_d, a_h=1.0, a_i=1.0):
    """(-a_h grad U_h, -a_I sum_j grad U_I), (A, 2) each: eqn:fi's two potential terms.

    Agents at exactly one point are told apart by index (:data:`TIE_DIRECTION`; the agents'
    indices are the rows of ``obs``, their positions its ``own[:, :2]``); any other agent's
    force is unchanged."""
    own = obs.own
    unit, dist, ind = own[:, 4:6], own[:, 6], own[:, 7]
    signed = ind * dist
    normal = ind[:, None] * unit  # outward normal grad [[d]] = I * d/|d|
    f_h = -a_h * jax.nn.relu(signed + 0.5 * l_d)[:, None] * normal
    rel = obs.others  # (A, A-1, 2), p^i - p^j
    r = geometry.safe_norm(rel)
    coef = jnp.where(obs.others_mask, jax.nn.relu(l_d - r) / jnp.maximum(r, 1e-9), 0.0)
    push = jnp.sum(coef[..., None] * rel, axis=1)
    tie = coincident_ties(own[:, :2], obs.agent_mask)
    tied = push + (l_d * tie)[:, None] * jnp.asarray(TIE_DIRECTION, push.dtype)
    push = jnp.where((tie != 0)[:, None], tied, push)
    return f_h, a_i * push


def potential_force(obs: Observation, l_d, a_h=1.0, a_i=1.0):
    """-a_h grad U_h - a_I sum_j grad U_I (eqn:fi without the damping term), (A, 2)."""
    f_h, f_i = potential_terms(obs, l_d, a_h, a_i)
    return f_h + f_i


def controller_action(obs: Observation, params: EnvParams, cfg: ControllerConfig, key=None):
    """Acceleration (A, 2) from the observation alone (eqn:fi), norm-clipped to a_max."""
    force = potential_force(obs, params.l_d, cfg.a_h, cfg.a_i)
    a = force - cfg.c * obs.own[:, 2:4]
    if cfg.noise > 0 and key is not None:
        a = a + cfg.noise * jax.random.normal(key, a.shape)
    a = clip_norm(a, params.a_max)
    return jnp.where(obs.agent_mask[:, None], a, 0.0)


def make_controller_policy(cfg: ControllerConfig | None = None):
    """The controller as ``policy(key, obs, params) -> action``."""
    cfg = cfg or ControllerConfig()

    def policy(key, obs: Observation, params: EnvParams):
        return controller_action(obs, params, cfg, key)

    policy.controller_config = cfg  # lets evaluation run it on the batch-minor kernel
    return policy
