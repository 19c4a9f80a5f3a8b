"""Actor and critic networks (Flax linen), Sec. IV-C and IV-D of the paper.

Actor (shared by all agents, parameter sharing): an LSTM reads the other agents' relative
positions o~^i, sorted by descending norm (nearest last); padded entries leave the carry
untouched (beyond the paper, ``actor_encoder: set`` or ``attention`` replaces it with a
permutation-invariant encoder, ``lstm+set`` / ``lstm+attention`` uses both, and ``lstm_nearest``
limits the LSTM to the nearest others). Its final hidden state h^i is embedded, concatenated
with the internal state s^i and passed through an MLP to the mean of a Gaussian policy; the
log-std is a learned vector.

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

from jaxcover.env import OWN_FEATURES
from jaxcover.geometry import safe_norm

ENCODERS = ("lstm", "set", "attention", "lstm+set", "lstm+attention")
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
    # How the actor reads the other agents. "lstm" (the paper): an LSTM over o~^i sorted by
    # descending norm. "set" (beyond the paper): a permutation-invariant encoder (DeepSets): a
    # shared two-layer MLP of width lstm_hidden on each relative position and its norm, then the
    # masked mean and the masked max over the others. Neither pool depends on how many others
    # there are, only on where they are, which is what should carry to an unseen agent count.
    # "attention": the same per-entry MLP, pooled by multi-head attention with a query from the
    # agent's own state s^i (4 heads), plus the masked max: it can single out a few neighbours.
    # "lstm+set" / "lstm+attention": both, their outputs concatenated.
    actor_encoder: str = "lstm"
    # Beyond the paper: with k > 0 the LSTM reads only the k nearest others (the last k of the
    # sorted sequence), so from n = k + 1 agents up its input has the same length at every n.
    lstm_nearest: int = 0
    # Beyond the paper: the other agents' relative positions, the boundary distance |d| and the
    # range readings enter the actor in units of l_d instead of input_scale metres, so that the
    # subcover's length scale (spacing l_d, l_d / 2 from the boundary) reads the same at every n.
    ld_units: bool = False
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
    # Beyond the paper: with k > 0 the gate also opens where the agent's own potential Phi^i
    # (computable from its observation) is high, tanh((|a_ctrl| + |v| + k Phi^i) / g): at a
    # local minimum of Phi the controller rests with Phi^i > 0, and the correction may push on.
    residual_gate_phi: float = 0.0
    # Beyond the paper: with false, only the agent's own speed opens the gate, tanh(|v| / g)
    # (plus k Phi^i when residual_gate_phi > 0): at every rest point of the closed loop the
    # correction is zero, so the policy can only settle where the controller does (a critical
    # point of Phi), never in a configuration that a learned correction holds against the
    # controller's force (session 8: the zero-shot n = 7 failures of the planner-cloned actor).
    residual_gate_on_action: bool = True
    # Beyond the paper: a settling base. With r < 1 the potential force f of the residual's base
    # controller (eqn:fi without damping) is scaled by s = clip(k c |v| / |f|, r, 1): it may
    # exceed the damping force c |v| at most k-fold (k = residual_settle_ratio), never dropping
    # below r times itself. Where the controller descends or creeps, f and c v are comparable and
    # s = 1; where an agent nearly at rest meets a strong force (a start from rest, or a minimum
    # on a kink of U_h, the domain's medial axis where the nearest edge switches) the force is cut.
    # At such a minimum the discrete-time controller with the calibrated gains chatters across
    # the kink and Phi rises above the minimum; the cut force holds it (bench/hold_minimum.py,
    # train_random107/5). A positive factor on -grad Phi keeps the controller's rest points.
    residual_settle: float = 1.0
    residual_settle_ratio: float = 4.0
    # Beyond the paper: the actor also reads its offset to its own target in a per-episode Lloyd
    # layout (jaxcover.layout.plan_features: PLAN_FEATURES more columns at the end of s^i, in
    # input_scale metres, or l_d with ld_units), planned once from the start line with the
    # default jaxcover.layout.LayoutConfig. The layout exists at every n and on every polygon,
    # so the input carries to an unseen agent count; the critic does not read it.
    obs_plan: bool = False
    # With obs_plan and a non-residual actor: the MLP's output at the same observation with the
    # agent at rest on its target (velocity and target offset 0) is subtracted before the tanh,
    # so an agent at rest on its target gets exactly zero action, as from the tracking law it
    # imitates, instead of settling where a learned bias balances the offset's pull.
    plan_anchor: bool = False

    def __post_init__(self):
        if self.actor_encoder not in ENCODERS:
            raise ValueError(f"actor_encoder must be one of {ENCODERS}, got {self.actor_encoder!r}")
        if self.lstm_nearest < 0:
            raise ValueError(f"lstm_nearest must be >= 0 (0: all others), got {self.lstm_nearest}")
        if self.lstm_nearest and "lstm" not in self.actor_encoder.split("+"):
            raise ValueError(
                f"lstm_nearest limits the LSTM, but actor_encoder {self.actor_encoder!r} has none"
            )
        if self.plan_anchor and (not self.obs_plan or self.residual):
            raise ValueError(
                "plan_anchor needs obs_plan and a non-residual actor (residual: false)"
            )
        if self.residual_gate < 0:
            raise ValueError(f"residual_gate must be >= 0, got {self.residual_gate}")
        if self.residual_gate_phi < 0:
            raise ValueError(f"residual_gate_phi must be >= 0, got {self.residual_gate_phi}")
        if not 0 < self.residual_settle <= 1:
            raise ValueError(
                f"residual_settle must be in (0, 1] (1: off), got {self.residual_settle}"
            )
        if self.residual_settle_ratio <= 0:
            raise ValueError(
                f"residual_settle_ratio must be positive, got {self.residual_settle_ratio}"
            )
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


class MaskedLSTM(nn.Module):
    """One-layer LSTM over (..., L, D) with a (..., L) mask; returns the final hidden state."""

    hidden: int

    @nn.compact
    def __call__(self, xs, mask):
        h_dim = self.hidden
        d = xs.shape[-1]
        w_x = self.param("w_x", nn.initializers.lecun_normal(), (d, 4 * h_dim))
        w_h = self.param("w_h", nn.initializers.orthogonal(), (h_dim, 4 * h_dim))
        b = self.param("b", nn.initializers.zeros, (4 * h_dim,))
        lead = xs.shape[:-2]
        gx = jnp.einsum("...ld,dg->l...g", xs, w_x) + b  # (L, ..., 4H): time-major
        m = jnp.moveaxis(mask, -1, 0)[..., None]  # (L, ..., 1)
        zeros = jnp.zeros(lead + (h_dim,), xs.dtype)

        def cell(carry, inp):
            c, h = carry
            g, mk = inp
            g = g + h @ w_h
            i, f, gg, o = jnp.split(g, 4, axis=-1)
            c_new = nn.sigmoid(f + 1.0) * c + nn.sigmoid(i) * jnp.tanh(gg)
            h_new = nn.sigmoid(o) * jnp.tanh(c_new)
            return (jnp.where(mk, c_new, c), jnp.where(mk, h_new, h)), None

        (_, h), _ = jax.lax.scan(cell, (zeros, zeros), (gx, m))
        return h


class SetEncoder(nn.Module):
    """Permutation-invariant encoder of (..., L, D) with a (..., L) mask (DeepSets): a shared MLP
    on each entry, then the masked max over the entries concatenated with either their masked
    mean or, given a ``query`` (..., Q), a multi-head attention pool whose query is a linear map
    of it. With no valid entry every pool is zero."""

    hidden: int
    heads: int = 4

    @nn.compact
    def __call__(self, xs, mask, query=None):
        from jaxcover.losses import masked_mean  # losses imports this module

        x = jnp.concatenate([xs, safe_norm(xs)[..., None]], axis=-1)
        e = nn.relu(nn.Dense(self.hidden)(x))
        e = nn.relu(nn.Dense(self.hidden)(e))
        m = mask[..., None]
        mx = jnp.max(jnp.where(m, e, 0.0), axis=-2)  # e >= 0 (relu), so 0 is a neutral floor
        if query is None:
            return jnp.concatenate([masked_mean(e, m, axis=-2), mx], -1)
        h, dh = self.heads, max(self.hidden // self.heads, 1)
        q = nn.Dense(h * dh)(query).reshape(query.shape[:-1] + (h, dh))
        k = nn.Dense(h * dh)(e).reshape(e.shape[:-1] + (h, dh))
        v = nn.Dense(h * dh)(e).reshape(e.shape[:-1] + (h, dh))
        logits = jnp.einsum("...hd,...lhd->...lh", q, k) / np.sqrt(dh)
        logits = jnp.where(m, logits, -1e9)
        w = jnp.where(m, jax.nn.softmax(logits, axis=-2), 0.0)  # (..., L, H)
        att = jnp.einsum("...lh,...lhd->...hd", w, v).reshape(query.shape[:-1] + (h * dh,))
        return jnp.concatenate([att, mx], -1)


def own_potential(own, others, others_mask, l_d):
    """Phi^i (eqn:energy-i) from agent i's observation alone: its signed boundary distance and
    the relative positions of the others. Shapes (..., 8), (..., L, 2), (..., L) -> (...)."""
    from jaxcover.env import u_h, u_i

    l_d = jnp.broadcast_to(jnp.asarray(l_d), own.shape[:-1])
    signed = own[..., 7] * own[..., 6]
    r = safe_norm(others)
    pair = jnp.where(others_mask, u_i(r, l_d[..., None]), 0.0)
    return 2.0 * u_h(signed, l_d) + jnp.sum(pair, axis=-1)


class Actor(nn.Module):
    cfg: NetworkConfig

    @nn.compact
    def __call__(self, own, others, others_mask, l_d=None, base=None):
        """own (..., 8 [+ obs_rays]), others (..., L, 2), others_mask (..., L) -> (mean, log_std).

        ``base`` (..., 2) is the controller's action, used when ``cfg.residual``.
        """
        c = self.cfg
        s = c.input_scale
        if c.ld_units:  # lengths in units of l_d; p, v, the unit vector and the indicator as before
            if l_d is None:
                raise ValueError("network.ld_units needs l_d: pass the task's l_d to the actor")
            # own layout (jaxcover.env.own_features): p 0:2, v 2:4, unit d 4:6, |d| 6, I 7, rays 8:
            ld = jnp.broadcast_to(jnp.asarray(l_d), own.shape[:-1])[..., None]
            others_in = others / ld[..., None]
            own_in = jnp.concatenate(
                [own[..., :6] * s, own[..., 6:7] / ld, own[..., 7:8] * s, own[..., 8:] / ld], -1
            )
        else:
            others_in, own_in = others * s, own * s
        parts, hs = c.actor_encoder.split("+"), []
        if "lstm" in parts:
            k = c.lstm_nearest or others.shape[-2]  # padding first, nearest last: keep the tail
            hs.append(MaskedLSTM(c.lstm_hidden)(others_in[..., -k:, :], others_mask[..., -k:]))
        if "set" in parts:
            hs.append(SetEncoder(c.lstm_hidden)(others_in, others_mask))
        if "attention" in parts:
            hs.append(SetEncoder(c.lstm_hidden)(others_in, others_mask, query=own_in))
        z = nn.Dense(c.lstm_embed)(jnp.concatenate(hs, -1))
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
            if c.residual_gate > 0:
                # safe_norm: finite gradients w.r.t. the inputs at rest (differentiable rollouts)
                speed = safe_norm(own[..., 2:4])
                if c.residual_gate_on_action:
                    speed = speed + safe_norm(base)
                if c.residual_gate_phi > 0:
                    speed = speed + c.residual_gate_phi * own_potential(
                        own, others, others_mask, l_d
                    )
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
    base = jnp.zeros((1, max_agents, 2))
    pa = actor.init(k1, own_actor, others, omask, ld[:, None], base)
    pc = critic.init(k2, own, amask, ld, jnp.zeros((1,)))
    return pa, pc


def settle_scale(cfg: NetworkConfig, ctrl_cfg, obs, params, force=None):
    """The settling base's factor s = clip(k c |v| / |f|, r, 1) on the controller's potential
    force f (``force``, computed when not given), per agent (A,); None when
    ``residual_settle`` is 1 (off)."""
    if cfg.residual_settle >= 1.0:
        return None
    from jaxcover.controller import potential_force

    if force is None:
        force = potential_force(obs, params.l_d, ctrl_cfg.a_h, ctrl_cfg.a_i, ctrl_cfg.obs_direction)
    damp = cfg.residual_settle_ratio * ctrl_cfg.c * safe_norm(obs.own[:, 2:4])
    return jnp.clip(damp / jnp.maximum(safe_norm(force), 1e-9), cfg.residual_settle, 1.0)


def base_action(cfg: NetworkConfig, ctrl_cfg, obs, params):
    """The residual actor's base: the controller's action, its potential force scaled by
    :func:`settle_scale` when ``cfg.residual_settle`` < 1 (None for non-residual actors)."""
    if not cfg.residual:
        return None
    from jaxcover.controller import ControllerConfig, controller_action, potential_force

    ctrl = ctrl_cfg or ControllerConfig()
    if cfg.residual_settle >= 1.0:  # off: the controller itself
        return controller_action(obs, params, ctrl)
    f = potential_force(obs, params.l_d, ctrl.a_h, ctrl.a_i, ctrl.obs_direction)  # once
    s = settle_scale(cfg, ctrl, obs, params, force=f)
    return controller_action(obs, params, ctrl, force=s[:, None] * f)


def make_base_policy(cfg: NetworkConfig, ctrl_cfg):
    """A residual actor's base alone (no learned correction) as ``policy(key, obs, params)``:
    the controller, on the settling base when ``cfg.residual_settle`` < 1."""

    def policy(key, obs, params):
        return jnp.where(obs.agent_mask[:, None], base_action(cfg, ctrl_cfg, obs, params), 0.0)

    return policy


def make_actor_policy(cfg: NetworkConfig, actor_params, deterministic: bool = True, ctrl_cfg=None):
    """A trained actor as ``policy(key, obs, env_params) -> action`` (eval/rollouts).

    ``base_fn(base) -> base`` (optional) replaces a residual actor's base action, e.g. by a
    planner's (:class:`jaxcover.layout.PlannedPolicy`). ``own_extra`` (A, k) is appended to the
    actor's s^i (``obs_plan``: :func:`jaxcover.layout.plan_features`; the base and the
    controller read the observation as it is). An ``obs_plan`` actor needs it: run it as
    :func:`jaxcover.layout.plan_observing`, which plans each episode."""
    actor = Actor(cfg)

    def policy(key, obs, params, base_fn=None, own_extra=None):
        if cfg.obs_plan and own_extra is None:
            raise ValueError(
                "network.obs_plan: the actor reads its layout target; run it as "
                "jaxcover.layout.plan_observing(policy), which plans each episode"
            )
        base = base_action(cfg, ctrl_cfg, obs, params)
        if base_fn is not None:
            if base is None:
                raise ValueError("base_fn needs a residual actor (network.residual)")
            base = base_fn(base)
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
