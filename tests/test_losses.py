"""The losses and advantage estimates on hand-computed cases and against a float64 NumPy loop.

Padded agents must carry no weight: every loss is checked with a padded agent whose inputs are
absurd, and must equal the loss over the real agents alone.
"""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcover import bc, losses
from jaxcover.networks import gaussian_log_prob


def _gae_numpy(r, v, gamma, lam):
    """A_t = delta_t + gamma lam A_{t+1}, a float64 loop over time (axis 0), V_T = 0."""
    r, v = np.asarray(r, np.float64), np.asarray(v, np.float64)
    adv = np.zeros_like(r)
    nxt_adv = np.zeros_like(r[0])
    for t in reversed(range(len(r))):
        nxt_v = v[t + 1] if t + 1 < len(r) else np.zeros_like(v[0])
        nxt_adv = r[t] + gamma * nxt_v - v[t] + gamma * lam * nxt_adv
        adv[t] = nxt_adv
    return adv


def test_gae_hand_computed():
    # three unit rewards, zero values, gamma 0.5, lambda 1: the discounted returns
    adv, target = losses.gae_advantages(jnp.ones(3), jnp.zeros(3), 0.5, 1.0)
    np.testing.assert_allclose(adv, [1.75, 1.5, 1.0])
    np.testing.assert_allclose(target, [1.75, 1.5, 1.0])
    # lambda 0: the one-step TD residuals r_t + gamma V_{t+1} - V_t, no bootstrap at the end
    v = jnp.array([1.0, 2.0, 4.0])
    adv, target = losses.gae_advantages(jnp.ones(3), v, 0.5, 0.0)
    np.testing.assert_allclose(adv, [1 + 1 - 1, 1 + 2 - 2, 1 - 4])
    np.testing.assert_allclose(target, adv + v)


@pytest.mark.parametrize("gamma,lam", [(0.99, 0.95), (0.9, 1.0), (0.7, 0.0), (1.0, 0.5)])
def test_gae_matches_numpy_loop_and_mc_returns(gamma, lam):
    kr, kv = jax.random.split(jax.random.PRNGKey(0))
    r = jax.random.normal(kr, (40, 3, 4))  # (T, B, A)
    v = jax.random.normal(kv, (40, 3, 4))
    adv, target = losses.gae_advantages(r, v, gamma, lam)
    chex.assert_shape((adv, target), (40, 3, 4))
    np.testing.assert_allclose(adv, _gae_numpy(r, v, gamma, lam), rtol=1e-4, atol=1e-4)
    if lam == 1.0:  # an independent implementation: bc's Monte-Carlo returns
        np.testing.assert_allclose(target, bc.discounted_returns(r, gamma), rtol=1e-4, atol=1e-4)


def _actor_inputs(advantage, ratio=None):
    mean = jnp.array([[0.1, -0.2], [0.3, 0.0], [5.0, -7.0]])
    log_std = jnp.full((2,), -1.0)
    action = jnp.array([[0.2, -0.1], [0.1, 0.4], [-3.0, 9.0]])
    logp = gaussian_log_prob(mean, log_std, action)
    old = logp if ratio is None else logp - jnp.log(jnp.asarray(ratio))
    return mean, log_std, action, old, jnp.asarray(advantage, jnp.float32)


def test_ppo_actor_loss_ignores_padded_agents():
    mask = jnp.array([True, True, False])
    mean, log_std, action, old, adv = _actor_inputs([1.0, 3.0, 1000.0])
    loss, (ent, kl, frac) = losses.ppo_actor_loss(mean, log_std, action, old, adv, mask, 0.2, 0.0)
    np.testing.assert_allclose(loss, -(1.0 + 3.0) / 2, rtol=1e-6)  # ratio 1: -mean advantage
    np.testing.assert_allclose([kl, frac], [0.0, 0.0], atol=1e-7)
    # the padded agent's advantage, action and mean change nothing, and get no gradient
    other = losses.ppo_actor_loss(
        mean.at[2].set(-40.0),
        log_std,
        action.at[2].set(12.0),
        old,
        adv.at[2].set(-5.0),
        mask,
        0.2,
        0.0,
    )[0]
    np.testing.assert_allclose(other, loss, rtol=1e-6)
    g = jax.grad(lambda m: losses.ppo_actor_loss(m, log_std, action, old, adv, mask, 0.2, 0.0)[0])
    grad = np.asarray(g(mean))
    assert np.all(grad[2] == 0) and np.abs(grad[:2]).max() > 0


