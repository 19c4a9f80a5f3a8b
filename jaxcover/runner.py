"""The state a MAPPO run carries between iterations, and its keys and optimisers.

:class:`RunnerState` is what a checkpoint holds (:mod:`jaxcover.checkpoint`); :class:`Batch` is
one update's flat samples; :func:`role_keys` and :func:`seed_keys` derive every key of a run from
its seed, one key per use.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct


class RoleKeys(NamedTuple):
    """The keys one run derives from its seed key, one per use (never one key for two)."""

    net: jax.Array  # network initialisation
    bc: jax.Array  # BC / DAgger pre-training
    run: jax.Array  # the PPO runner's key chain
    seeds: jax.Array  # the roots of further seeds (:func:`seed_keys`)


def role_keys(key) -> RoleKeys:
    """Split a run's key into its roles (with JAX's partitionable threefry, the default here,
    ``split(key, n)[i]`` does not depend on n)."""
    return RoleKeys(*jax.random.split(key, 4))


def seed_keys(seed: int, k: int) -> jax.Array:
    """(k,) root keys of ``k`` seeds of one config: index 0 is ``PRNGKey(seed)`` (the
    single-seed run), the others are split from its ``seeds`` role, so that no seed's root is
    a key another seed uses."""
    root = jax.random.PRNGKey(seed)
    return jax.random.split(role_keys(root).seeds, k).at[0].set(root)


@struct.dataclass
class RunnerState:
    actor_params: dict
    critic_params: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    key: jax.Array
    iteration: jax.Array
    tag: jax.Array  # seed index (for logs of vmapped runs)


@struct.dataclass
class Batch:
    own: jax.Array  # (N, A, 8 + obs_rays)
    others: jax.Array  # (N, A, A-1, 2)
    others_mask: jax.Array  # (N, A, A-1)
    agent_mask: jax.Array  # (N, A)
    l_d: jax.Array  # (N,)
    tfrac: jax.Array  # (N,) t / T
    action: jax.Array  # (N, A, 2)
    base: jax.Array  # (N, A, 2) controller action (residual actors), zeros otherwise
    log_gains: jax.Array  # (N, 1, 3) the episode's drawn log-gains (ppo.gain_noise), else 0
    logp: jax.Array  # (N, A)
    advantage: jax.Array  # (N, A)
    target: jax.Array  # (N, A)


class Episodes(NamedTuple):
    """Per-episode data of the gains' episodic surrogate (``ppo.gain_noise``)."""

    log_gains: jax.Array  # (B, 3) drawn: gain_rate * theta_old + gain_noise * xi
    theta: jax.Array  # (3,) theta_old, the actor's gains parameter in the rollout
    advantage: jax.Array  # (B,) the episode's return, standardised per environment


def optimizer(lr, clip, anneal_steps=None, inject=False):
    """Adam (eps 1e-5) after global-norm clipping, optionally annealed linearly to 0."""
    if inject:  # learning rate kept in the optimiser state (a traced, vmappable value)
        return optax.inject_hyperparams(
            lambda learning_rate: optimizer(learning_rate, clip, anneal_steps)
        )(learning_rate=lr)
    sched = optax.linear_schedule(lr, 0.0, anneal_steps) if anneal_steps else lr
    return optax.chain(optax.clip_by_global_norm(clip), optax.adam(sched, eps=1e-5))


def set_learning_rates(rs: RunnerState, actor_lr=None, critic_lr=None) -> RunnerState:
    """Replace the (base) learning rates held in the optimiser states; traceable and vmappable.

    Needs a trainer built with ``make_train(..., inject_lr=True)``. With ``ppo.anneal_lr`` the
    linear decay to zero starts from the new value.
    """

    def put(opt, lr):
        if lr is None:
            return opt
        if not hasattr(opt, "hyperparams"):
            raise ValueError("set_learning_rates needs make_train(config, inject_lr=True)")
        old = opt.hyperparams["learning_rate"]
        hp = {**opt.hyperparams, "learning_rate": jnp.asarray(lr, old.dtype)}
        return opt._replace(hyperparams=hp)

    return rs.replace(
        actor_opt=put(rs.actor_opt, actor_lr), critic_opt=put(rs.critic_opt, critic_lr)
    )


def warm_start(rs: RunnerState, actor_params, critic_params) -> RunnerState:
    """``rs`` with the ``init_from`` parameters (:func:`jaxcover.checkpoint.load_init_params`);
    ``critic_params`` None (a policy file) keeps ``rs``'s freshly initialised critic."""
    if critic_params is None:
        critic_params = rs.critic_params
    return rs.replace(actor_params=actor_params, critic_params=critic_params)
