"""Command-line evaluation (``python eval.py``), shared by ``train.py``'s final table.

``--policy A,B,...`` (or a run directory trained with ``--seeds K``) evaluates several policies on
the same episodes and adds a table of the mean and spread across them. ``--devices N`` splits the
episodes over N devices (same results); multi-host launches as for ``train.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import os
import re
import sys
import time

import jax
import numpy as np

from jaxcover import checkpoint as ckpt
from jaxcover import domains as D
from jaxcover import evaluation as EV
from jaxcover import parallel, planner, subcover
from jaxcover import robustness as R
from jaxcover import safety as S
from jaxcover.config import LayoutConfig, PlannerConfig, parse_settings
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig, own_width
from jaxcover.layout import PlannedPolicy, actor_policy

_POLICIES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "policies")
# python eval.py's default: the actor that reads its layout target (configs/plan_obs.yaml)
SHIPPED_POLICY = os.path.join(_POLICIES, "shipped.msgpack")
# the residual actor cloned from the planner expert (configs/planner.yaml; no layout input)
RESIDUAL_POLICY = os.path.join(_POLICIES, "residual.msgpack")
# the paper's pipeline, BC from the controller then MAPPO (configs/mappo.yaml)
MAPPO_POLICY = os.path.join(_POLICIES, "mappo.msgpack")
# python eval.py's columns beside the controller: (method name, policy file); the name says
# how each was trained
DEFAULT_COLUMNS = (
    ("MAPPO (BC + PPO)", MAPPO_POLICY),
    ("layout actor (BC + DAgger)", SHIPPED_POLICY),
)
# EnvConfig fields that shape only the reward: policies trained with different rewards are
# evaluated on one environment
_REWARD_FIELDS = ("reward", "outside_penalty", "inside_scale")


def feasibility_table(domain_list, agent_counts):
    """{"domain:n": {"min_phi": x, "feasible": bool}}: the shipped table of the built-in
    domains, the user cache, and a fresh estimate (:mod:`jaxcover.subcover`) for the rest.
    It depends on the polygons and counts only (Phi has no environment settings)."""
    table = subcover.load_or_compute_table(
        domain_list,
        agent_counts,
        subcover.user_cache_path(),
        write=parallel.is_main_process(),  # one writer on multi-host runs
    )
    return {
        f"{name}:{n}": {"min_phi": e.min_phi, "feasible": bool(e.feasible)}
        for (name, n), e in table.items()
    }


def evaluate_methods(
    policies: dict,
    env_cfg: EnvConfig,
    domain_spec="train",
    agents=(5, 6, 7, 8, 9),
    episodes=1000,
    seed=0,
    check_feasible=True,
    mesh=None,
    separation=EV.CLOSE_APPROACH,
):
    env = CoverageEnv(env_cfg)
    domain_list = D.load_domains(domain_spec)
    feas = feasibility_table(domain_list, agents) if check_feasible else None
    key = jax.random.PRNGKey(seed)
    return EV.evaluate(
        env, policies, domain_list, agents, episodes, key, feas, mesh=mesh, separation=separation
    )


# eval.py --controller presets: the calibrated defaults, and eqn:fi with unit gains on both
# potentials (the paper's law; c = 0.5, the best unit-gain damping of the calibration).
CONTROLLER_PRESETS = {"calibrated": {}, "paper": {"c": 0.5, "a_h": 1.0, "a_i": 1.0}}
_CONTROLLER_KEYS = ("c", "a_h", "a_i", "noise")


def parse_controller(spec: str) -> ControllerConfig:
    """``eval.py --controller``: a preset (``calibrated``, ``paper``) or ``NAME=VALUE,...`` over
    :class:`ControllerConfig`'s gains (``c``, ``a_h``, ``a_i``, ``noise``), e.g.
    ``c=0.5,a_h=1,a_i=1``. Gains not named keep the calibrated defaults."""
    spec = spec.strip()
    if spec in CONTROLLER_PRESETS:
        kw = dict(CONTROLLER_PRESETS[spec])
    else:
        try:
            kw = parse_settings(spec, dict.fromkeys(_CONTROLLER_KEYS, float), "controller")
        except ValueError as e:
            raise ValueError(f"{e}; or a preset: {', '.join(CONTROLLER_PRESETS)}") from None
        if not kw:
            raise ValueError(f"empty: a preset ({', '.join(CONTROLLER_PRESETS)}) or NAME=VALUE")
        bad = [k for k, v in kw.items() if not (np.isfinite(v) and v >= 0)]
        if bad:
            raise ValueError(f"controller setting {bad[0]} must be finite and >= 0")
    if kw.get("c", 1.0) <= 0:
        raise ValueError("the damping c must be > 0 (eqn:fi)")
    return ControllerConfig(**kw)


def load_policy_for_eval(path: str):
    """(policy fn, TrainConfig) for a policy file or run directory; an ``obs_plan`` actor plans
    its layouts with the file's ``layout`` section."""
    params, cfg, _ = ckpt.load_policy(path)
    policy = actor_policy(cfg.network, params, ctrl_cfg=cfg.controller, layout_cfg=cfg.layout)
    return policy, cfg


