"""Actor and critic networks (Flax linen), Sec. IV-C and IV-D of the paper.

Actor (shared by all agents, parameter sharing): an LSTM reads the other agents' relative
positions o~^i, sorted by descending norm (nearest last); padded entries leave the carry
untouched. Its final hidden state h^i is embedded, concatenated
with the internal state s^i and passed through an MLP to the mean of a Gaussian policy; the
log-std is a learned vector. Beyond the paper, a residual actor's mean is the classical
controller's action (eqn:fi, optionally with learned gains on its three terms) plus a learned
correction.

Critic: an embedding of every agent's internal state s^i (linear in the paper; a ReLU layer, as in
the released code), scaled dot-product self-attention
(eqn:attention) with padded agents masked out as keys, residual + layer norm, a feed-forward
block with residual + layer norm, and a shared MLP giving one value V_phi(z^i) per agent. The
state value is their sum (value decomposition).

The LSTM scans the sequence with the whole batch inside the cell (the input projection for all
steps is one matmul), which on CPU is several times faster than vmapping per-sample scans.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn

from jaxcover.controller import ControllerConfig, controller_action, potential_terms
from jaxcover.env import OWN_FEATURES
from jaxcover.envdefs import clip_norm
from jaxcover.geometry import safe_norm

PLAN_FEATURES = 2  # network.obs_plan: the offset to the agent's layout target


@dataclass(frozen=True)
class NetworkConfig:
    lstm_hidden: int = 32
    lstm_embed: int = 32  # linear layer after the LSTM (released: 64)
    actor_hidden: tuple[int, ...] = (128, 128)
    critic_model: int = 32  # d_m
    critic_key: int = 64  # d_k = d_v
    critic_ff: int = 128
    critic_head: int = 128
    input_scale: float = 0.2  # positions/velocities/distances are O(10): scale to O(1)
    init_log_std: float = -1.2  # std ~ 0.3
    min_log_std: float = -4.6  # std >= 0.01
    max_log_std: float = -0.69  # std <= 0.5 (released clamp)
    a_max: float = 2.0  # action mean = a_max * tanh(.) per axis
    use_ld: bool = False  # also feed l_d (an option beyond the paper)
    # Beyond the paper: the mean is the classical controller's action plus a learned correction
    # residual_scale * tanh(.), so the initial policy is the controller itself.
    residual: bool = False
    # Beyond the paper: the critic also sees the elapsed fraction of the episode, t / T. With a
    # fixed 30 s horizon and no bootstrap, the return depends on the time left (the paper's
    # critic must guess it).
    critic_time: bool = False
    residual_scale: float = 1.0
    # Beyond the paper: with g > 0 the residual correction is multiplied by
    # tanh((|a_ctrl| + |v|) / g), so it vanishes where the controller is at rest and the
    # controller's equilibria (the subcovers it reaches) are kept; only transients are learned.
    residual_gate: float = 0.0
    # Beyond the paper: with false, only the agent's own speed opens the gate, tanh(|v| / g):
    # at every rest point of the closed loop the correction is zero, so the policy can only
    # settle where the controller does (a critical point of Phi), never in a configuration that
    # a learned correction holds against the controller's force.
    residual_gate_on_action: bool = True
    # Beyond the paper, with residual: the frame the correction is learned in. "world": the
    # MLP reads and writes world axes. "controller": every vector it reads (position, velocity,
    # the boundary direction, the others' offsets) is rotated into the frame of the controller's
    # action (e1 = a_ctrl / |a_ctrl|, e2 = e1 rotated by 90 degrees; the boundary direction where
    # a_ctrl = 0), and its output (c1, c2) is the correction c1 e1 + c2 e2. A constant output is
    # then a gain on the controller's force, not a drift of the whole team in one world direction,
    # which is what a noisy gradient's largest component (the output bias) otherwise moves.
    residual_frame: str = "world"
    # Beyond the paper, with residual: the base is eqn:fi with learned gains,
    #   clip(exp(w_h) a_h (-grad U_h) + exp(w_I) a_I (-sum grad U_I) - exp(w_c) c v, a_max),
    # w = gain_rate * theta, theta (3,) an actor parameter starting at 0 (the controller's own
    # gains). PPO can then move the controller's stiffness and damping as well as the correction
    # on top of it; gain_rate makes Adam's step of about lr move log-gains gain_rate x faster.
    learn_gains: bool = False
    gain_rate: float = 4.0
    # Beyond the paper: the actor also reads its offset to its own target in a per-episode Lloyd
    # layout (jaxcover.layout.plan_features: PLAN_FEATURES more columns at the end of s^i, in
    # input_scale metres), planned once from the start line with the config's layout section
    # (jaxcover.layout.LayoutConfig). The layout exists at every n and on every polygon,
    # so the input carries to an unseen agent count; the critic does not read it.
    obs_plan: bool = False
    # With obs_plan and a non-residual actor: the MLP's output at the same observation with the
    # agent at rest on its target (velocity and target offset 0) is subtracted before the tanh,
    # so an agent at rest on its target gets exactly zero action, as from the tracking law it
    # imitates, instead of settling where a learned bias balances the offset's pull.
    plan_anchor: bool = False

    def __post_init__(self):
        if self.plan_anchor and (not self.obs_plan or self.residual):
            raise ValueError(
                "plan_anchor needs obs_plan and a non-residual actor (residual: false)"
            )
        if self.residual_frame not in ("world", "controller"):
            raise ValueError(
                f"residual_frame must be 'world' or 'controller', got {self.residual_frame!r}"
            )
        if self.learn_gains and not self.residual:
            raise ValueError("learn_gains needs a residual actor (residual: true)")
        if self.gain_rate <= 0:
            raise ValueError(f"gain_rate must be positive, got {self.gain_rate}")
        if self.residual_gate < 0:
            raise ValueError(f"residual_gate must be >= 0, got {self.residual_gate}")
        for name in (
            "lstm_hidden",
            "lstm_embed",
            "critic_model",
            "critic_key",
            "critic_ff",
            "critic_head",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"network size {name} must be positive, got {getattr(self, name)}")
        if not self.actor_hidden or min(self.actor_hidden) <= 0:
            raise ValueError(
                f"actor_hidden must list positive widths, got {list(self.actor_hidden)}"
            )
        if self.min_log_std > self.max_log_std:
            raise ValueError(
                f"min_log_std ({self.min_log_std}) must be <= max_log_std ({self.max_log_std})"
            )
        if self.a_max <= 0 or self.input_scale <= 0:
            raise ValueError("a_max and input_scale must be positive")


def controller_frame(base, fallback):
    """(e1, e2): e1 = base / |base| (the controller's action; ``fallback``'s direction where
    base is 0), e2 = e1 rotated by +90 degrees. (..., 2) each."""
    nb, nf = safe_norm(base), safe_norm(fallback)
    e1 = jnp.where(
        (nb > 1e-6)[..., None],
        base / jnp.maximum(nb, 1e-6)[..., None],
        jnp.where(
            (nf > 1e-6)[..., None],
            fallback / jnp.maximum(nf, 1e-6)[..., None],
            jnp.asarray([1.0, 0.0]),
        ),
    )
    return e1, jnp.stack([-e1[..., 1], e1[..., 0]], axis=-1)


def _rotate(v, e1, e2):
    """World vectors (..., 2) -> their (e1, e2) components."""
    return jnp.stack([jnp.sum(v * e1, -1), jnp.sum(v * e2, -1)], axis=-1)


def _to_frame(own, e1, e2):
    """s^i with its position, velocity and boundary direction in the (e1, e2) frame."""
    parts = [_rotate(own[..., k : k + 2], e1, e2) for k in (0, 2, 4)]
    return jnp.concatenate([*parts, own[..., 6:]], axis=-1)


def _lstm(w_x, w_h, b, xs, mask):
    """The LSTM of :class:`MaskedLSTM` on its parameters: (..., L, D), (..., L) -> (..., H)."""
    h_dim = w_h.shape[0]
    lead = xs.shape[:-2]
    # One matmul per gate: on XLA:CPU, slicing the gates out of one (..., 4H) product makes
    # the cell about 2x slower. The parameters keep one matrix (the policy-file format).
    w_xg, w_hg, b_g = (jnp.split(w, 4, axis=-1) for w in (w_x, w_h, b))
    xs_t = jnp.moveaxis(xs, -2, 0)  # (L, ..., D): time-major
    gx = tuple(xs_t @ w + bb for w, bb in zip(w_xg, b_g, strict=True))
    m = jnp.moveaxis(mask, -1, 0)[..., None]  # (L, ..., 1)
    zeros = jnp.zeros(lead + (h_dim,), xs.dtype)

    def cell(carry, inp):
        c, h = carry
        g, mk = inp
        i, f, gg, o = (gk + h @ w for gk, w in zip(g, w_hg, strict=True))
        c_new = nn.sigmoid(f + 1.0) * c + nn.sigmoid(i) * jnp.tanh(gg)
        h_new = nn.sigmoid(o) * jnp.tanh(c_new)
        return (jnp.where(mk, c_new, c), jnp.where(mk, h_new, h)), None

    (_, h), _ = jax.lax.scan(cell, (zeros, zeros), (gx, m))
    return h


@jax.custom_batching.custom_vmap
def _lstm_flat(w_x, w_h, b, xs, mask):
    """:func:`_lstm` whose vmap over the inputs is the same LSTM on one batch axis: XLA:CPU
    runs it about 1.8x faster on (N, L, D) than on (B, A, L, D), with the same results. No
    reverse-mode autodiff (custom_vmap): for rollouts, not for losses."""
    return _lstm(w_x, w_h, b, xs, mask)


@_lstm_flat.def_vmap
def _lstm_flat_vmap(axis_size, in_batched, w_x, w_h, b, xs, mask):
    if any(in_batched[:3]):  # batched parameters: the plain vmap
        axes = tuple(0 if bb else None for bb in in_batched)
        return jax.vmap(_lstm, in_axes=axes)(w_x, w_h, b, xs, mask), True
    if not in_batched[3]:
        xs = jnp.broadcast_to(xs, (axis_size, *xs.shape))
    if not in_batched[4]:
        mask = jnp.broadcast_to(mask, (axis_size, *mask.shape))
    flat = _lstm_flat(w_x, w_h, b, xs.reshape(-1, *xs.shape[-2:]), mask.reshape(-1, mask.shape[-1]))
    return flat.reshape(xs.shape[:-2] + flat.shape[-1:]), True


class MaskedLSTM(nn.Module):
    """One-layer LSTM over (..., L, D) with a (..., L) mask; returns the final hidden state.
    ``flat_vmap``: under ``jax.vmap`` the batch is flattened into one axis (:func:`_lstm_flat`;
    the same results, faster, no reverse-mode autodiff)."""

    hidden: int
    flat_vmap: bool = False

    @nn.compact
    def __call__(self, xs, mask):
        h_dim = self.hidden
        d = xs.shape[-1]
        w_x = self.param("w_x", nn.initializers.lecun_normal(), (d, 4 * h_dim))
        w_h = self.param("w_h", nn.initializers.orthogonal(), (h_dim, 4 * h_dim))
        b = self.param("b", nn.initializers.zeros, (4 * h_dim,))
        return (_lstm_flat if self.flat_vmap else _lstm)(w_x, w_h, b, xs, mask)


class Actor(nn.Module):
    cfg: NetworkConfig
    flat_vmap: bool = False  # MaskedLSTM.flat_vmap: for rollouts (no reverse-mode autodiff)

    @nn.compact
    def __call__(self, own, others, others_mask, l_d=None, base=None, log_gains=None):
        """own (..., 8 [+ obs_rays]), others (..., L, 2), others_mask (..., L) -> (mean, log_std).

        ``base`` (..., 2) is the controller's action, used when ``cfg.residual``; with
        ``cfg.learn_gains`` it is (..., 3, 2), the three terms of eqn:fi (:func:`base_action`),
        weighed by exp(gain_rate * theta), or by exp(``log_gains``) (..., 3) where given (the
        gains an episode drew, ``ppo.gain_noise``).
        """
        c = self.cfg
        s = c.input_scale
        if c.learn_gains:
            theta = self.param("gains", nn.initializers.zeros, (3,))
            if log_gains is None:
                log_gains = c.gain_rate * theta
            base = clip_norm(jnp.sum(jnp.exp(log_gains)[..., None] * base, axis=-2), c.a_max)
        framed = c.residual and c.residual_frame == "controller"
        if framed:
            e1, e2 = controller_frame(base, own[..., 4:6])
            own, others = (
                _to_frame(own, e1, e2),
                _rotate(others, e1[..., None, :], e2[..., None, :]),
            )
        own_in = own * s
        h = MaskedLSTM(c.lstm_hidden, self.flat_vmap)(others * s, others_mask)
        z = nn.Dense(c.lstm_embed)(h)
        feats = [z, own_in]
        if c.use_ld:
            feats.append(jnp.broadcast_to(l_d * s, own.shape[:-1])[..., None])
        x = jnp.concatenate(feats, axis=-1)
        layers = [nn.Dense(width) for width in c.actor_hidden]
        out = nn.Dense(2, kernel_init=nn.initializers.orthogonal(0.01))

        def pre(x):  # the MLP up to the tanh
            for k, layer in enumerate(layers):
                x = layer(x)
                x = nn.relu(x) if k == 0 else nn.hard_swish(x)
            return out(x)

        u = pre(x)
        if c.plan_anchor:  # minus the same MLP at rest on the target: there the action is 0
            z_own = own_in.at[..., 2:4].set(0.0).at[..., -PLAN_FEATURES:].set(0.0)
            u = u - pre(jnp.concatenate([feats[0], z_own, *feats[2:]], axis=-1))
        head = jnp.tanh(u)
        if c.residual:
            corr = c.residual_scale * head
            if framed:
                corr = corr[..., 0:1] * e1 + corr[..., 1:2] * e2
            if c.residual_gate > 0:
                # safe_norm: finite gradients w.r.t. the inputs at rest (differentiable rollouts)
                speed = safe_norm(own[..., 2:4])
                if c.residual_gate_on_action:
                    speed = speed + safe_norm(base)
                corr = corr * jnp.tanh(speed / c.residual_gate)[..., None]
            mean = base + corr
        else:
            mean = c.a_max * head
        log_std = self.param("log_std", nn.initializers.constant(c.init_log_std), (2,))
        log_std = jnp.clip(log_std, c.min_log_std, c.max_log_std)
        return mean, jnp.broadcast_to(log_std, mean.shape)


class Critic(nn.Module):
    cfg: NetworkConfig

    @nn.compact
    def __call__(self, own, agent_mask, l_d=None, tfrac=None):
        """own (..., A, 8 [+ obs_rays]), agent_mask (..., A) -> per-agent values V_phi(z^i) (..., A).

        ``l_d`` (...) is used when ``cfg.use_ld``; ``tfrac`` (...) = t / T when ``cfg.critic_time``.
        """
        c = self.cfg
        x = own * c.input_scale
        extra = []
        if c.use_ld:
            extra.append(jnp.asarray(l_d) * c.input_scale)
        if c.critic_time:
            extra.append(jnp.asarray(tfrac))
        for e in extra:
            e = jnp.broadcast_to(e[..., None, None], own.shape[:-1] + (1,))
            x = jnp.concatenate([x, e], axis=-1)
        x = nn.relu(nn.Dense(c.critic_model)(x))
        q = nn.Dense(c.critic_key)(x)
        k = nn.Dense(c.critic_key)(x)
        v = nn.Dense(c.critic_key)(x)
        logits = jnp.einsum("...id,...jd->...ij", q, k) / np.sqrt(c.critic_key)
        logits = jnp.where(agent_mask[..., None, :], logits, -1e9)
        att = jnp.einsum("...ij,...jd->...id", jax.nn.softmax(logits, axis=-1), v)
        x = nn.LayerNorm()(x + nn.Dense(c.critic_model)(att))
        ff = nn.Dense(c.critic_model)(nn.relu(nn.Dense(c.critic_ff)(x)))
        x = nn.LayerNorm()(x + ff)
        val = nn.Dense(1)(nn.relu(nn.Dense(c.critic_head)(x)))[..., 0]
        return jnp.where(agent_mask, val, 0.0)


def project_log_std(actor_params, cfg: NetworkConfig):
    """Clip the actor's stored ``log_std`` parameter into [min_log_std, max_log_std] (after
    each optimiser step). The forward pass clips it too, where its gradient is zero: without
    this projection a parameter pushed past a bound (e.g. by the entropy bonus) could never
    come back, as the surrogate's gradient no longer reaches it."""
    p = actor_params["params"]
    clipped = jnp.clip(p["log_std"], cfg.min_log_std, cfg.max_log_std)
    return {**actor_params, "params": {**p, "log_std": clipped}}


