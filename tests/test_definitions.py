"""Exact definitions that the structural tests (shapes, padding invariance, falling losses) do
not pin down: BC's loss over real agents, DAgger's rollouts by the learner, Phi at t = 0 and
the Phi figure's time axis (the residual gate's form and the critic's input scale are in
test_networks.py). Each test fails on a mutant that the rest of the suite lets through, or (Phi
at t = 0) catches only through the README snippet's test."""

import jax
import numpy as np
import optax
import pytest
from test_networks import CFG, _perturb

from jaxcover import bc, domains, losses, rollout, tasks
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig, make_params
from jaxcover.networks import Actor, init_networks


def _bc_setup():
    env = CoverageEnv(EnvConfig(max_agents=4, max_steps=10))
    ctrl = ControllerConfig()
    task = tasks.params_from_specs(env.config, ["square:3"], repeat=2)  # one padded agent
    data = bc.generate_expert_data(env, ctrl, jax.random.PRNGKey(0), task, 0.99, 0.01)
    return env, ctrl, data


@pytest.mark.slow
def test_bc_actor_loss_is_the_mean_over_real_agents():
    """With learning rate 0 the first BC loss is bc_loss on the first minibatch over real agents."""
    env, ctrl, data = _bc_setup()
    pa, pc = init_networks(CFG, jax.random.PRNGKey(0), 4)
    pa = _perturb(pa, 1)  # so that no mean is trivially zero
    run = bc.make_bc_run(env, ctrl, CFG, optax.sgd(0.0), optax.sgd(0.0), 16)
    key = jax.random.PRNGKey(3)
    _, _, loss_a, _ = run(pa, pc, data, key, 1)
    obs, label, _, _, l_d, _ = bc.sample_batch(env, ctrl, data, jax.random.split(key, 1)[0], 16)
    assert not np.asarray(obs.agent_mask).all()
    mean, _ = Actor(CFG).apply(pa, obs.own, obs.others, obs.others_mask, l_d[:, None])
    want = losses.bc_loss(mean, label, obs.agent_mask)  # masked_mean over real agents
    np.testing.assert_allclose(loss_a[0], want, rtol=1e-5)


@pytest.mark.slow  # ~20 s: a DAgger round of BC fits
def test_dagger_rollouts_are_the_learners():
    """An actor that is never trained (lr 0, init head ~0) cannot cover the square: DAgger's
    learner rollouts must report success 0 although the controller (the expert) succeeds."""
    from types import SimpleNamespace

    env = CoverageEnv(EnvConfig(max_agents=4))
    ctrl = ControllerConfig()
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
    pa, pc = init_networks(CFG, jax.random.PRNGKey(0), 4)
    out = jax.jit(lambda k: bc.pretrain(env, ctrl, CFG, cfg, task, k, pa, pc, 0.99, 0.01))(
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
    pol = make_controller_policy(ControllerConfig())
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