def narrowed(policy, width: int):
    """``policy`` reading only the first ``width`` columns of s^i: an actor trained without the
    range sensor (``env.obs_rays``) run in an environment that has it (the sensor's readings
    are appended after the paper's 8 features)."""

    def run(key, obs, params, *args, **kw):
        return policy(key, obs.replace(own=obs.own[..., :width]), params, *args, **kw)

    if hasattr(policy, "init_plan"):  # a planned actor plans from the state, not from s^i
        run.init_plan = policy.init_plan
    return run


def load_columns(columns):
    """The default table's methods: {name: policy} for each (name, file) of ``columns``, run in
    the widest of their environments, and that environment's (EnvConfig, ControllerConfig).
    Their environments may differ in the reward and the range sensor only, and their
    controllers not at all."""
    loaded = [(name, path, *load_policy_for_eval(path)) for name, path in columns]
    strip = lambda e: dataclasses.replace(  # noqa: E731
        e, obs_rays=0, **{f: getattr(EnvConfig(), f) for f in _REWARD_FIELDS}
    )
    _, wide_path, _, wide = max(loaded, key=lambda x: x[3].env.obs_rays)
    for name, path, _, c in loaded:
        if strip(c.env) != strip(wide.env) or c.controller != wide.controller:
            raise ValueError(
                f"{path!r} ({name}) was trained with other env/controller settings than "
                f"{wide_path!r}; evaluate it with --policy"
            )
    pols = {}
    for name, _, pol, c in loaded:
        width = own_width(c.env)
        pols[name] = pol if width == own_width(wide.env) else narrowed(pol, width)
    return pols, wide.env, wide.controller


def with_layout(pols: dict, cfg: LayoutConfig) -> dict:
    """``pols`` with every method but the controller run on a per-episode Lloyd layout
    (:class:`jaxcover.layout.PlannedPolicy`, mode ``switch``, settings ``cfg``). When the
    controller is the only method (``--policy controller``), a "policy" row is added: the
    controller on the layout."""
    if set(pols) == {"controller"}:
        return {"policy": PlannedPolicy("switch", cfg, policy=pols["controller"]), **pols}
    wrap = lambda pol: PlannedPolicy("switch", cfg, policy=pol)
    return {m: pol if m == "controller" else wrap(pol) for m, pol in pols.items()}


def evaluate_policy_file(
    path, episodes=1000, agents=None, domains=None, out_dir=None, out_json=None, mesh=None
):
    policy, cfg = load_policy_for_eval(path)
    agents = tuple(agents or cfg.eval.agents)
    pols = {"policy": policy, "controller": make_controller_policy(cfg.controller)}
    rows, excluded = evaluate_methods(
        pols, cfg.env, domains or cfg.eval.domains, agents, episodes, mesh=mesh
    )
    EV.write_results(rows, excluded, out_json=out_json, out_dir=out_dir)
    return rows, excluded


def _seed_index(path: str) -> int:
    m = re.search(r"policy_seed(\d+)\.msgpack$", os.path.basename(path))
    return int(m.group(1)) if m else 0


