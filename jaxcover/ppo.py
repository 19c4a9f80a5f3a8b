"""MAPPO training loop (Algorithm 1), PureJaxRL style: ``make_train(config) -> Trainer``.

``trainer.train(key)`` runs BC pre-training and all PPO iterations inside one jit-able function,
so ``jax.vmap(trainer.train)(keys)`` trains several seeds at once. The CLI drives the same pieces
in chunks (``trainer.init`` then ``trainer.run(state, k)``) so that it can checkpoint between
chunks; chunked and uninterrupted runs give the same parameters.

Data parallelism: ``make_train(config, mesh=parallel.make_mesh())`` builds the same functions with
sharding constraints (:mod:`jaxcover.parallel`): the ``E * K`` environments and the minibatches are
split over the mesh's devices, parameters and optimiser states are replicated, and XLA inserts the
gradient all-reduce. Under ``jit`` the result equals the single-device one to float tolerance.

One iteration: reset ``E * K`` environments (E tasks, K episodes each), roll the stochastic
shared actor for ``max_steps`` steps in a ``lax.scan``, form the agents' individual Monte-Carlo
returns (or GAE), individual advantages from the decomposed critic, then ``epochs`` passes of
minibatch updates of the clipped surrogate (eqn:clip) and the critic MSE (eqn:cli). With
``ppo.gain_noise`` each episode draws the base controller's log-gains once, and a second,
episodic clipped surrogate on the episode's return updates them (PGPE-like; the residual keeps
the per-step one).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from jaxcover import bc, layout, losses, metrics, parallel, planner, tasks
from jaxcover import checkpoint as ckpt
from jaxcover.batch_layout import from_env_action, to_env_obs, to_env_state
from jaxcover.config import TrainConfig
from jaxcover.env import CoverageEnv, EnvParams, Observation, own_width
from jaxcover.networks import (
    Actor,
    Critic,
    base_action,
    gaussian_log_prob,
    init_networks,
    project_log_std,
)
from jaxcover.runner import (  # noqa: F401  (re-exported: ppo.RunnerState, ppo.seed_keys, ...)
    Batch,
    Episodes,
    RoleKeys,
    RunnerState,
    optimizer,
    role_keys,
    seed_keys,
    set_learning_rates,
    warm_start,
)


class Trainer(NamedTuple):
    config: TrainConfig
    env: CoverageEnv
    task: EnvParams  # batched (E * K,)
    init: Callable  # key -> RunnerState (BC pre-training, or the ``init_from`` parameters)
    init_bc_free: Callable  # key -> RunnerState without BC
    pretrain: Callable  # (RunnerState, key) -> (RunnerState, bc_metrics)
    collect: Callable  # (actor_params, key) -> (trajectory, phi0, drawn log-gains or None)
    prepare: Callable  # (critic_params, *collect's, theta) -> (Batch, Episodes | None, stats)
    actor_loss: Callable  # (actor_params, Batch[, Episodes]) -> (loss, (entropy, kl, clip frac))
    update: Callable  # (RunnerState[, iteration]) -> (RunnerState, metrics)
    run: Callable  # (RunnerState, n_iterations[, start]) -> (RunnerState, stacked metrics)
    train: Callable  # key -> (RunnerState, metrics)
    evaluate: Callable  # RunnerState -> eval_* metrics of its actor's mean action
    mesh: object = None  # jax.sharding.Mesh of a data-parallel trainer, else None
    # () -> the BC expert (None: the controller), built on the first call (pretrain's trace,
    # or before it, to keep the planner's host-side target search out of BC's timing)
    bc_expert: Callable | None = None


PLAN_CHUNK = 16  # environments planned at once under vmap (network.obs_plan)


def make_train(
    config: TrainConfig,
    log_fn: Callable | None = None,
    mesh: jax.sharding.Mesh | None = None,
    bc_log_fn: Callable | None = None,
    inject_lr: bool = False,
) -> Trainer:
    """Build the training functions for ``config``.

    ``log_fn(metrics: dict)``, if given, is called from inside jit (via ``jax.debug.callback``)
    once per iteration with host NumPy values. ``bc_log_fn(metrics: dict)`` likewise once per
    DAgger fit (the learner's success rate and convergence time, :func:`jaxcover.bc.pretrain`).

    ``mesh`` (from :func:`jaxcover.parallel.make_mesh`): train data-parallel over its devices;
    the environment batch (``ppo.envs``, sets expanded, times ``ppo.episodes_per_env``) must
    divide evenly. Inputs of the jitted functions should be replicated over the mesh
    (:func:`parallel.replicate`), which multi-host runs require.

    ``inject_lr``: keep the actor and critic learning rates in the optimiser states
    (``optax.inject_hyperparams``) so that :func:`set_learning_rates` can set them per run,
    e.g. to vmap a sweep over learning rates. Off by default (plain Adam states).
    """
    cfg_env, cfg_ppo, cfg_net, cfg_bc = config.env, config.ppo, config.network, config.bc
    env = CoverageEnv(cfg_env)
    task = tasks.params_from_specs(cfg_env, cfg_ppo.envs, repeat=cfg_ppo.episodes_per_env)
    bc_task = None
    if cfg_bc.enabled:
        bc_pairs = tasks.spread_specs(cfg_bc.envs, cfg_bc.trajectories)
        bc_task = tasks.params_for(cfg_env, bc_pairs)

    # The BC expert, built on the first call (when pretrain is first traced): a planner expert
    # computes its minimum-Phi targets on the host (seconds per pair), which a resume or an
    # export of a run past BC never uses.
    @functools.cache
    def bc_expert():
        if not cfg_bc.enabled or config.init_from:
            return None
        with jax.ensure_compile_time_eval():  # computed now, on the host, not traced
            return planner.make_bc_expert(config, bc_pairs)

    actor, critic = Actor(cfg_net), Critic(cfg_net)
    steps_per_iter = cfg_ppo.epochs * cfg_ppo.minibatches
    anneal = cfg_ppo.iterations * steps_per_iter if cfg_ppo.anneal_lr else None
    # the actor's optimiser steps only after ppo.actor_warmup: its schedule ends with the run too
    actor_iters = max(cfg_ppo.iterations - cfg_ppo.actor_warmup, 1)
    anneal_actor = actor_iters * steps_per_iter if cfg_ppo.anneal_lr else None
    actor_tx = optimizer(cfg_ppo.actor_lr, cfg_ppo.actor_grad_clip, anneal_actor, inject_lr)
    critic_tx = optimizer(cfg_ppo.critic_lr, cfg_ppo.critic_grad_clip, anneal, inject_lr)
    n_env = jax.tree.leaves(task)[0].shape[0]
    parallel.check_divisible(n_env, mesh, "ppo: len(envs) * episodes_per_env")
    shard = lambda tree, axis=0: parallel.shard_batch(tree, mesh, axis)  # no-ops without a mesh
    replicated = lambda tree: parallel.replicate_constraint(tree, mesh)
    T = cfg_env.max_steps
    n_states = max(int(n_env * T * cfg_ppo.subsample), 1)  # states used per epoch (update)
    if cfg_ppo.minibatches > n_states:
        raise ValueError(
            f"ppo.minibatches={cfg_ppo.minibatches} exceeds the {n_states} states an epoch uses "
            f"({n_env} environments x env.max_steps={T} x ppo.subsample={cfg_ppo.subsample})"
        )

    def init_bc_free(key):
        roles = role_keys(key)
        k_net, k_run = roles.net, roles.run
        pa, pc = init_networks(cfg_net, k_net, cfg_env.max_agents, own_width(cfg_env))
        return replicated(
            RunnerState(
                actor_params=pa,
                critic_params=pc,
                actor_opt=actor_tx.init(pa),
                critic_opt=critic_tx.init(pc),
                key=k_run,
                iteration=jnp.zeros((), jnp.int32),
                tag=jnp.zeros((), jnp.int32),
            )
        )

    def pretrain(state: RunnerState, key):
        pa, pc, la, lc, learner = bc.pretrain(
            env,
            config.controller,
            cfg_net,
            cfg_bc,
            shard(bc_task),  # expert rollouts split over devices
            key,
            state.actor_params,
            state.critic_params,
            cfg_ppo.gamma,
            cfg_ppo.reward_scale,
            cfg_ppo.objective,
            bc_expert(),
            bc_log_fn,
            state.tag,
            layout_cfg=config.layout,
        )
        state = state.replace(
            actor_params=pa,
            critic_params=pc,
            actor_opt=actor_tx.init(pa),
            critic_opt=critic_tx.init(pc),
        )
        m = {"bc_actor_loss": la, "bc_critic_loss": lc}
        m.update({f"dagger_{k}": v for k, v in learner.items()})  # learner after each fit
        return replicated(state), m

    warm = {}  # config.init_from: parameters read once, on the host, when init is first traced

    def warm_params():
        if "params" not in warm:
            one = jax.tree.map(  # the state's shapes with a leading seed axis of 1
                lambda x: jax.ShapeDtypeStruct((1, *x.shape), x.dtype),
                jax.eval_shape(init_bc_free, jax.random.PRNGKey(0)),
            )
            pa0, pc0 = ckpt.load_init_params(config.init_from, one, config)
            warm["params"] = jax.tree.map(lambda x: jnp.asarray(x[0]), (pa0, pc0))
        return warm["params"]

    def init(key):
        # the keys train.py uses: the same seed gives the same state from the library and the CLI
        state = init_bc_free(key)
        k_bc = role_keys(key).bc
        if config.init_from:  # warm start instead of BC (fresh optimiser states)
            state = warm_start(state, *warm_params())
        elif cfg_bc.enabled and cfg_bc.steps > 0:
            state, _ = pretrain(state, k_bc)
        return state

    # ---------------------------------------------------------------- rollout
    ctrl_cfg = config.controller
    gain_sigma = cfg_ppo.gain_noise

    def base_actions(obs: Observation):
        if not cfg_net.residual:
            return jnp.zeros(obs.own.shape[:-1] + (2,))
        return jax.vmap(lambda o, p: base_action(cfg_net, ctrl_cfg, o, p))(obs, task)

    width = own_width(cfg_env)  # s^i as the env observes it; the critic reads only these

    def plan_envs(state):
        """network.obs_plan: each environment's layout plan (config.layout), made on the
        device from its start state, as eval.py plans every episode; None otherwise."""
        if not cfg_net.obs_plan:
            return None
        one = lambda sp: layout.make_plan(sp[0].pos, sp[0].agent_mask, sp[1], config.layout)
        return jax.lax.map(one, (state, task), batch_size=PLAN_CHUNK)

    def actor_own(obs: Observation, plans):
        """The actor's s^i: the observation's, then the offset to the layout target."""
        if plans is None:
            return obs.own
        return jnp.concatenate([obs.own, jax.vmap(layout.plan_features)(obs, plans)], -1)

    def reset_envs(key):
        """Every environment of ``task`` reset (one key each), in the env's batch-minor layout
        (the batch last: split over devices along it), with its params and Phi at t = 0."""
        keys = shard(jax.random.split(key, n_env))
        bstate, bobs = env.reset_batch(keys, shard(task))
        bparams = env.batch_params(task)
        return bstate, bobs, bparams, env.potential_batch(bstate, bparams)

    def draw_log_gains(pa, key):
        """ppo.gain_noise: each environment's log-gains for its episode, (B, 1, 3) (None: the
        actor's own)."""
        if gain_sigma == 0:
            return None
        theta = cfg_net.gain_rate * pa["params"]["gains"]
        return theta + gain_sigma * jax.random.normal(key, (n_env, 1, 3))

    def collect(pa, key):
        """A rollout of every environment: (traj, Phi at t = 0, the drawn log-gains or None)."""
        k_reset, k_run = jax.random.split(key)
        bstate, bobs, bparams, phi0 = reset_envs(k_reset)
        plans = plan_envs(to_env_state(bstate))
        l_d = task.l_d[:, None]
        log_gains = draw_log_gains(pa, jax.random.fold_in(key, 1))

        def body(carry, k):
            bstate, bobs = shard(carry, -1)  # environments split over devices
            obs = to_env_obs(bobs)  # (B, A, ...) for the networks
            base = base_actions(obs)
            own = actor_own(obs, plans)
            mean, log_std = actor.apply(pa, own, obs.others, obs.others_mask, l_d, base, log_gains)
            action = mean + jnp.exp(log_std) * jax.random.normal(k, mean.shape)
            logp = gaussian_log_prob(mean, log_std, action)
            step = env.step_batch(bstate, from_env_action(action), bparams)
            bstate2, bobs2, reward, _, info = step
            reward = jnp.moveaxis(reward, 0, -1)  # (B, A)
            out = (own, obs.others, obs.others_mask, action, base, logp, reward, info["phi"])
            return (bstate2, bobs2), shard(out)

        (_, _), traj = jax.lax.scan(body, (bstate, bobs), jax.random.split(k_run, T))
        return traj, phi0, log_gains

    eval_key = jax.random.PRNGKey(cfg_ppo.eval_seed)  # the same start states at every iteration

    def evaluate_mean(pa):
        """(success rate, mean convergence time) of the actor's mean action on ``task``'s
        environments from fixed start states: the deterministic policy that eval.py measures."""
        bstate, bobs, bparams, phi0 = reset_envs(eval_key)
        plans = plan_envs(to_env_state(bstate))
        l_d = task.l_d[:, None]

        def body(carry, _):
            bstate, bobs = shard(carry, -1)
            obs = to_env_obs(bobs)
            own = actor_own(obs, plans)
            mean, _ = actor.apply(pa, own, obs.others, obs.others_mask, l_d, base_actions(obs))
            mean = jnp.where(obs.agent_mask[..., None], mean, 0.0)
            bstate2, bobs2, _, _, info = env.step_batch(bstate, from_env_action(mean), bparams)
            return (bstate2, bobs2), info["phi"]

        _, phi = jax.lax.scan(body, (bstate, bobs), None, length=T)
        succ, ctime = metrics.success_and_time(jnp.concatenate([phi0[None], phi]).T, cfg_env.dt)
        return jnp.mean(succ.astype(jnp.float32)), jnp.nanmean(ctime)

    def evaluate(rs: RunnerState):
        """The ``eval_*`` metrics of ``rs``'s actor, e.g. of the BC start (iteration 0)."""
        e_s, e_t = evaluate_mean(rs.actor_params)
        return {
            "seed": rs.tag,
            "iteration": rs.iteration,
            "env_steps": rs.iteration * (n_env * T),
            "eval_success_rate": e_s,
            "eval_convergence_time": e_t,
        }

    def prepare(critic_params, traj, phi0, log_gains=None, theta=None):
        """A rollout (:func:`collect`) -> the flat :class:`Batch` of the update, with its
        advantages and value targets, the :class:`Episodes` of the gains' surrogate (None
        without ``ppo.gain_noise``; ``theta``: the rollout actor's gains parameter) and the
        statistics logged from it (dict)."""
        own, others, omask, action, base, logp, reward, phi = traj
        agent_mask = jnp.broadcast_to(jax.vmap(env.agent_mask)(task), reward.shape)  # (T, B, A)
        l_d = jnp.broadcast_to(task.l_d, reward.shape[:2])
        tfrac = jnp.broadcast_to((jnp.arange(T, dtype=jnp.float32) / T)[:, None], reward.shape[:2])
        if cfg_ppo.objective == "time":  # the logged episode_return is then this objective's
            reward = losses.time_reward(phi, agent_mask)
            if cfg_ppo.fail_penalty > 0:
                reward = reward + losses.failure_penalty(phi, agent_mask, cfg_ppo.fail_penalty)
        logged = reward  # episode_return: the objective's own return, without shaping
        if cfg_ppo.objective == "time" and cfg_ppo.phi_shaping > 0:  # potential-based, on top
            phi_prev = jnp.concatenate([phi0[None], phi[:-1]], axis=0)
            reward = reward + losses.log_phi_shaping(
                phi_prev, phi, agent_mask, cfg_ppo.gamma, cfg_ppo.phi_shaping
            )
        scaled = losses.shape_reward(reward, cfg_ppo.reward_scale)
        values = critic.apply(critic_params, own[..., :width], agent_mask, l_d, tfrac)
        if cfg_ppo.advantage == "mc":
            target = bc.discounted_returns(scaled, cfg_ppo.gamma)
            adv = target - values
        else:
            adv, target = losses.gae_advantages(scaled, values, cfg_ppo.gamma, cfg_ppo.gae_lambda)
        if cfg_ppo.normalize_advantage:
            adv = losses.normalize_advantages(
                adv, agent_mask, cfg_ppo.advantage_norm, cfg_ppo.episodes_per_env
            )
        flat = lambda x: x.reshape((-1,) + x.shape[2:])
        drawn = jnp.zeros((n_env, 1, 3)) if log_gains is None else log_gains
        episodes = None
        if log_gains is not None:
            ep_return = jnp.sum(logged, axis=(0, 2))  # (B,) the team's objective return
            ep_adv = losses.episode_advantages(ep_return, cfg_ppo.episodes_per_env)
            episodes = Episodes(log_gains[:, 0], theta, ep_adv)
        batch = Batch(
            own=flat(own),
            others=flat(others),
            others_mask=flat(omask),
            agent_mask=flat(agent_mask),
            l_d=flat(l_d),
            tfrac=flat(tfrac),
            action=flat(action),
            base=flat(base),
            log_gains=flat(jnp.broadcast_to(drawn, (T,) + drawn.shape)),
            logp=flat(logp),
            advantage=flat(adv),
            target=flat(target),
        )
        phi_curve = jnp.concatenate([phi0[None], phi], axis=0).T  # (B, T+1)
        succ, ctime = metrics.success_and_time(phi_curve, cfg_env.dt)
        stats = {
            "episode_return": jnp.mean(jnp.sum(logged, axis=(0, 2))),
            "final_phi": jnp.mean(phi[-1]),
            "success_rate": jnp.mean(succ.astype(jnp.float32)),
            "convergence_time": jnp.nanmean(ctime),
            "explained_variance": losses.explained_variance(values, target, agent_mask),
            "explained_variance_inside": losses.explained_variance(
                values, target, agent_mask & (own[..., 7] < 0)
            ),
        }
        return batch, episodes, stats

    def actor_loss(pa, b: Batch, ep: Episodes | None = None):
        """The clipped surrogate (eqn:clip) of ``pa`` on batch ``b``, plus the gains' episodic
        surrogate on ``ep`` (``ppo.gain_noise``): (loss, (entropy, kl, clip fraction))."""
        drawn = b.log_gains if ep is not None else None  # the episode's gains, not theta's
        mean, log_std = actor.apply(
            pa, b.own, b.others, b.others_mask, b.l_d[:, None], b.base, drawn
        )
        loss, aux = losses.ppo_actor_loss(
            mean,
            log_std,
            b.action,
            b.logp,
            b.advantage,
            b.agent_mask,
            cfg_ppo.clip_eps,
            cfg_ppo.ent_coef,
        )
        if ep is not None:
            rate = cfg_net.gain_rate
            gain_loss, _ = losses.episodic_gain_loss(
                ep.log_gains,
                rate * pa["params"]["gains"],
                rate * ep.theta,
                ep.advantage,
                gain_sigma,
                cfg_ppo.clip_eps,
            )
            loss = loss + gain_loss
        return loss, aux

    # ---------------------------------------------------------------- update
    def update(rs: RunnerState, iteration=None):
        """One PPO iteration. ``iteration``, if given, is ``rs.iteration`` passed unbatched, so
        that under a vmap over seeds ``ppo.actor_warmup`` stays a real branch (see ``run``)."""
        it = rs.iteration if iteration is None else iteration
        key, k_roll, k_perm = jax.random.split(rs.key, 3)
        theta = rs.actor_params["params"]["gains"] if gain_sigma > 0 else None
        batch, episodes, stats = prepare(
            rs.critic_params, *collect(rs.actor_params, k_roll), theta=theta
        )
        n = batch.l_d.shape[0]
        assert n == n_env * T, (n, n_env, T)
        mb = n_states // cfg_ppo.minibatches  # n_states (checked above) are used per epoch

        def minibatch_step(carry, mb_batch: Batch):
            pa, pc, oa, oc = carry

            def la(p):
                return actor_loss(p, mb_batch, episodes)

            def lc(p):
                b = mb_batch
                v = critic.apply(p, b.own[..., :width], b.agent_mask, b.l_d, b.tfrac)
                return losses.value_loss(v, b.target, b.agent_mask)

            def actor_step(pa, oa):
                (loss_a, aux), ga = jax.value_and_grad(la, has_aux=True)(pa)
                ua, oa = actor_tx.update(ga, oa, pa)
                pa = project_log_std(optax.apply_updates(pa, ua), cfg_net)
                return pa, oa, (loss_a,) + aux + (ravel_pytree(ga)[0],)

            def actor_frozen(pa, oa):
                # neither forward nor backward pass; its diagnostics are not computed (NaN)
                nan = jnp.full((), jnp.nan)
                return pa, oa, (nan,) * 4 + (jnp.full_like(ravel_pytree(pa)[0], jnp.nan),)

            # ppo.actor_warmup: the first iterations fit the critic alone (actor and its
            # optimiser state untouched), e.g. after a warm start from a policy file. A traced
            # predicate: one compiled update, and XLA runs only the branch taken. (Under a vmap
            # whose predicate is batched the cond becomes a select and both branches run.)
            on = it >= cfg_ppo.actor_warmup
            pa, oa, (loss_a, *aux) = jax.lax.cond(on, actor_step, actor_frozen, pa, oa)
            loss_c, gc = jax.value_and_grad(lc)(pc)
            uc, oc = critic_tx.update(gc, oc, pc)
            pc = optax.apply_updates(pc, uc)
            return replicated((pa, pc, oa, oc)), (loss_a, loss_c, *aux)

        def epoch(carry, k):
            perm = jax.random.permutation(k, n)[: mb * cfg_ppo.minibatches]
            shuffled = jax.tree.map(
                lambda x: x[perm].reshape((cfg_ppo.minibatches, mb) + x.shape[1:]), batch
            )
            # each device takes its slice of every minibatch; XLA all-reduces the gradients
            return jax.lax.scan(minibatch_step, carry, shard(shuffled, 1))

        carry = (rs.actor_params, rs.critic_params, rs.actor_opt, rs.critic_opt)
        carry, (l_a, l_c, ent, kl, cf, grads) = jax.lax.scan(
            epoch, carry, jax.random.split(k_perm, cfg_ppo.epochs)
        )
        pa, pc, oa, oc = carry
        m = {
            "seed": rs.tag,
            "iteration": rs.iteration + 1,
            "env_steps": (rs.iteration + 1) * (n_env * T),
            **stats,
            "actor_loss": l_a.mean(),
            "critic_loss": l_c.mean(),
            "entropy": ent.mean(),
            "approx_kl": kl.mean(),
            "clip_frac": cf.mean(),
            "grad_cosine": losses.successive_cosine(grads.reshape(-1, grads.shape[-1])),
            "log_std": jnp.mean(pa["params"]["log_std"]),
        }
        if cfg_net.learn_gains:  # the base's gains on eqn:fi's terms: boundary, interaction, c
            gains = jnp.exp(cfg_net.gain_rate * pa["params"]["gains"])
            m.update({f"gain_{k}": gains[i] for i, k in enumerate(("h", "i", "c"))})
        if cfg_ppo.eval_every > 0:  # the mean action on fixed start states (readable curves)
            # the unbatched iteration, as for actor_warmup: under a vmap over seeds a batched
            # predicate turns the cond into a select that evaluates at every iteration
            due = (it + 1) % cfg_ppo.eval_every == 0
            nan = jnp.full((), jnp.nan)
            e_s, e_t = jax.lax.cond(due, lambda p: evaluate_mean(p), lambda p: (nan, nan), pa)
            m["eval_success_rate"], m["eval_convergence_time"] = e_s, e_t
        if log_fn is not None:
            jax.debug.callback(log_fn, m)
        rs = rs.replace(
            actor_params=pa,
            critic_params=pc,
            actor_opt=oa,
            critic_opt=oc,
            key=key,
            iteration=rs.iteration + 1,
        )
        return replicated(rs), m

    def run(rs: RunnerState, n_iterations: int, start=None):
        """``n_iterations`` updates in a ``lax.scan``. ``start``, if given, is the iteration
        ``rs`` is at, unbatched (all seeds of a vmapped run advance together): pass it when
        vmapping over seeds so that ``ppo.actor_warmup`` skips the actor's passes."""
        start = rs.iteration if start is None else start
        its = start + jnp.arange(n_iterations, dtype=jnp.int32)
        return jax.lax.scan(lambda s, i: update(s, i), rs, its)

    def train(key):
        return run(init(key), cfg_ppo.iterations, 0)  # init's state is at iteration 0

    return Trainer(
        config=config,
        env=env,
        task=task,
        init=init,
        init_bc_free=init_bc_free,
        pretrain=pretrain,
        collect=collect,
        prepare=prepare,
        actor_loss=actor_loss,
        update=update,
        run=run,
        train=train,
        evaluate=evaluate,
        mesh=mesh,
        bc_expert=bc_expert,
    )
