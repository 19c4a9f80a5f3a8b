"""The paper's evaluation protocol (Sec. V-B, Table 1).

For each agent count n, ``episodes`` simulations of 30 s are spread round-robin over the domains
that admit an l_d-subcover at n (per :mod:`jaxcover.subcover`), all in one scan. Success
is Phi < 0.15 before 30 s and staying below; the convergence time is averaged over successes.
Beside each time, the issue's physical reference: the double-integrator minimum time, from rest to
rest under a_max and v_max, for the agent that must travel farthest to reach the domain shrunk by
l_d/2. Success needs neither (Phi < 0.15 is a condition on positions, and an agent may stop
short of the shrunk domain), so a fast episode can beat it; beside it a strict lower bound that
success does imply (:func:`strict_travel_lower_bound`). Beyond the paper, every row also carries
the episodes' motion (:class:`jaxcover.metrics.Motion`: closest approach of two agents, path,
effort, time outside), over all episodes.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxcover import batched, geometry, metrics, parallel, tasks
from jaxcover.domains import Domain
from jaxcover.env import CoverageEnv, EnvParams
from jaxcover.layout import restarts_drawn
from jaxcover.report import (  # noqa: F401  (the rows' comparisons and formats, re-exported)
    PAPER_TIME_RATIO,
    format_claim_lines,
    format_domain_table,
    format_excluded,
    format_motion_table,
    format_plan_line,
    format_summary,
    format_table,
    meets_bar,
    versus_controller,
    write_results,
)
from jaxcover.rollout import rollout_batch, start_state


@dataclass
class EpisodeResults:
    success: np.ndarray  # (N,)
    time: np.ndarray  # (N,) NaN where failed
    lower_bound: np.ndarray  # (N,) rest to rest into the l_d/2-shrunk domain (the issue's)
    final_phi: np.ndarray  # (N,)
    domain_index: np.ndarray  # (N,)
    strict_lower_bound: np.ndarray  # (N,) what success implies (strict)
    plan_usable: np.ndarray | None = None  # (N,) a planned policy's plan was usable
    plan_draws: np.ndarray | None = None  # (N,) layout restarts it drew
    # (N,) each: metrics.Motion's means (closest approach, path, effort, share outside)
    min_separation: np.ndarray | None = None
    path_length: np.ndarray | None = None
    effort: np.ndarray | None = None
    outside: np.ndarray | None = None


def min_time_rest_to_rest(dist, a_max, v_max):
    """Minimum time to move a double integrator by ``dist`` from rest to rest.

    Bang-bang when the peak speed sqrt(dist * a_max) stays under v_max, else accelerate, cruise
    at v_max, decelerate.
    """
    dist = jnp.maximum(dist, 0.0)
    t_bang = 2.0 * jnp.sqrt(dist / a_max)
    t_cruise = dist / v_max + v_max / a_max
    return jnp.where(jnp.sqrt(dist * a_max) <= v_max, t_bang, t_cruise)


def min_time_from_rest(dist, a_max, v_max):
    """Minimum time to move a double integrator by ``dist`` from rest, arriving at any speed:
    accelerate, then cruise at v_max. (The env's trapezoidal step never covers more than this
    continuous motion in the same time, so it bounds the simulated agents too.)"""
    dist = jnp.maximum(dist, 0.0)
    t_acc = jnp.sqrt(2.0 * dist / a_max)
    return jnp.where(a_max * t_acc <= v_max, t_acc, dist / v_max + 0.5 * v_max / a_max)


def strict_travel_lower_bound(pos0, mask, params: EnvParams, threshold=metrics.PHI_THRESHOLD):
    """A lower bound on the convergence time that success implies.

    Phi >= 2 U_h(p^i) = ([[d]] + l_d/2)^2 for every agent (eqn:energy-i, eqn:Vh), so Phi <
    ``threshold`` needs [[d]](p^i) < sqrt(threshold) - l_d/2 for each. The signed distance is
    1-Lipschitz, so agent i travels at least [[d]](p^i(0)) + l_d/2 - sqrt(threshold), from rest
    and arriving at any speed (:func:`min_time_from_rest`); the farthest agent bounds the time.
    """
    sd = geometry.signed_distance(params.polygon, pos0)
    return _strict_bound(sd, mask, params, threshold)


def _farthest(sd, mask, l_d, slack=0.0):
    """The farthest real agent's distance to the set [[d]] <= slack - l_d/2 (signed distances
    sd)."""
    return jnp.max(jnp.where(mask, jnp.maximum(sd + 0.5 * l_d - slack, 0.0), 0.0))


def _strict_bound(sd, mask, params: EnvParams, threshold=metrics.PHI_THRESHOLD):
    need = _farthest(sd, mask, params.l_d, jnp.sqrt(threshold))
    return min_time_from_rest(need, params.a_max, params.v_max)


def _rest_to_rest_bound(sd, mask, params: EnvParams):
    need = _farthest(sd, mask, params.l_d)
    return min_time_rest_to_rest(need, params.a_max, params.v_max)


def _bounds(pos0, mask, params: EnvParams):
    """(the issue's rest-to-rest reference, the strict bound), shape (2,), from one boundary
    query."""
    sd = geometry.signed_distance(params.polygon, pos0)
    return jnp.stack([_rest_to_rest_bound(sd, mask, params), _strict_bound(sd, mask, params)])


def travel_lower_bound(pos0, mask, params: EnvParams):
    """The issue's physical reference time from the initial positions (A, 2): every agent
    ends at a point whose ball of radius l_d/2 lies in the domain (signed distance <= -l_d/2),
    at least signed_distance + l_d/2 away (the signed distance is 1-Lipschitz), and at rest; the
    farthest agent's rest-to-rest minimum time. Not strict: success needs neither the ball nor
    the rest (:func:`strict_travel_lower_bound` is)."""
    return _rest_to_rest_bound(geometry.signed_distance(params.polygon, pos0), mask, params)


def make_episode_fn(env: CoverageEnv, policy, mesh=None):
    """jit-compiled ``f(key, params_batch) -> (phi curves (N, T+1), bounds (N, 2), stats)``:
    per episode the issue's rest-to-rest reference and the strict lower bound
    (:func:`_bounds`), and in ``stats`` ({name: (N,)}) the fields of
    :class:`jaxcover.metrics.Motion`.

    With a ``mesh`` (:func:`jaxcover.parallel.make_mesh`) the episodes are split over its devices
    and the results gathered (replicated), so that every host can read them. The environment
    steps the whole batch in its batch-minor layout (:func:`jaxcover.rollout.rollout_batch`,
    the policy vmapped over the episodes); the classical controller (a policy from
    :func:`jaxcover.controller.make_controller_policy`) runs batch-minor too
    (:func:`jaxcover.batched.controller_rollout`): same episodes, same noise draws, equal to
    float32 rounding, several times faster. A planned policy (:class:`jaxcover.layout.
    PlannedPolicy`) is planned first and run by sub-batches
    (:func:`_planned_episode_fn`; the same Phi curves to float32 rounding; ``stats`` then
    also holds the plans' statistics).
    """
    ctrl_cfg = getattr(policy, "controller_config", None)
    if getattr(policy, "make_plans", None) is not None:
        return _planned_episode_fn(env, policy, mesh)

    def policy_batch(keys, params):  # the policy vmapped, the env stepped batch-minor
        traj = rollout_batch(env, policy, keys, params, motion=True)
        pos0 = jax.vmap(lambda k, p: start_state(env, k, p))(keys, params).pos
        lb = jax.vmap(_bounds)(pos0, jax.vmap(env.agent_mask)(params), params)
        return traj.phi, lb, _motion(traj.motion)

    def controller_batch(keys, params):  # controller and env both batch-minor
        k_reset, k_run = jnp.moveaxis(jax.vmap(jax.random.split)(keys), 1, 0)
        bstate, bobs = env.reset_batch(k_reset, params)
        bparams = env.batch_params(params)
        state = batched.to_env_state(bstate)
        lb = jax.vmap(_bounds)(state.pos, state.agent_mask, params)
        phi0 = env.potential_batch(bstate, bparams)
        _, phi, motion = batched.controller_rollout(
            env.config, ctrl_cfg, bstate, bparams, key=k_run, bobs=bobs, motion=True
        )
        return jnp.concatenate([phi0[:, None], phi.T], axis=1), lb, _motion(motion)

    def episodes(batch_fn):  # one key per episode, the batch split over the mesh
        split = parallel.split_gathered(batch_fn, mesh)
        n = lambda params: jax.tree.leaves(params)[0].shape[0]
        return jax.jit(lambda key, params: split(jax.random.split(key, n(params)), params))

    if ctrl_cfg is None:
        return episodes(policy_batch)
    run = episodes(controller_batch)
    run.batch_minor = True
    return run


def _planned_episode_fn(env: CoverageEnv, policy, mesh=None):
    """:func:`make_episode_fn` for a :class:`jaxcover.layout.PlannedPolicy`, host-side: the
    same episodes and results, cheaper. The start states are drawn and planned first
    (:func:`jaxcover.layout.plan_batch`: only episodes without a usable layout yet draw further
    restarts); in mode ``switch`` the episodes with a usable plan then run the tracking law
    alone and only the others run the wrapped policy, instead of every episode computing both
    under ``vmap``. Each sub-batch is one jit-compiled vmapped scan, split over ``mesh``'s
    devices if given (the host indexes the gathered results; with several processes every
    process does the same, on the same values). Returns (Phi curves,
    bounds, the plans' statistics).
    """

    def starts(keys, params):
        state = jax.vmap(lambda k, p: start_state(env, k, p))(keys, params)
        return state, jax.vmap(_bounds)(state.pos, state.agent_mask, params)

    start = jax.jit(parallel.split_gathered(starts, mesh))

    def runner(pol, with_plan):
        def batch(keys, params, state, plan):
            plan = plan if with_plan else None
            traj = rollout_batch(env, pol, keys, params, start=state, plan=plan, motion=True)
            return traj.phi, _motion(traj.motion)

        return jax.jit(parallel.split_gathered(batch, mesh))

    if policy.mode == "switch":
        parts = ((True, runner(policy.track, True)), (False, runner(policy.policy, False)))
    else:
        parts = ((None, runner(policy, True)),)

    put, get = parallel.host_io(mesh)  # host-side indexing, also with several processes

    def run(key, params):
        n = jax.tree.leaves(params)[0].shape[0]
        keys, params = get((jax.random.split(key, n), params))
        state, lb = get(start(*put((keys, params))))
        plans = policy.make_plans(state, params, mesh=mesh)
        usable, draws = np.asarray(plans.usable), restarts_drawn(plans, policy.cfg)
        phi = np.zeros((n, env.config.max_steps + 1), np.float32)
        motion = {k: np.zeros(n, np.float32) for k in MOTION_FIELDS}
        for want, fn in parts:
            idx = np.arange(n) if want is None else np.flatnonzero(usable == want)
            if idx.size:
                # a sub-batch padded (its last episode repeated) to a multiple of the devices
                rows = np.pad(idx, (0, -idx.size % parallel.mesh_size(mesh)), mode="edge")
                take = lambda x, rows=rows: x[rows]
                sub = jax.tree.map(take, (keys, params, state, plans))
                sub_phi, sub_motion = get(fn(*put(sub)))
                phi[idx] = sub_phi[: idx.size]
                for k, v in sub_motion.items():
                    motion[k][idx] = v[: idx.size]
        return phi, lb, {"plan_usable": usable, "plan_draws": draws, **motion}

    run.host_side = True  # it waits for its own results: evaluate runs it in a thread
    return run


MOTION_FIELDS = tuple(f.name for f in dataclasses.fields(metrics.Motion))


def _motion(m: metrics.Motion) -> dict:
    return {k: getattr(m, k) for k in MOTION_FIELDS}


def _is_controller(episode_fn) -> bool:
    return getattr(episode_fn, "batch_minor", False)


def count_key(key, n_agents: int):
    """The key of :func:`evaluate`'s episodes at ``n_agents``, the same for every method (an
    episode function splits it into one key per episode)."""
    return jax.random.fold_in(key, n_agents)


def episode_domains(domain_list, episodes: int) -> np.ndarray:
    """Each episode's index into ``domain_list``: episode i on domain i % len(domain_list)."""
    return np.arange(episodes) % len(domain_list)


def episode_params(config, domain_list, n_agents: int, episodes: int):
    """The batched task of :func:`run_episodes` (domains by :func:`episode_domains`)."""
    idx = episode_domains(domain_list, episodes)
    return tasks.params_for(config, [(domain_list[i], n_agents) for i in idx])


# one program for every row's Phi curves (eager, each of its operations would be one)
_success_and_time = jax.jit(metrics.success_and_time, static_argnums=(1,))


def run_episodes(env, episode_fn, key, domain_list, n_agents, episodes) -> EpisodeResults:
    """``episodes`` episodes at ``n_agents``, domain i % len(domain_list) for episode i."""
    params = episode_params(env.config, domain_list, n_agents, episodes)
    return episode_results(env, domain_list, episodes, episode_fn(key, params))


def episode_results(env, domain_list, episodes, out) -> EpisodeResults:
    """:class:`EpisodeResults` of an episode function's output (waits for it)."""
    phi, lb, stats = out  # motion; a planned policy's: its plans' too
    succ, t = _success_and_time(phi, env.config.dt)
    return EpisodeResults(
        **{k: np.asarray(v) for k, v in stats.items()},
        success=np.asarray(succ),
        time=np.asarray(t),
        lower_bound=np.asarray(lb[:, 0]),
        final_phi=np.asarray(phi[:, -1]),
        domain_index=episode_domains(domain_list, episodes),
        strict_lower_bound=np.asarray(lb[:, 1]),
    )


CLOSE_APPROACH = metrics.CLOSE_APPROACH  # m: eval.py's default --separation


def summarize_episodes(
    method: str, n_agents: int, res: EpisodeResults, separation: float = CLOSE_APPROACH
) -> dict:
    """One row of the table: the paper's success and time with intervals, the time bounds over
    the successes, and (beyond the paper) the motion statistics over all episodes: closest
    approach of two agents (median, 5th percentile, minimum; the share of episodes closer than
    ``separation`` m), path per agent, mean |dv/dt|, share of agent-steps outside."""
    row = {"method": method, "agents": n_agents}
    row.update(metrics.summarize(res.success, res.time))
    ok = res.success
    for name, bound in (
        ("lower_bound", res.lower_bound),
        ("strict_lower_bound", res.strict_lower_bound),
    ):  # over the successes: the bound's mean and the mean of time / bound
        b = bound[ok]
        row[f"{name}_mean"] = float(np.mean(b)) if ok.any() else float("nan")
        row[f"{name}_ratio"] = (
            float(np.mean(res.time[ok] / np.maximum(b, 1e-6))) if ok.any() else float("nan")
        )
    row["final_phi_median"] = float(np.median(res.final_phi))
    if res.min_separation is not None:  # over all episodes, not only the successes
        sep = res.min_separation[np.isfinite(res.min_separation)]  # inf: one agent
        for name, q in (("median", 0.5), ("p05", 0.05), ("min", 0.0)):
            row[f"min_separation_{name}"] = float(np.quantile(sep, q)) if sep.size else float("nan")
        row["close_approach_rate"] = float(np.mean(res.min_separation < separation))
        row["close_approach_distance"] = float(separation)
        row["path_length_mean"] = float(np.mean(res.path_length))
        row["effort_mean"] = float(np.mean(res.effort))
        row["outside_share_mean"] = float(np.mean(res.outside))
    if res.plan_usable is not None:  # a planned policy (jaxcover.layout)
        row["plan_usable_rate"] = float(np.mean(res.plan_usable))
        row["plan_draws_mean"] = float(np.mean(res.plan_draws))
    return row


def per_domain_summary(domain_list, res: EpisodeResults) -> dict:
    """{domain name: {episodes, success_rate, convergence_time_mean}} (where the failures are)."""
    out = {}
    for i, d in enumerate(domain_list):
        sel = res.domain_index == i
        ok = res.success[sel]
        out[d.name] = {
            "episodes": int(sel.sum()),
            "success_rate": float(ok.mean()) if sel.any() else float("nan"),
            "convergence_time_mean": float(np.mean(res.time[sel][ok]))
            if ok.any()
            else float("nan"),
        }
        if res.plan_usable is not None and sel.any():
            out[d.name]["plan_usable_rate"] = float(np.mean(res.plan_usable[sel]))
    return out


def paired_times(res: EpisodeResults, ref: EpisodeResults) -> dict:
    """Convergence times on the episodes that both methods solve (same keys, same starts).

    The paper's mean convergence time averages over each method's own successes, so a method
    that also solves the hard starts pays for them in time; on the common successes the ratio
    compares the two on identical episodes. Returns ``paired_episodes``, ``paired_time_mean``,
    ``paired_ref_time_mean`` and ``paired_time_ratio`` (NaN where no episode is shared).
    """
    both = res.success & ref.success
    k = int(both.sum())
    t = float(np.mean(res.time[both])) if k else float("nan")
    t_ref = float(np.mean(ref.time[both])) if k else float("nan")
    return {
        "paired_episodes": k,
        "paired_time_mean": t,
        "paired_ref_time_mean": t_ref,
        "paired_time_ratio": t / t_ref if k and t_ref > 0 else float("nan"),
    }


def feasible_domains(domain_list: list[Domain], n_agents: int, table: dict | None):
    """Domains on which an l_d-subcover exists at n (all, if no table is given)."""
    if table is None:
        return list(domain_list), []
    keep, drop = [], []
    for d in domain_list:
        entry = table.get(f"{d.name}:{n_agents}")
        (keep if entry is None or entry["feasible"] else drop).append(d)
    return keep, drop


def trimmed_env(env: CoverageEnv, n_agents: int) -> CoverageEnv:
    """The same environment padded to exactly ``n_agents`` slots instead of ``max_agents``.

    Episodes do not depend on the padding (with JAX's default partitionable threefry the real
    agents' initial draws do not depend on max_agents; networks and controller ignore padded
    agents), so an agent count is evaluated without paying for the
    padded rows: at n = 5 of max_agents = 9 the actor's LSTM does 4 steps over 5 agents, not 8
    over 9.
    """
    if n_agents > env.config.max_agents:
        raise ValueError(f"{n_agents} agents exceed env.max_agents = {env.config.max_agents}")
    if n_agents == env.config.max_agents:
        return env
    return CoverageEnv(dataclasses.replace(env.config, max_agents=n_agents))


def evaluate(
    env,
    policies: dict,
    domain_list,
    agent_counts,
    episodes,
    key,
    feasibility=None,
    mesh=None,
    trim_padding=True,
    separation=CLOSE_APPROACH,
    concurrent=None,
):
    """Rows of the Table-1 comparison for several policies ({method: policy}).

    All methods see the same episode keys (same initial conditions); ``mesh`` splits the
    episodes over devices (same results). With ``trim_padding`` each agent count n of a learned
    policy runs with exactly n agent slots (:func:`trimmed_env`; same results as padding to
    max_agents, one compile per count); the controller on the batch-minor kernel is cheap to
    run but slow to compile, so it keeps one padded program for all counts.
    With a method named ``"controller"``, every other method's row also carries
    :func:`paired_times` against it (the controller's own row: NaN, 0 episodes).
    ``separation`` (m) is the closest approach counted in ``close_approach_rate``.
    ``concurrent`` (default: one process) launches every program before reading any result
    and runs the planned methods in threads; the rows are the same either way.
    Returns (rows, excluded) where excluded lists the (domain, n) pairs left out as infeasible.
    """
    rows, excluded = [], []
    fns = {m: make_episode_fn(env, p, mesh) for m, p in policies.items()}
    # Every (n, method) is launched before any result is read: jitted programs run
    # asynchronously, so the next one is traced while the last one runs, and the host-side
    # (planned) methods, the longest chains, start first, in threads beside them. With several
    # processes the programs must start in the same order everywhere: one after the other.
    if concurrent is None:
        concurrent = jax.process_count() == 1
    launched, specs = [], []
    for n in agent_counts:
        keep, drop = feasible_domains(domain_list, n, feasibility)
        excluded += [{"domain": d.name, "agents": n} for d in drop]
        if not keep:
            continue
        jobs = []
        for method, fn in fns.items():
            env_n = env
            if trim_padding and n < env.config.max_agents and not _is_controller(fns[method]):
                env_n = trimmed_env(env, n)
                fn = make_episode_fn(env_n, policies[method], mesh)
            params = episode_params(env_n.config, keep, n, episodes)
            jobs.append([method, env_n, None])
            specs.append((jobs[-1], fn, count_key(key, n), params))
        launched.append((n, keep, jobs))
    pool = ThreadPoolExecutor(3) if concurrent else None  # the planned methods, by count
    host = lambda fn: getattr(fn, "host_side", False)
    for job, fn, k, params in sorted(specs, key=lambda s: not host(s[1])):
        if not concurrent:  # each program's results before the next one starts
            job[2] = jax.block_until_ready(fn(k, params))
        else:
            job[2] = pool.submit(fn, k, params) if host(fn) else fn(k, params)
    try:
        for n, keep, jobs in launched:
            rows += _rows(n, keep, jobs, episodes, feasibility, separation)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return rows, excluded


def _rows(n, keep, jobs, episodes, feasibility, separation) -> list[dict]:
    """:func:`evaluate`'s rows at ``n`` from its launched (method, env, output) jobs."""
    rows, results = [], {}
    for method, env_n, out in jobs:  # a program's output or a thread's future of it
        out = out.result() if isinstance(out, Future) else out
        out = episode_results(env_n, keep, episodes, out)
        row = summarize_episodes(method, n, out, separation)
        row["per_domain"] = per_domain_summary(keep, out)
        # the domains evaluated: with fewer episodes than domains some get none
        row["domains"] = sum(e["episodes"] > 0 for e in row["per_domain"].values())
        for name, e in row["per_domain"].items():  # how close the pair is to infeasible
            entry = (feasibility or {}).get(f"{name}:{n}")
            if entry is not None:
                e["min_phi"] = float(entry["min_phi"])
        rows.append(row)
        results[method] = (out, row)
    if "controller" in results:
        ref, ref_row = results["controller"]
        none = dataclasses.replace(ref, success=np.zeros_like(ref.success))  # NaN, 0 episodes
        for method, (res, row) in results.items():
            row.update(paired_times(res, none if method == "controller" else ref))
            if method != "controller":
                row.update(versus_controller(row, ref_row))
    return rows
