"""Losses: behaviour cloning (eqn:bc_loss), PPO clip (eqn:clip), critic MSE (eqn:cli).

All losses average over real agents only (``mask``), so padded agents carry no weight.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxcover.metrics import PHI_THRESHOLD
from jaxcover.networks import gaussian_entropy, gaussian_log_prob


def masked_mean(x, mask, axis=None, keepdims=False):
    """Mean of ``x`` over the entries where ``mask`` is set (over ``axis``; all by default)."""
    mask = mask.astype(x.dtype)
    total = jnp.sum(x * mask, axis=axis, keepdims=keepdims)
    return total / jnp.maximum(jnp.sum(mask, axis=axis, keepdims=keepdims), 1.0)


def normalize_advantages(adv, mask, scope: str, episodes_per_env: int = 1):
    """Advantages (T, B, A) standardised over the real agents, per ``scope``:
    "batch" (all samples), "env" (per environment: the ``episodes_per_env`` consecutive
    episodes of one task, as the authors' released code does) or "timestep" (per time step)."""
    t, b, a = adv.shape
    if scope == "env":
        k = episodes_per_env
        x = jnp.moveaxis(adv.reshape(t, b // k, k, a), 1, 0)  # (E, T, K, A)
        m = jnp.moveaxis(mask.reshape(t, b // k, k, a), 1, 0)
        axes = (1, 2, 3)
    else:
        x, m = adv, mask
        axes = (1, 2) if scope == "timestep" else None
    mu = masked_mean(x, m, axes, keepdims=True)
    sd = jnp.sqrt(masked_mean(jnp.square(x - mu), m, axes, keepdims=True))
    x = (x - mu) / (sd + 1e-8)
    if scope == "env":
        x = jnp.moveaxis(x, 0, 1).reshape(t, b, a)
    return x


def explained_variance(values, targets, mask):
    """1 - Var[target - V] / Var[target] over the entries where ``mask`` is set (NaN if none
    vary)."""
    mask = mask.astype(jnp.float32)
    mu = masked_mean(targets, mask)
    var_t = masked_mean(jnp.square(targets - mu), mask)
    err = targets - values
    mu_e = masked_mean(err, mask)
    var_e = masked_mean(jnp.square(err - mu_e), mask)
    return jnp.where(var_t > 0, 1.0 - var_e / jnp.where(var_t > 0, var_t, 1.0), jnp.nan)


def shape_reward(reward, scale: float, log_scale: float = 0.0):
    """Reward as the returns see it: ``scale * r``, or with ``log_scale = s > 0`` (an option
    beyond the paper) ``scale * -log(1 + |r| / s)``.

    R^i <= 0 spans five orders of magnitude (-M ~ 10^2 outside, -Phi^i ~ 10^-2 near a subcover);
    the log keeps the ordering but gives the late, near-threshold phase of an episode a share of
    the return comparable to the early one.
    """
    if log_scale > 0:
        reward = -jnp.log1p(-reward / log_scale)
    return reward * scale


def _split_over_agents(team, agent_mask):
    """A team reward ``team`` (...,) split equally over the real agents: (..., A)."""
    mask = agent_mask.astype(jnp.float32)
    n = jnp.maximum(jnp.sum(mask, axis=-1, keepdims=True), 1.0)
    return team[..., None] * mask / n


def time_reward(phi, agent_mask, threshold: float = PHI_THRESHOLD):
    """Reward of the ``ppo.objective: time`` option (beyond the paper): -1 for every step after
    which Phi_{t+1} >= threshold, split equally over the real agents.

    The team return is then minus the number of steps spent at or above the success threshold,
    i.e. minus the convergence time (in steps) of an episode that succeeds without dipping
    below early: the evaluation metric itself, rather than the potential as a proxy for it.
    ``phi`` (...,), ``agent_mask`` (..., A) -> (..., A).
    """
    return _split_over_agents(-(phi >= threshold).astype(jnp.float32), agent_mask)


def failure_penalty(phi, agent_mask, penalty: float, threshold: float = PHI_THRESHOLD):
    """Terminal cost for ``ppo.objective: time``: -penalty on the last step of an episode that
    ends at Phi >= threshold (it failed), split equally over the real agents, zero elsewhere.
    ``phi`` (T, ...) is Phi after each step, ``agent_mask`` (T, ..., A) -> (T, ..., A)."""
    last = jnp.zeros(phi.shape, jnp.float32).at[-1].set(1.0)
    failed = (phi[-1] >= threshold).astype(jnp.float32)
    return _split_over_agents(-penalty * last * failed, agent_mask)


def log_phi_shaping(phi_prev, phi, agent_mask, gamma: float, coef: float, threshold=PHI_THRESHOLD):
    """Potential-based shaping (Ng, Harada and Russell 1999) for ``ppo.objective: time``:
    coef * (gamma psi(s_{t+1}) - psi(s_t)) with psi = -log(max(Phi, threshold) / threshold),
    split equally over the real agents. Shaping of this form leaves the optimal policies of the
    time objective unchanged; with coef ~ the steps per e-fold of Phi, psi is about minus the
    steps still to go, so a step that lowers Phi faster than expected is credited at once
    rather than through a 300-step return. ``phi_prev``, ``phi`` (...,) are Phi before and after
    the step, ``agent_mask`` (..., A) -> (..., A)."""

    def psi(x):
        return -jnp.log(jnp.maximum(x, threshold) / threshold)

    return _split_over_agents(coef * (gamma * psi(phi) - psi(phi_prev)), agent_mask)


def gae_advantages(rewards, values, gamma: float, lam: float):
    """Generalised advantage estimates along axis 0 (time), with no bootstrap after the last
    step (the 30 s horizon): delta_t = r_t + gamma V_{t+1} - V_t (V_T = 0) and
    A_t = delta_t + gamma lam A_{t+1}. Returns (advantages, value targets A_t + V_t).
    lam = 1 gives the Monte-Carlo returns minus V, lam = 0 the one-step TD residuals."""
    nxt = jnp.concatenate([values[1:], jnp.zeros_like(values[:1])])
    delta = rewards + gamma * nxt - values

    def body(carry, d):
        carry = d + gamma * lam * carry
        return carry, carry

    _, adv = jax.lax.scan(body, jnp.zeros_like(delta[0]), delta, reverse=True)
    return adv, adv + values


def bc_loss(mean, expert_action, mask):
    """L^BC = mean ||a_hat - mu_theta(o)||^2 over real agents (eqn:bc_loss)."""
    return masked_mean(jnp.sum(jnp.square(expert_action - mean), axis=-1), mask)


def value_loss(values, targets, mask):
    """L(phi) = mean (V_hat^i - V_phi(z^i))^2 over agents and samples (eqn:cli)."""
    return masked_mean(jnp.square(targets - values), mask)


def clipped_surrogate(log_ratio, advantage, clip_eps):
    """Per-sample min(r A, clip(r, 1 -+ eps) A) of eqn:clip, the KL estimate (r - 1) - log r
    and the ratio r = exp(log_ratio)."""
    ratio = jnp.exp(log_ratio)
    surr = jnp.minimum(ratio * advantage, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * advantage)
    return surr, (ratio - 1) - log_ratio, ratio


def ppo_actor_loss(mean, log_std, action, old_logp, advantage, mask, clip_eps, ent_coef):
    """Negative clipped surrogate J(theta) (eqn:clip) minus an entropy bonus.

    Returns (loss, aux) with aux = (entropy, approx_kl, clip_fraction).
    """
    log_ratio = gaussian_log_prob(mean, log_std, action) - old_logp
    surr, kl, ratio = clipped_surrogate(log_ratio, advantage, clip_eps)
    entropy = masked_mean(gaussian_entropy(log_std), mask)
    loss = -masked_mean(surr, mask) - ent_coef * entropy
    approx_kl = masked_mean(kl, mask)
    clip_frac = masked_mean((jnp.abs(ratio - 1) > clip_eps).astype(jnp.float32), mask)
    return loss, (entropy, approx_kl, clip_frac)


def episodic_gain_loss(log_gains, mean_log_gains, old_mean, advantage, sigma, clip_eps):
    """Clipped surrogate of the per-episode gains (``ppo.gain_noise``): each episode drew its
    log-gains u ~ N(m_old, sigma^2 I) once, at its start; the ratio is N(u; m, sigma) /
    N(u; m_old, sigma) with m the current mean. ``log_gains`` (B, 3), means (3,), advantage (B,).
    Returns (loss, approx_kl)."""
    z_new = (log_gains - mean_log_gains) / sigma
    z_old = (log_gains - old_mean) / sigma
    log_ratio = 0.5 * jnp.sum(z_old * z_old - z_new * z_new, axis=-1)
    surr, kl, _ = clipped_surrogate(log_ratio, advantage, clip_eps)
    return -jnp.mean(surr), jnp.mean(kl)


def episode_advantages(returns, episodes_per_env: int):
    """Episode returns (B,) standardised within each environment's ``episodes_per_env``
    consecutive episodes (:func:`normalize_advantages` "env" with one step and one agent)."""
    one = returns[None, :, None]
    return normalize_advantages(one, jnp.ones(one.shape, bool), "env", episodes_per_env)[0, :, 0]


def successive_cosine(g):
    """Mean cosine between successive rows of ``g`` (K, P): the actor's minibatch gradients of
    one update, in order. Near 1, the minibatches agree on the direction; near 0, each step is
    mostly sampling noise and the updates add up to a random walk (a larger batch per step, or
    a lower-variance advantage, is then what helps). NaN with fewer than two rows."""
    a, b = g[:-1], g[1:]
    dot = jnp.sum(a * b, axis=-1)
    norm = jnp.linalg.norm(a, axis=-1) * jnp.linalg.norm(b, axis=-1)
    return jnp.mean(dot / jnp.maximum(norm, 1e-30))
