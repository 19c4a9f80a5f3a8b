"""The paper's evaluation protocol (Sec. V-B, Table 1).

For each agent count n, ``episodes`` simulations of 30 s are spread round-robin over the domains
that admit an l_d-subcover at n (per :mod:`jaxcover.subcover`), all in one vmapped scan. Success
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
import json
import os
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxcover import batched, geometry, metrics, parallel, tasks
from jaxcover.domains import Domain
from jaxcover.env import CoverageEnv, EnvParams
from jaxcover.layout import restarts_drawn
from jaxcover.rollout import rollout, start_state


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
    and the results gathered (replicated), so that every host can read them. The classical
    controller (a policy from :func:`jaxcover.controller.make_controller_policy`) runs on the
    batch-minor kernel :mod:`jaxcover.batched`: same episodes, same noise draws, equal to
    float32 rounding, several times faster. A planned policy (:class:`jaxcover.layout.
    PlannedPolicy`) is planned first and run by sub-batches
    (:func:`_planned_episode_fn`; the same Phi curves to float32 rounding; ``stats`` then
    also holds the plans' statistics).
    """
    ctrl_cfg = getattr(policy, "controller_config", None)
    if getattr(policy, "make_plans", None) is not None:
        return _planned_episode_fn(env, policy, mesh)

    def one(key, params):
        traj = rollout(env, policy, key, params, motion=True)
        pos0 = start_state(env, key, params).pos
        return traj.phi, _bounds(pos0, env.agent_mask(params), params), _motion(traj.motion)

    def start(key, params):
        k_reset, k_run = jax.random.split(key)
        state, obs = env.reset(k_reset, params)
        lb = _bounds(state.pos, state.agent_mask, params)
        return state, obs, k_run, env.potential(state, params), lb

    def controller_batch(keys, params):  # the batch-minor kernel over the whole batch
        state, obs, k_run, phi0, lb = jax.vmap(start)(keys, params)
        _, phi, motion = batched.controller_rollout(
            env.config,
            ctrl_cfg,
            batched.from_env_state(state),
            batched.from_env_params(params),
            key=k_run,
            bobs=batched.from_env_obs(obs),
            motion=True,
        )
        return jnp.concatenate([phi0[:, None], phi.T], axis=1), lb, _motion(motion)

    def episodes(batch_fn):  # one key per episode, the batch split over the mesh
        split = parallel.split_gathered(batch_fn, mesh)
        n = lambda params: jax.tree.leaves(params)[0].shape[0]
        return jax.jit(lambda key, params: split(jax.random.split(key, n(params)), params))

    if ctrl_cfg is None:
        return episodes(jax.vmap(one))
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
        def one(key, params, state, plan):
            plan = plan if with_plan else None
            traj = rollout(env, pol, key, params, start=state, plan=plan, motion=True)
            return traj.phi, _motion(traj.motion)

        return jax.jit(parallel.split_gathered(jax.vmap(one), mesh))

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