def expand_policy_paths(spec: str) -> list[str]:
    """Policy files for ``--policy``: comma-separated files and run directories.

    A run directory stands for all its seeds (``policy.msgpack``, ``policy_seed1.msgpack``, ...).
    """
    paths = []
    for item in (x.strip() for x in spec.split(",")):
        if not item:
            continue
        if os.path.isdir(item):
            found = glob.glob(os.path.join(item, "policy.msgpack"))
            found += glob.glob(os.path.join(item, "policy_seed*.msgpack"))
            if not found:
                raise ValueError(f"no policy.msgpack or policy_seed*.msgpack in {item!r}")
            paths += sorted(found, key=_seed_index)
        else:
            paths.append(item)
    if not paths:
        raise ValueError(f"--policy {spec!r} names no policy")
    real = [os.path.realpath(p) for p in paths]
    dup = sorted({p for p, r in zip(paths, real, strict=True) if real.count(r) > 1})
    if dup:  # it would count as two policies in the mean and spread across them
        raise ValueError(f"--policy names {', '.join(dup)} more than once")
    return paths


_RESERVED_LABELS = ("controller", "planner")  # method names of the baseline rows


def policy_labels(paths) -> list[str]:
    """Short unique method names: the file stem, with its directory when stems repeat or
    when the stem is a baseline's name (a file ``controller.msgpack`` is not the controller)."""
    stems = [os.path.splitext(os.path.basename(p))[0] for p in paths]
    labels = [
        f"{os.path.basename(os.path.dirname(os.path.abspath(p)))}/{s}"
        if stems.count(s) > 1 or s in _RESERVED_LABELS
        else s
        for p, s in zip(paths, stems, strict=True)
    ]
    if len(set(labels)) < len(labels):
        labels = [f"{s}#{i}" for i, s in enumerate(labels)]
    return labels


def _mean_sd(values):
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if v.size == 0:
        return float("nan"), float("nan"), 0
    sd = float(np.std(v, ddof=1)) if v.size > 1 else 0.0
    return float(np.mean(v)), sd, int(v.size)


def summarize_across_seeds(rows, labels) -> list[dict]:
    """Per agent count: mean, sample sd, min and max over the policies ``labels``."""
    out = []
    for n in sorted({r["agents"] for r in rows}):
        sel = [r for r in rows if r["agents"] == n and r["method"] in labels]
        if not sel:
            continue
        succ = [r["success_rate"] for r in sel]
        s_mean, s_sd, _ = _mean_sd(succ)
        t_mean, t_sd, t_n = _mean_sd([r["convergence_time_mean"] for r in sel])
        p_mean, p_sd, _ = _mean_sd([r["final_phi_median"] for r in sel])
        r_mean, r_sd, _ = _mean_sd([r.get("paired_time_ratio", float("nan")) for r in sel])
        out.append(
            {
                "agents": n,
                "policies": len(sel),
                "episodes": sel[0]["episodes"],
                "success_rate_mean": s_mean,
                "success_rate_sd": s_sd,
                "success_rate_min": float(min(succ)),
                "success_rate_max": float(max(succ)),
                "convergence_time_mean": t_mean,
                "convergence_time_sd": t_sd,
                "convergence_time_policies": t_n,
                "final_phi_median_mean": p_mean,
                "final_phi_median_sd": p_sd,
                "paired_time_ratio_mean": r_mean,  # against the controller, episodes both solve
                "paired_time_ratio_sd": r_sd,
            }
        )
    return out


def _pm(mean, sd, fmt=".2f") -> str:
    """``mean ± sd``, or "-" where no policy has the value (e.g. none converged)."""
    return f"{format(mean, fmt)} ± {format(sd, fmt)}" if np.isfinite(mean) else "-"


