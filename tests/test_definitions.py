"""Exact definitions that the structural tests (shapes, padding invariance, falling losses) do
not pin down: the residual gate's form, the critic's input scale, BC's loss over real agents,
DAgger's rollouts by the learner, Phi at t = 0 and the Phi figure's time axis. Each test fails
on a mutant that the rest of the suite let through, or (Phi at t = 0) caught only through the
README snippet's test (session 34's third mutation round)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxcover import bc, domains, losses, rollout, tasks
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig, make_params
from jaxcover.networks import Actor, Critic, NetworkConfig, init_networks

SMALL = NetworkConfig(lstm_hidden=8, lstm_embed=8, actor_hidden=(16, 16), critic_model=8,
                      critic_key=8, critic_ff=16, critic_head=16)  # fmt: skip


def _perturbed(cfg, max_agents, seed=0):
    pa, pc = init_networks(cfg, jax.random.PRNGKey(seed), max_agents)

    def pert(p, s):
        leaves, tree = jax.tree.flatten(p)
        ks = jax.random.split(jax.random.PRNGKey(s), len(leaves))
        return jax.tree.unflatten(
            tree, [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, ks, strict=True)]
        )

    return pert(pa, 1), pert(pc, 2)


def _obs(max_agents=6, n=4, seed=0):
    env = CoverageEnv(EnvConfig(max_agents=max_agents))
    params = make_params(env.config, domains.square().polygon(), n)
    pos = jax.random.uniform(jax.random.PRNGKey(seed), (max_agents, 2), minval=-6.0, maxval=6.0)
    vel = jax.random.normal(jax.random.PRNGKey(seed + 1), (max_agents, 2))
    state, _ = env.reset_to(pos, params, vel=vel)
    return env, env.observe(state, params), params


def test_residual_gate_is_tanh_of_speed_over_g():
    """corr(g) = corr(ungated) * tanh(|v| / g), per agent (speed-only gate)."""
    _, obs, params = _obs()
    cfg = dataclasses.replace(
        SMALL, residual=True, residual_scale=2.0, residual_gate_on_action=False
    )
    pa, _ = _perturbed(cfg, 6)
    base = jnp.zeros((6, 2))

    def mean(g):
        c = dataclasses.replace(cfg, residual_gate=g)
        return np.asarray(
            Actor(c).apply(pa, obs.own, obs.others, obs.others_mask, params.l_d, base)[0]
        )

    g = 3.0
    speed = np.linalg.norm(np.asarray(obs.own)[:, 2:4], axis=-1)
    np.testing.assert_allclose(
        mean(g)[:4], mean(0.0)[:4] * np.tanh(speed / g)[:4, None], rtol=1e-5, atol=1e-7
    )


def test_critic_input_scale_is_a_rescaling_of_the_input():
    """input_scale s on `own` == input_scale 1 on `s * own` (same weights)."""
    _, obs, params = _obs()
    _, pc = _perturbed(SMALL, 6)
    v_s = Critic(dataclasses.replace(SMALL, input_scale=0.2)).apply(pc, obs.own, obs.agent_mask)
    v_1 = Critic(dataclasses.replace(SMALL, input_scale=1.0)).apply(
        pc, 0.2 * obs.own, obs.agent_mask
    )
    np.testing.assert_allclose(v_s, v_1, rtol=1e-5, atol=1e-6)
    v_raw = Critic(dataclasses.replace(SMALL, input_scale=1.0)).apply(pc, obs.own, obs.agent_mask)
    assert not np.allclose(v_s, v_raw)


def _bc_setup():
    env = CoverageEnv(EnvConfig(max_agents=4, max_steps=10))
    ctrl = ControllerConfig(obs_direction=env.config.obs_direction)
    task = tasks.params_from_specs(env.config, ["square:3"], repeat=2)  # one padded agent
    data = bc.generate_expert_data(env, ctrl, jax.random.PRNGKey(0), task, 0.99, 0.01)
    return env, ctrl, data


def test_bc_actor_loss_is_the_mean_over_real_agents():
    """With learning rate 0 the first BC loss is bc_loss on the first minibatch over real agents."""
    env, ctrl, data = _bc_setup()
    pa, pc = _perturbed(SMALL, 4)
    run = bc.make_bc_run(env, ctrl, SMALL, optax.sgd(0.0), optax.sgd(0.0), 16)
    key = jax.random.PRNGKey(3)
    _, _, loss_a, _ = run(pa, pc, data, key, 1)
    obs, label, _, _, l_d, _ = bc.sample_batch(env, ctrl, data, jax.random.split(key, 1)[0], 16)
    assert not np.asarray(obs.agent_mask).all()
    mean, _ = Actor(SMALL).apply(pa, obs.own, obs.others, obs.others_mask, l_d[:, None])
    want = losses.bc_loss(mean, label, obs.agent_mask)  # masked_mean over real agents
    np.testing.assert_allclose(loss_a[0], want, rtol=1e-5)


def test_dagger_rollouts_are_the_learners():
    """An actor that is never trained (lr 0, init head ~0) cannot cover the square: DAgger's
    learner rollouts must report success 0 although the controller (the expert) succeeds."""
    from types import SimpleNamespace

    env = CoverageEnv(EnvConfig(max_agents=4))
    ctrl = ControllerConfig(obs_direction=env.config.obs_direction)
    task = tasks.params_from_specs(env.config, ["square:4"], repeat=2)
    cfg = SimpleNamespace(
        actor_lr=0.0,
        critic_lr=0.0,
        batch_size=8,
        critic=False,
        steps=1,
        dagger_rounds=1,
        dagger_trajectories=2,
        dagger_steps=1,
    )
    pa, pc = init_networks(SMALL, jax.random.PRNGKey(0), 4)
    out = jax.jit(lambda k: bc.pretrain(env, ctrl, SMALL, cfg, task, k, pa, pc, 0.99, 0.01))(
        jax.random.PRNGKey(1)
    )
    expert = bc.generate_expert_data(env, ctrl, jax.random.PRNGKey(2), task, 0.99, 0.01)
    from jaxcover import metrics

    s, _ = metrics.success_and_time(expert.phi, env.config.dt)
    assert np.asarray(s).all()  # the expert covers the square
    np.testing.assert_array_equal(np.asarray(out[4]["success_rate"]), 0.0)


def test_rollout_phi_starts_at_the_start_state():
    env = CoverageEnv(EnvConfig(max_agents=4, max_steps=5))
    params = make_params(env.config, domains.square().polygon(), 4)
    pol = make_controller_policy(ControllerConfig(obs_direction=env.config.obs_direction))
    key = jax.random.PRNGKey(0)
    tr = rollout.rollout(env, pol, key, params)
    start = rollout.start_state(env, key, params)
    assert float(tr.phi[0]) == float(env.potential(start, params))
    assert float(tr.phi[1]) != float(tr.phi[0])


def test_fig_phi_curve_starts_at_t0(tmp_path, monkeypatch):
    import matplotlib.figure

    from jaxcover import plots

    seen = []
    orig = matplotlib.figure.Figure.savefig

    def spy(self, *a, **k):
        seen.append([ln.get_xdata().copy() for ax in self.axes for ln in ax.lines])
        return orig(self, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    phi = np.linspace(5.0, 0.01, 301)  # 30 s at dt = 0.1
    plots.fig_phi(tmp_path / "phi.png", {"controller": phi}, dt=0.1)
    curve = seen[0][0]  # the whole-duration curve
    np.testing.assert_allclose(curve, np.arange(301) * 0.1)