def test_ppo_actor_loss_clips_the_ratio():
    """eqn:clip: min(rA, clip(r, 1-eps, 1+eps) A), one agent at a time."""
    one = jnp.array([True, False, False])
    cases = [  # (ratio, advantage, surrogate)
        (np.exp(0.4), 1.0, 1.2),  # above 1 + eps with A > 0: clipped
        (0.5, -1.0, -0.8),  # below 1 - eps with A < 0: clipped
        (0.5, 1.0, 0.5),  # below 1 - eps with A > 0: the unclipped term is the minimum
        (1.1, -1.0, -1.1),  # inside the band
    ]
    for ratio, a, surr in cases:
        mean, log_std, action, old, adv = _actor_inputs([a, 0.0, 0.0], ratio=[ratio, 1.0, 1.0])
        loss, (_, _, frac) = losses.ppo_actor_loss(mean, log_std, action, old, adv, one, 0.2, 0.0)
        np.testing.assert_allclose(loss, -surr, rtol=1e-5, err_msg=f"ratio {ratio}, A {a}")
        assert float(frac) == float(abs(ratio - 1) > 0.2)
    # the entropy bonus enters with its coefficient
    mean, log_std, action, old, adv = _actor_inputs([0.0, 0.0, 0.0])
    loss, (ent, _, _) = losses.ppo_actor_loss(mean, log_std, action, old, adv, one, 0.2, 0.5)
    np.testing.assert_allclose(loss, -0.5 * ent, rtol=1e-6)
    np.testing.assert_allclose(ent, 2 * (-1.0 + 0.5 * np.log(2 * np.pi * np.e)), rtol=1e-6)


def test_value_and_bc_losses_ignore_padded_agents():
    mask = jnp.array([[True, False], [True, True]])
    values = jnp.array([[0.0, 0.0], [1.0, 2.0]])
    targets = jnp.array([[1.0, 100.0], [3.0, 2.0]])
    np.testing.assert_allclose(losses.value_loss(values, targets, mask), (1 + 4 + 0) / 3)
    mean = jnp.zeros((2, 2, 2))
    expert = jnp.array([[[1.0, 0.0], [50.0, 50.0]], [[0.0, 2.0], [1.0, 1.0]]])
    np.testing.assert_allclose(losses.bc_loss(mean, expert, mask), (1 + 4 + 2) / 3)
    # no real agent at all: zero, not NaN
    none = jnp.zeros_like(mask)
    assert float(losses.value_loss(values, targets, none)) == 0.0


def test_normalize_advantages_scopes():
    key = jax.random.PRNGKey(3)
    t, e, k, a = 5, 3, 2, 4
    # each environment's advantages on their own scale, padded agents with huge values
    scale = jnp.array([1.0, 30.0, 1000.0])
    adv = (
        jax.random.normal(key, (t, e, k, a)) * scale[None, :, None, None]
        + scale[None, :, None, None]
    )
    mask = jnp.ones((t, e, k, a), bool).at[..., -1].set(False)
    adv = jnp.where(mask, adv, 1e6).reshape(t, e * k, a)
    mask = mask.reshape(t, e * k, a)
    out = losses.normalize_advantages(adv, mask, "env", episodes_per_env=k).reshape(t, e, k, a)
    m = mask.reshape(t, e, k, a)
    for j in range(e):  # every environment has mean 0 and std 1 over its real agents
        x = out[:, j][m[:, j]]
        np.testing.assert_allclose(float(x.mean()), 0.0, atol=1e-5)
        np.testing.assert_allclose(float(x.std()), 1.0, atol=1e-4)
    whole = losses.normalize_advantages(adv, mask, "batch")
    np.testing.assert_allclose(float(whole[mask].std()), 1.0, atol=1e-4)
    assert float(whole.reshape(t, e, k, a)[:, 0][m[:, 0]].std()) < 0.01  # env 0 drowned
    step = losses.normalize_advantages(adv, mask, "timestep")
    for i in range(t):
        np.testing.assert_allclose(float(step[i][mask[i]].mean()), 0.0, atol=1e-5)


