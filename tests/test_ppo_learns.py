"""PPO learns a task with a known optimum, from a random initialisation, in seconds.

The task is a contextual continuous bandit: context x ~ U[-1, 1]^2, reward -|a - a*(x)|^2 with
a*(x) = W x (W fixed). The optimal mean action has return 0; a random network starts near
-E|W x|^2. The loop uses the project's own pieces (the clipped surrogate, the advantage
standardisation, the Gaussian log-density, Adam with the trainer's optimiser), so a broken
advantage, ratio or update makes it fail, which the mutation cases below check.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import optax
import pytest
from flax import linen as nn

from jaxcover import losses, ppo
from jaxcover.networks import gaussian_log_prob

W = jnp.array([[0.6, -0.3], [0.2, 0.5]])


class TinyPolicy(nn.Module):
    @nn.compact
    def __call__(self, x):
        h = nn.tanh(nn.Dense(16)(x))
        mean = nn.Dense(2)(h)
        log_std = self.param("log_std", nn.initializers.constant(-1.0), (2,))
        return mean, jnp.broadcast_to(log_std, mean.shape)


def _reward(x, a):
    return -jnp.sum(jnp.square(a - x @ W.T), axis=-1)


def _train(key, iterations=60, mutate=None):
    pi = TinyPolicy()
    k_init, key = jax.random.split(key)
    params = pi.init(k_init, jnp.zeros((1, 2)))
    tx = ppo.optimizer(3e-3, 10.0)
    opt = tx.init(params)
    n, epochs, mbs = 256, 4, 4

    def iteration(carry, k):
        params, opt = carry
        kx, ka, kp = jax.random.split(k, 3)
        x = jax.random.uniform(kx, (n, 2), minval=-1.0, maxval=1.0)
        mean, log_std = pi.apply(params, x)
        a = mean + jnp.exp(log_std) * jax.random.normal(ka, mean.shape)
        logp = gaussian_log_prob(mean, log_std, a)
        r = _reward(x, a)
        # horizon 1: the return is the reward; the batch mean is the baseline
        adv = losses.normalize_advantages(
            (r - r.mean())[None, :, None], jnp.ones((1, n, 1), bool), "batch"
        )[0, :, 0]
        if mutate == "advantage_sign":
            adv = -adv
        mask = jnp.ones((n,), bool)

        def step(carry, idx):
            params, opt = carry

            def loss(p):
                m, ls = pi.apply(p, x[idx])
                old = logp[idx]
                if mutate == "ratio_of_new_to_new":  # a ratio that is 1 with no gradient
                    old = gaussian_log_prob(m, ls, a[idx])
                out = losses.ppo_actor_loss(m, ls, a[idx], old, adv[idx], mask[idx], 0.2, 0.0)
                return out[0]

            g = jax.grad(loss)(params)
            if mutate == "no_update":
                g = jax.tree.map(jnp.zeros_like, g)
            u, opt = tx.update(g, opt, params)
            return (optax.apply_updates(params, u), opt), None

        perms = jax.vmap(lambda kk: jax.random.permutation(kk, n).reshape(mbs, -1))(
            jax.random.split(kp, epochs)
        )
        (params, opt), _ = jax.lax.scan(step, (params, opt), perms.reshape(-1, n // mbs))
        return (params, opt), None

    def mean_return(params):
        x = jax.random.uniform(jax.random.PRNGKey(99), (2048, 2), minval=-1.0, maxval=1.0)
        return jnp.mean(_reward(x, pi.apply(params, x)[0]))

    start = mean_return(params)
    (params, _), _ = jax.lax.scan(iteration, (params, opt), jax.random.split(key, iterations))
    return start, mean_return(params)


def test_ppo_reaches_the_known_optimum():
    start, end = map(float, jax.jit(_train)(jax.random.PRNGKey(0)))
    chex.assert_scalar_negative(start + 0.05)  # a random policy is far from the optimum (0)
    assert end > -0.005, (start, end)  # within 3% of the start's gap to the optimum


@pytest.mark.parametrize("mutate", ["advantage_sign", "ratio_of_new_to_new", "no_update"])
def test_broken_ppo_does_not(mutate):
    start, end = map(float, jax.jit(lambda k: _train(k, mutate=mutate))(jax.random.PRNGKey(0)))
    assert end < -0.02, (mutate, start, end)


U_STAR = jnp.array([0.8, -0.5, 0.3])  # the optimal log-gains of the episodic bandit below


def _train_gains(key, iterations=80, mutate=None):
    """The gains' episodic surrogate (losses.episodic_gain_loss) on a bandit over log-gains:
    episodes draw u ~ N(m, 0.3^2), return -|u - U_STAR|^2; 8 "environments" of 8 episodes,
    advantages standardised per environment (losses.episode_advantages)."""
    sigma, b = 0.3, 64
    tx = ppo.optimizer(2e-2, 10.0)
    m = jnp.zeros(3)
    opt = tx.init(m)

    def iteration(carry, k):
        m, opt = carry
        u = m + sigma * jax.random.normal(k, (b, 3))
        adv = losses.episode_advantages(-jnp.sum(jnp.square(u - U_STAR), -1), 8)
        if mutate == "advantage_sign":
            adv = -adv
        old = m if mutate != "ratio_of_new_to_new" else None

        def step(carry, _):
            p, o = carry
            # the mutation: a ratio of the new mean to itself (1, with no gradient)
            loss = lambda q: losses.episodic_gain_loss(
                u, q, q if old is None else old, adv, sigma, 0.2
            )[0]
            g = jax.grad(loss)(p)
            upd, o = tx.update(g, o, p)
            return (optax.apply_updates(p, upd), o), None

        return jax.lax.scan(step, (m, opt), None, length=4)[0], None

    (m, _), _ = jax.lax.scan(iteration, (m, opt), jax.random.split(key, iterations))
    return m


def test_episodic_gains_reach_the_known_optimum():
    m = jax.jit(_train_gains)(jax.random.PRNGKey(0))
    assert float(jnp.max(jnp.abs(m - U_STAR))) < 0.1, m


@pytest.mark.parametrize("mutate", ["advantage_sign", "ratio_of_new_to_new"])
def test_broken_episodic_gains_do_not(mutate):
    m = jax.jit(lambda k: _train_gains(k, mutate=mutate))(jax.random.PRNGKey(0))
    assert float(jnp.max(jnp.abs(m - U_STAR))) > 0.3, (mutate, m)