def run_episodes(env, episode_fn, key, domain_list, n_agents, episodes) -> EpisodeResults:
    """``episodes`` episodes at ``n_agents``, domain i % len(domain_list) for episode i."""
    params = episode_params(env.config, domain_list, n_agents, episodes)
    phi, lb, stats = episode_fn(key, params)  # motion; a planned policy's: its plans' too
    succ, t = metrics.success_and_time(phi, env.config.dt)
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
    Returns (rows, excluded) where excluded lists the (domain, n) pairs left out as infeasible.
    """
    rows, excluded = [], []
    fns = {m: make_episode_fn(env, p, mesh) for m, p in policies.items()}
    for n in agent_counts:
        keep, drop = feasible_domains(domain_list, n, feasibility)
        excluded += [{"domain": d.name, "agents": n} for d in drop]
        if not keep:
            continue
        k = count_key(key, n)
        results = {}
        for method, fn in fns.items():
            env_n = env
            if trim_padding and n < env.config.max_agents and not _is_controller(fns[method]):
                env_n = trimmed_env(env, n)
                fn = make_episode_fn(env_n, policies[method], mesh)
            res = run_episodes(env_n, fn, k, keep, n, episodes)
            row = summarize_episodes(method, n, res, separation)
            row["per_domain"] = per_domain_summary(keep, res)
            # the domains evaluated: with fewer episodes than domains some get none
            row["domains"] = sum(e["episodes"] > 0 for e in row["per_domain"].values())
            for name, e in row["per_domain"].items():  # how close the pair is to infeasible
                entry = (feasibility or {}).get(f"{name}:{n}")
                if entry is not None:
                    e["min_phi"] = float(entry["min_phi"])
            rows.append(row)
            results[method] = (res, row)
        if "controller" in results:
            ref, ref_row = results["controller"]
            none = dataclasses.replace(ref, success=np.zeros_like(ref.success))  # NaN, 0 episodes
            for method, (res, row) in results.items():
                row.update(paired_times(res, none if method == "controller" else ref))
                if method != "controller":
                    row.update(versus_controller(row, ref_row))
    return rows, excluded


PAPER_TIME_RATIO = 0.8  # the paper's claim: at least 20% faster than the controller


def versus_controller(row: dict, controller_row: dict) -> dict:
    """The paper's comparison on the same episodes: ``time_ratio`` (this method's mean
    convergence time over the controller's; NaN where either has no success) and
    ``meets_paper_claim`` (at least the controller's success rate, at most 0.8x its time; None
    where the success is at least the controller's but there is no ratio to compare)."""
    t, tc = row["convergence_time_mean"], controller_row["convergence_time_mean"]
    ratio = t / tc if np.isfinite(t) and np.isfinite(tc) else float("nan")
    claim = meets_bar(row, controller_row, min_success=0.0, time_ratio=PAPER_TIME_RATIO)
    if row["success_rate"] >= controller_row["success_rate"] and not np.isfinite(ratio):
        claim = None
    return {"time_ratio": ratio, "meets_paper_claim": claim}


def meets_bar(policy_row: dict, controller_row: dict, min_success=0.9, time_ratio=0.8) -> bool:
    """The issues' bar for one agent count: the policy's success rate at least the controller's
    and at least ``min_success``, and its mean convergence time at most ``time_ratio`` times the
    controller's (rows of :func:`evaluate` on the same episodes)."""
    s, c = policy_row["success_rate"], controller_row["success_rate"]
    t, tc = policy_row["convergence_time_mean"], controller_row["convergence_time_mean"]
    if not (np.isfinite(t) and np.isfinite(tc)):
        return False
    return bool(s >= c and s >= min_success and t <= time_ratio * tc)


def _num(x, fmt=".2f") -> str:
    """``x`` formatted, or "-" where there is no value (NaN: e.g. a mean time without successes)."""
    return format(x, fmt) if np.isfinite(x) else "-"


def _pct(x) -> str:
    """A rate in percent, or "-" where it does not exist."""
    return f"{100 * x:.1f}%" if np.isfinite(x) else "-"


def _span(lo, hi, fmt=".2f", scale=1.0, unit="") -> str:
    """An interval ``lo-hi`` (times ``scale``), or "-" where it does not exist."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "-"
    return f"{format(scale * lo, fmt)}-{format(scale * hi, fmt)}{unit}"


def format_table(rows) -> str:
    """Markdown table, methods side by side per agent count; "-" where a value does not exist."""
    lines = [
        "| agents | method | episodes | success | 95% CI | conv. time (s) | 95% CI "
        "| rest-to-rest bound (s) | time/bound | strict bound (s) | time/strict "
        "| paired time ratio (episodes) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        k = r.get("paired_episodes", 0)
        paired = f"{_num(r['paired_time_ratio'])} ({k})" if k else "-"
        lines.append(
            f"| {r['agents']} | {r['method']} | {r['episodes']} | {_pct(r['success_rate'])} "
            f"| {_span(r['success_ci_low'], r['success_ci_high'], '.1f', 100, '%')} "
            f"| {_num(r['convergence_time_mean'])} "
            f"| {_span(r['convergence_time_ci_low'], r['convergence_time_ci_high'])} "
            f"| {_num(r['lower_bound_mean'])} | {_num(r['lower_bound_ratio'])} "
            f"| {_num(r['strict_lower_bound_mean'])} | {_num(r['strict_lower_bound_ratio'])} "
            f"| {paired} |"
        )
    return "\n".join(lines)


_CLAIM = {True: "yes", False: "no", None: "n/a"}


def _lines_per_method(rows, field: str, head, cell) -> str:
    """One line per method whose rows carry ``field``: ``head(method)`` then ``cell(row)`` per
    agent count, comma-separated; "" if no row carries it."""
    lines = []
    for m in dict.fromkeys(r["method"] for r in rows if field in r):
        cells = [cell(r) for r in rows if r["method"] == m and field in r]
        lines.append(head(m) + ", ".join(cells))
    return "\n".join(lines)


def format_claim_lines(rows) -> str:
    """Per method compared with the controller (rows with ``meets_paper_claim``), one line: per
    agent count whether it meets the paper's claim, its success rate against the controller's
    and its time ratio; "" without a controller row."""
    ctrl = {r["agents"]: r for r in rows if r["method"] == "controller"}

    def cell(r):
        ratio = r["time_ratio"]
        return (
            f"n={r['agents']} {_CLAIM[r['meets_paper_claim']]} "
            f"({100 * r['success_rate']:.1f}% vs {100 * ctrl[r['agents']]['success_rate']:.1f}%, "
            + (f"{ratio:.2f}x)" if np.isfinite(ratio) else "no time ratio)")
        )

    head = lambda m: (
        f"{m} vs controller (at least its success, at most {PAPER_TIME_RATIO}x its mean time): "
    )
    return _lines_per_method(rows, "meets_paper_claim", head, cell)


def format_plan_line(rows) -> str:
    """One line per planned method (rows with ``plan_usable_rate``): per agent count the share
    of episodes whose layout was usable (the rest ran the wrapped policy) and the restarts drawn
    per episode; "" if no row is planned."""
    return _lines_per_method(
        rows,
        "plan_usable_rate",
        lambda m: f"{m}: usable plans (restarts drawn per episode): ",
        lambda r: (
            f"n={r['agents']} {100 * r['plan_usable_rate']:.1f}% ({r['plan_draws_mean']:.2f})"
        ),
    )


def format_motion_table(rows) -> str:
    """Markdown: the motion statistics per method and count (rows with ``min_separation_*``);
    "" if none carries them."""
    rows = [r for r in rows if "min_separation_median" in r]
    if not rows:
        return ""
    d = rows[0]["close_approach_distance"]
    lines = [
        "| agents | method | closest approach (m): median | 5th pct | min "
        f"| episodes closer than {d:g} m | path per agent (m) | mean \\|dv/dt\\| (m/s^2) "
        "| agent-time outside |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['agents']} | {r['method']} | {_num(r['min_separation_median'])} "
            f"| {_num(r['min_separation_p05'])} | {_num(r['min_separation_min'])} "
            f"| {_pct(r['close_approach_rate'])} | {_num(r['path_length_mean'], '.1f')} "
            f"| {_num(r['effort_mean'])} | {_pct(r['outside_share_mean'])} |"
        )
    return "\n".join(lines)


def format_summary(rows) -> list[str]:
    """The table, then the claim and plan lines where there are any: what eval.py prints and
    ``table.md`` starts with."""
    return [format_table(rows)] + [
        x for x in (format_claim_lines(rows), format_plan_line(rows)) if x
    ]


def format_domain_table(rows) -> str:
    """Markdown: success rate / mean convergence time per (n, domain), methods side by side,
    with the pair's estimated minimum Phi (success needs a layout with Phi < 0.15) if known."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    by = {(r["method"], r["agents"]): r.get("per_domain", {}) for r in rows}
    lines = [
        "| agents | domain | min Phi | episodes | " + " | ".join(methods) + " |",
        "|---|---|---|---|" + "---|" * len(methods),
    ]
    for n in dict.fromkeys(r["agents"] for r in rows):
        names = list(dict.fromkeys(k for m in methods for k in by.get((m, n), {})))
        for name in names:
            cells, eps, mphi = [], "", "-"
            for m in methods:
                e = by.get((m, n), {}).get(name)
                if e is None:
                    cells.append("-")
                    continue
                eps = str(e["episodes"])
                if "min_phi" in e:
                    mphi = f"{e['min_phi']:.3f}"
                t = e["convergence_time_mean"]
                cells.append(f"{_pct(e['success_rate'])} / " + (f"{t:.2f} s" if t == t else "-"))
            lines.append(f"| {n} | {name} | {mphi} | {eps} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _json_ready(x):
    """NumPy scalars as Python numbers and NaN (no value: e.g. the mean time of a method
    without successes) as null, so that the files are standard JSON."""
    if isinstance(x, dict):
        return {k: _json_ready(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_ready(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def format_excluded(excluded) -> str:
    """One line naming the (domain, n) pairs left out for want of an l_d-subcover, or ""."""
    if not excluded:
        return ""
    pairs = ", ".join(f"{e['domain']}:{e['agents']}" for e in excluded)
    return f"excluded (no l_d-subcover at that n): {pairs}"


def write_results(rows, excluded, out_json=None, out_dir=None, extra=None, notes=()):
    """``results.json`` / ``--json`` (rows, excluded pairs, extra; NaN written as null),
    ``table.md`` (``notes``, lines of text, above the table; the excluded pairs below it) and
    ``results.csv`` (NaN written as nan). Every file is attempted: one that cannot be written
    does not keep the others from being written; then an OSError names the ones that failed."""
    payload = _json_ready({"rows": rows, "excluded": excluded, **(extra or {})})

    def table(f):
        f.write("\n\n".join([*notes, *format_summary(rows)]) + "\n")
        motion = format_motion_table(rows)
        if motion:
            f.write("\nMotion, over all episodes (beyond the paper):\n\n" + motion + "\n")
        if any("per_domain" in r for r in rows):
            f.write("\nPer domain (success / mean convergence time):\n\n")
            f.write(format_domain_table(rows) + "\n")
        if excluded:
            f.write("\n" + format_excluded(excluded) + "\n")

    def csv(f):
        # columns: every row's scalar fields (a planned method's rows carry plan_* as well)
        keys = list(dict.fromkeys(k for r in rows for k in r if not isinstance(r[k], dict)))
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(str(r.get(k, "nan")) for k in keys) + "\n")

    as_json = lambda f: json.dump(payload, f, indent=1, allow_nan=False)
    files = []
    if out_dir:
        files += [
            (os.path.join(out_dir, name), w)
            for name, w in (("table.md", table), ("results.json", as_json), ("results.csv", csv))
        ]
    if out_json:
        files.append((out_json, as_json))
    failed = {}  # path -> why
    for path, write in files:
        try:
            d = os.path.dirname(path)
            if d:
                os.makedirs(d, exist_ok=True)
            with open(path, "w") as f:
                write(f)
        except OSError as e:
            failed[path] = e.strerror or str(e)
    if failed:
        written = [p for p, _ in files if p not in failed]
        raise OSError(
            "could not write "
            + "; ".join(f"{p} ({why})" for p, why in failed.items())
            + (f" (written: {', '.join(written)})" if written else "")
        )