def gaussian_log_prob(mean, log_std, x):
    """Log-density of a diagonal Gaussian, summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * np.log(2 * np.pi), axis=-1)


def gaussian_entropy(log_std):
    return jnp.sum(log_std + 0.5 * np.log(2 * np.pi * np.e), axis=-1)


def init_networks(cfg: NetworkConfig, key, max_agents: int, own_features: int = OWN_FEATURES):
    """Initial (actor_params, critic_params) for agents padded to max_agents; ``own_features``
    is the observation's own width (:func:`jaxcover.env.own_width`; the actor's is
    PLAN_FEATURES wider with ``obs_plan``)."""
    actor, critic = Actor(cfg), Critic(cfg)
    k1, k2 = jax.random.split(key)
    own = jnp.zeros((1, max_agents, own_features))
    own_actor = jnp.zeros((1, max_agents, own_features + PLAN_FEATURES * cfg.obs_plan))
    others = jnp.zeros((1, max_agents, max_agents - 1, 2))
    omask = jnp.ones((1, max_agents, max_agents - 1), bool)
    amask = jnp.ones((1, max_agents), bool)
    ld = jnp.ones((1,))
    base = jnp.zeros((1, max_agents) + ((3, 2) if cfg.learn_gains else (2,)))
    pa = actor.init(k1, own_actor, others, omask, ld[:, None], base)
    pc = critic.init(k2, own, amask, ld, jnp.zeros((1,)))
    return pa, pc


def base_action(cfg: NetworkConfig, ctrl_cfg, obs, params):
    """The residual actor's base: the controller's action (None for non-residual actors);
    with ``learn_gains`` the terms of eqn:fi that the actor weighs, (A, 3, 2): -a_h grad U_h,
    -a_I sum_j grad U_I and -c v (zero for padded agents)."""
    if not cfg.residual:
        return None
    ctrl = ctrl_cfg or ControllerConfig()
    if not cfg.learn_gains:
        return controller_action(obs, params, ctrl)
    f_h, f_i = potential_terms(obs, params.l_d, ctrl.a_h, ctrl.a_i)
    terms = jnp.stack([f_h, f_i, -ctrl.c * obs.own[:, 2:4]], axis=1)
    return jnp.where(obs.agent_mask[:, None, None], terms, 0.0)


def make_actor_policy(
    cfg: NetworkConfig, actor_params, deterministic: bool = True, ctrl_cfg=None, flat_vmap=False
):
    """A trained actor as ``policy(key, obs, env_params) -> action`` (eval/rollouts).
    ``flat_vmap``: vmapped over episodes, the LSTM runs on one batch axis (the same actions,
    faster; no reverse-mode autodiff through the policy, :class:`MaskedLSTM`).

    ``own_extra`` (A, k) is appended to the actor's s^i (``obs_plan``:
    :func:`jaxcover.layout.plan_features`; the base and the controller read the observation as
    it is). An ``obs_plan`` actor needs it: run it as :func:`jaxcover.layout.plan_observing`,
    which plans each episode."""
    actor = Actor(cfg, flat_vmap)

    def policy(key, obs, params, own_extra=None):
        if cfg.obs_plan and own_extra is None:
            raise ValueError(
                "network.obs_plan: the actor reads its layout target; run it as "
                "jaxcover.layout.plan_observing(policy), which plans each episode"
            )
        base = base_action(cfg, ctrl_cfg, obs, params)
        own = obs.own if own_extra is None else jnp.concatenate([obs.own, own_extra], -1)
        mean, log_std = actor.apply(
            actor_params, own, obs.others, obs.others_mask, params.l_d, base
        )
        if deterministic:
            a = mean
        else:
            a = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        return jnp.where(obs.agent_mask[:, None], a, 0.0)

    return policy