def test_explained_variance():
    key = jax.random.PRNGKey(4)
    y = jax.random.normal(key, (100, 3))
    mask = jnp.ones_like(y, bool)
    assert float(losses.explained_variance(y, y, mask)) == pytest.approx(1.0)
    assert float(losses.explained_variance(jnp.zeros_like(y), y, mask)) == pytest.approx(
        0.0, abs=1e-6
    )
    assert float(losses.explained_variance(-y, y, mask)) == pytest.approx(-3.0, rel=1e-4)
    assert np.isnan(float(losses.explained_variance(y, jnp.ones_like(y), mask)))


def test_log_phi_shaping_telescopes_and_splits_over_real_agents():
    """Potential-based: the discounted sum over an episode is gamma^T psi(Phi_T) - psi(Phi_0)
    (so no policy gains from it but through the final Phi), split equally over the real agents;
    Phi at or below the threshold counts as the threshold."""
    gamma, coef, th = 0.99, 17.0, 0.15
    phi = jnp.asarray([40.0, 9.0, 3.0, 0.5, 0.1, 0.2, 0.12])  # Phi_0 .. Phi_T
    mask = jnp.broadcast_to(jnp.asarray([True, True, True, False]), (6, 4))
    f = losses.log_phi_shaping(phi[:-1], phi[1:], mask, gamma, coef, th)
    chex.assert_shape(f, (6, 4))
    np.testing.assert_array_equal(np.asarray(f[:, 3]), 0.0)
    np.testing.assert_allclose(np.asarray(f[:, 0]), np.asarray(f[:, 2]))
    team = np.asarray(f.sum(axis=1))
    disc = np.sum(team * gamma ** np.arange(6))
    psi = lambda x: -np.log(max(x, th) / th)  # noqa: E731
    np.testing.assert_allclose(disc, coef * (gamma**6 * psi(0.12) - psi(40.0)), rtol=1e-5)
    # below the threshold, steps there are shaped by the discount alone: psi = 0
    np.testing.assert_allclose(team[4], coef * (gamma * psi(0.2) - psi(0.1)), rtol=1e-6)


def test_successive_cosine():
    g = jnp.asarray([[1.0, 0.0], [2.0, 0.0], [0.0, 3.0], [0.0, -1.0]])
    # pairs: (same direction 1), (orthogonal 0), (opposite -1)
    np.testing.assert_allclose(float(losses.successive_cosine(g)), 0.0, atol=1e-7)
    np.testing.assert_allclose(float(losses.successive_cosine(g[:2])), 1.0, rtol=1e-6)
    np.testing.assert_allclose(float(losses.successive_cosine(g[2:])), -1.0, rtol=1e-6)


def test_failure_penalty_only_on_the_last_step_of_failed_episodes():
    """-penalty at the last step of an episode that ends at Phi >= 0.15, split over its real
    agents; nothing for an episode that ends below, nothing before the last step."""
    phi = jnp.asarray([[3.0, 3.0], [0.1, 2.0], [0.1, 0.15]])  # (T=3, B=2): B0 ends below
    mask = jnp.broadcast_to(jnp.asarray([True, True, False]), (3, 2, 3))
    f = losses.failure_penalty(phi, mask, 100.0)
    chex.assert_shape(f, (3, 2, 3))
    np.testing.assert_array_equal(np.asarray(f[:2]), 0.0)
    np.testing.assert_array_equal(np.asarray(f[2, 0]), 0.0)
    np.testing.assert_allclose(np.asarray(f[2, 1]), [-50.0, -50.0, 0.0])