def format_seed_table(summary, controller_rows=()) -> str:
    """Markdown: per agent count, the policies' mean ± sd, min-max and the controller's success."""
    ctrl = {r["agents"]: r for r in controller_rows}
    lines = [
        "| agents | policies | episodes each | success mean ± sd | success min-max "
        "| conv. time (s) mean ± sd | paired time ratio mean ± sd | final Phi median, mean ± sd "
        "| controller success |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        c = ctrl.get(r["agents"])
        c_txt = "-" if c is None else f"{100 * c['success_rate']:.1f}%"
        lines.append(
            f"| {r['agents']} | {r['policies']} | {r['episodes']} "
            f"| {100 * r['success_rate_mean']:.1f}% ± {100 * r['success_rate_sd']:.1f} "
            f"| {100 * r['success_rate_min']:.1f}-{100 * r['success_rate_max']:.1f}% "
            f"| {_pm(r['convergence_time_mean'], r['convergence_time_sd'])} "
            f"| {_pm(r['paired_time_ratio_mean'], r['paired_time_ratio_sd'])} "
            f"| {_pm(r['final_phi_median_mean'], r['final_phi_median_sd'], '.3f')} "
            f"| {c_txt} |"
        )
    return "\n".join(lines)


def _agents(s: str):
    parts = [x.strip() for x in s.split(",")]
    try:
        if "" in parts:
            raise ValueError
        out = tuple(int(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--agents must be comma-separated integers, got {s!r}"
        ) from None
    if min(out) < 2:
        raise argparse.ArgumentTypeError(f"--agents needs counts >= 2, got {s!r}")
    dup = sorted({n for n in out if out.count(n) > 1})
    if dup:
        raise argparse.ArgumentTypeError(f"--agents lists {dup} more than once: {s!r}")
    return out


def _seed(text: str) -> int:
    """An episode seed: a whole number in [0, 2^32) (a PRNGKey keeps 32 bits; larger seeds
    would repeat smaller ones)."""
    try:
        seed = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if not 0 <= seed < 2**32:
        raise argparse.ArgumentTypeError(f"must be in 0..{2**32 - 1}, got {seed}")
    return seed


def _check_outputs(out_dir: str, out_json: str | None) -> None:
    """Fail before the evaluation, not after it, if the results cannot be written."""
    ckpt.check_creatable("--out", out_dir, directory=True)
    if out_json is not None:
        ckpt.check_creatable("--json", out_json, directory=False)


def planner_pairs(env_cfg, domains, agents, figures=False):
    """The (domain, n) pairs the planner expert needs targets for: every pair evaluated, and
    with ``figures`` the figures' episodes too (without targets it acts as the controller)."""
    pairs = [(d, n) for d in D.load_domains(domains) for n in agents]
    if figures:
        from jaxcover.plots import figure_cases

        have = {(d.name, n) for d, n in pairs}
        for d, n in figure_cases(env_cfg, domains).values():
            if (d.name, n) not in have:
                have.add((d.name, n))
                pairs.append((d, n))
    return pairs


def _planner_policy(env_cfg, ctrl_cfg, domains, agents, figures=False):
    """The planner expert with targets for :func:`planner_pairs`."""
    pairs = planner_pairs(env_cfg, domains, agents, figures)
    print(f"planner: minimum-Phi targets for {len(pairs)} (domain, agents) pairs ...", flush=True)
    cfg = PlannerConfig()
    table = planner.make_target_table(pairs, env_cfg.max_agents, cfg.seed)
    return planner.make_planner_policy(table, cfg, ctrl_cfg)


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="eval.py",
        description="Evaluate a policy beside the classical controller (paper Table 1 protocol) "
        "and draw the paper's figures. With no arguments: the shipped policy.",
    )
    ap.add_argument(
        "--policy",
        default=None,
        help="policy file, run directory (all its seeds), comma-separated list of these, or "
        "'controller', or 'planner' (the planner expert of jaxcover.planner, beside the "
        "controller; its targets are computed first, about 1 s per pair) "
        "(default: the shipped policy, or the controller if none is shipped). "
        "Several policies: per-policy rows plus mean and spread across them",
    )
    ap.add_argument(
        "--episodes", type=int, default=1000, help="episodes per agent count (default: 1000)"
    )
    ap.add_argument(
        "--agents",
        type=_agents,
        default=(5, 6, 7, 8, 9),
        help="comma-separated agent counts (default: 5,6,7,8,9)",
    )
    ap.add_argument(
        "--domains",
        default="train",
        help="train, heldout, heldout_large (100 unseen polygons), regular, square, ..., "
        "random:START-STOP, or FILE.json",
    )
    ap.add_argument(
        "--out", default="eval_out", help="directory for table.md, results.{json,csv}, figures"
    )
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--no-figures", action="store_true", help="write the tables only")
    ap.add_argument(
        "--no-feasibility", action="store_true", help="evaluate on all domains at every n"
    )
    ap.add_argument(
        "--seed",
        type=_seed,
        default=0,
        help="seed of the episodes' start lines, the same for every method",
    )
    ap.add_argument(
        "--controller",
        default=None,
        metavar="PRESET|NAME=VALUE,...",
        help="gains of the classical controller column (eqn:fi): 'calibrated' (c=2, a_h=8, "
        "a_i=8), 'paper' (unit gains on both potentials, c=0.5), or e.g. 'c=0.5,a_h=1,a_i=1' "
        "(default: the policy's training config's gains; calibrated for the shipped policy "
        "and the controller). A residual actor keeps the base it was trained with",
    )
    ap.add_argument(
        "--layout",
        choices=("switch",),
        default=None,
        help="plan each episode's Lloyd layout from its start line (jaxcover.layout; no "
        "per-pair search, any n) and, where it is below Phi = 0.15, track it instead of the "
        "policy's action (also for --policy controller); the planner settings are the policy "
        "file's layout section (the defaults for --policy controller)",
    )
    ap.add_argument(
        "--noise",
        default="",
        metavar="pos=S,vel=S,act=S",
        help="run every method (the controller too) under white Gaussian noise "
        "(jaxcover.robustness): stds of the measured positions (m) and velocities (m/s) that "
        "the observation is computed from, and of a disturbance on the commanded "
        "acceleration (m/s^2); e.g. 'pos=0.1,act=0.5'. The environment and Phi stay exact; "
        "with --layout the plan is made from the exact start line; all stds 0 (the default) "
        "runs the methods unwrapped",
    )
    ap.add_argument(
        "--avoid",
        default="",
        metavar="D",
        help="run every method (the controller too) with a separation layer "
        "(jaxcover.safety): as two agents close in on D m plus the gap they need to stop, "
        "an override away from each other takes over from the method's action; e.g. '0.5'. "
        "Applied inside --noise, so it acts on the measured states",
    )
    ap.add_argument(
        "--separation",
        type=float,
        default=EV.CLOSE_APPROACH,
        metavar="D",
        help="the motion table's close-approach distance: the share of episodes in which two "
        f"agents come closer than D m at some step (default {EV.CLOSE_APPROACH:g})",
    )
    ap.add_argument(
        "--devices",
        type=int,
        default=None,
        metavar="N",
        help="split the episodes over N devices (default: all visible; same results)",
    )
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error("--episodes must be >= 1")
    if not (a.separation > 0 and np.isfinite(a.separation)):
        ap.error(f"--separation must be a finite distance > 0 (m), got {a.separation:g}")
    try:
        _check_outputs(a.out, a.json)
    except ValueError as e:
        sys.exit(f"error: {e}")
    try:
        parallel.maybe_initialize_distributed()  # before any device is touched
    except ValueError as e:
        sys.exit(f"error: {e}")
    main_proc = parallel.is_main_process()
    try:
        mesh = parallel.make_mesh(a.devices)
    except ValueError as e:
        sys.exit(f"error: {e}")

    policy_path = a.policy
    columns = None  # the default table: the controller beside every shipped method
    if policy_path is None:
        columns = [(m, p) for m, p in DEFAULT_COLUMNS if os.path.exists(p)]
        if len(columns) < 2:
            columns = None
            policy_path = SHIPPED_POLICY if os.path.exists(SHIPPED_POLICY) else "controller"
        else:
            policy_path = ",".join(p for _, p in columns)
            if a.layout is not None:
                sys.exit("error: --layout applies to one policy: name it with --policy")
    labels, paths, fig_pols = [], [], None
    if a.layout is not None and policy_path == "planner":
        sys.exit("error: --layout applies to a trained policy or the controller, not the planner")
    lcfg = LayoutConfig()  # --layout's settings: the policy file's layout section, if any
    try:
        noise = R.parse_noise(a.noise)
    except ValueError as e:
        sys.exit(f"error: --noise: {e}")
    try:
        avoid = S.parse_avoid(a.avoid) if a.avoid else S.AvoidConfig()
    except ValueError as e:
        sys.exit(f"error: --{e}")
    try:
        baseline = None if a.controller is None else parse_controller(a.controller)
    except ValueError as e:
        sys.exit(f"error: --controller: {e}")
    try:
        if columns is not None:
            pols, env_cfg, ctrl_cfg = load_columns(columns)
            controller = make_controller_policy(ctrl_cfg)
            fig_pols = {"policy": pols[columns[-1][0]], "controller": controller}
            pols = {"controller": controller, **pols}
        elif policy_path == "controller":
            env_cfg, ctrl_cfg = EnvConfig(), ControllerConfig()
            pols = {"controller": make_controller_policy(ctrl_cfg)}
        elif policy_path == "planner":
            env_cfg, ctrl_cfg = EnvConfig(), ControllerConfig()
            pols = {
                "planner": _planner_policy(
                    env_cfg, ctrl_cfg, a.domains, a.agents, figures=not a.no_figures
                ),
                "controller": make_controller_policy(ctrl_cfg),
            }
        else:
            paths = expand_policy_paths(policy_path)
            loaded = [load_policy_for_eval(p) for p in paths]
            for p, (_, c) in zip(paths, loaded, strict=True):
                if a.layout is not None and c.network.obs_plan:
                    raise ValueError(
                        f"--layout: {p!r} plans its own layout (network.obs_plan); evaluate it "
                        "without --layout"
                    )
            cfg = loaded[0][1]
            for p, (_, c) in zip(paths[1:], loaded[1:], strict=True):
                if (c.env, c.controller) != (cfg.env, cfg.controller):
                    raise ValueError(
                        f"{p!r} was trained with other env/controller settings than "
                        f"{paths[0]!r}; evaluate them separately"
                    )
                if a.layout is not None and c.layout != cfg.layout:
                    raise ValueError(
                        f"--layout: {p!r} has other layout settings than {paths[0]!r}; "
                        "evaluate them separately"
                    )
            env_cfg, ctrl_cfg, lcfg = cfg.env, cfg.controller, cfg.layout
            controller = make_controller_policy(ctrl_cfg)
            if len(paths) == 1:
                pols = {"policy": loaded[0][0], "controller": controller}
            else:
                labels = policy_labels(paths)
                pols = {lab: pol for lab, (pol, _) in zip(labels, loaded, strict=True)}
                pols["controller"] = controller
                fig_pols = {"policy": loaded[0][0], "controller": controller}
        if baseline is not None:  # the baseline column's gains; a residual base keeps its own
            ctrl_cfg = dataclasses.replace(baseline, obs_direction=env_cfg.obs_direction)
            pols["controller"] = make_controller_policy(ctrl_cfg)
            if fig_pols is not None:
                fig_pols["controller"] = pols["controller"]
        if a.layout is not None:
            pols = with_layout(pols, lcfg)
            fig_pols = None if fig_pols is None else with_layout(fig_pols, lcfg)
        if avoid:
            safe = lambda d: S.avoiding_policies(d, avoid, env_cfg.dt)
            pols, fig_pols = safe(pols), (None if fig_pols is None else safe(fig_pols))
        if noise:
            noisy = lambda d: R.noisy_policies(CoverageEnv(env_cfg), d, noise)
            pols, fig_pols = noisy(pols), (None if fig_pols is None else noisy(fig_pols))
        D.load_domains(a.domains)
    except ValueError as e:
        sys.exit(f"error: {e}")
    if max(a.agents) > env_cfg.max_agents:
        sys.exit(
            f"error: wrong agent count {max(a.agents)}: this policy supports at most "
            f"max_agents={env_cfg.max_agents}"
        )
    t0 = time.perf_counter()
    rows, excluded = evaluate_methods(
        pols,
        env_cfg,
        a.domains,
        a.agents,
        a.episodes,
        a.seed,
        check_feasible=not a.no_feasibility,
        mesh=mesh,
        separation=a.separation,
    )
    wall = time.perf_counter() - t0
    if not rows:
        sys.exit(
            f"error: no (domain, n) pair of --domains {a.domains} admits an l_d-subcover at "
            f"--agents {','.join(map(str, a.agents))}; excluded: "
            + ", ".join(f"{e['domain']}:{e['agents']}" for e in excluded)
            + " (--no-feasibility evaluates them anyway)"
        )
    if not main_proc:  # other hosts helped compute; process 0 reports
        return
    extra = {
        "policy": policy_path,
        "domains": a.domains,
        "seed": a.seed,
        "feasibility": not a.no_feasibility,
        "controller": {k: getattr(ctrl_cfg, k) for k in _CONTROLLER_KEYS},
        "eval_seconds": wall,
    }
    if a.layout is not None:
        extra["layout"] = a.layout
        extra["layout_config"] = dataclasses.asdict(lcfg)
    if noise:
        extra["noise"] = dataclasses.asdict(noise)
    if avoid:
        extra["avoid"] = dataclasses.asdict(avoid)
    extra["devices"] = parallel.mesh_size(mesh)
    summary = None
    if labels:
        summary = summarize_across_seeds(rows, labels)
        extra.update(policies=dict(zip(labels, paths, strict=True)), across_policies=summary)
    notes = [f"Every method with {avoid.describe()} (jaxcover.safety)."] if avoid else []
    if baseline is not None:
        gains = ", ".join(f"{k}={getattr(ctrl_cfg, k):g}" for k in _CONTROLLER_KEYS)
        notes.append(f"The controller column runs eqn:fi with {gains} (--controller).")
    if noise:
        notes.append(f"Every method under {noise.describe()} (jaxcover.robustness).")
    try:  # every file is attempted; the tables are printed below either way
        EV.write_results(rows, excluded, out_json=a.json, out_dir=a.out, extra=extra, notes=notes)
        write_error = None
    except OSError as e:
        write_error = e
    print("\n".join(notes + EV.format_summary(rows)))
    print("\nmotion, over all episodes (beyond the paper):\n" + EV.format_motion_table(rows))
    across = os.path.join(a.out, "across_policies.md")
    if summary is None and os.path.exists(across):
        os.remove(across)  # an earlier multi-policy run's, not these results'
    if summary is not None:
        ctrl_rows = [r for r in rows if r["method"] == "controller"]
        table = format_seed_table(summary, ctrl_rows)
        with open(across, "w") as f:
            f.write(table + "\n")
        print(f"\nacross {len(labels)} policies ({', '.join(labels)}):")
        print(table)
    if excluded:
        print(EV.format_excluded(excluded))
    for n, r in {r["agents"]: r for r in rows if "per_domain" in r}.items():
        none = [k for k, e in r["per_domain"].items() if not e["episodes"]]
        if none:  # every method gets the same episodes
            print(
                f"warning: n={n}: {r['episodes']} episodes over {len(r['per_domain'])} "
                f"domains, none on {', '.join(none)} (raise --episodes)"
            )
    if write_error is not None:
        sys.exit(f"error: {write_error}")
    print(f"evaluation: {wall:.1f}s; results in {a.out}/")
    if not a.no_figures:
        try:
            from jaxcover import plots
        except ImportError:
            return
        plots.make_all_figures(
            a.out,
            env_cfg,
            ctrl_cfg,
            pols=fig_pols or pols,
            domain_spec=a.domains,
            seed=a.seed,
            separation=avoid.distance or a.separation,
        )
        note = f" (first policy: {paths[0]})" if fig_pols and paths else ""
        if columns is not None:
            note = f" (policy: {columns[-1][0]}, {columns[-1][1]})"
        print(f"figures written to {a.out}/{note}")
