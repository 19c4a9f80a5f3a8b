"""The methods an evaluation compares: policy files and run directories, the default columns,
the controller column's gains, the planner expert, and Lloyd layouts around any of them; and
:func:`evaluate_methods`, the Table 1 protocol over them (:mod:`jaxcover.evaluation`).
"""

from __future__ import annotations

import dataclasses
import glob
import os
import re

import jax
import numpy as np

from jaxcover import checkpoint as ckpt
from jaxcover import domains as D
from jaxcover import evaluation as EV
from jaxcover import parallel, planner, subcover
from jaxcover.config import LayoutConfig, PlannerConfig, parse_settings
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig, own_width
from jaxcover.figures import figure_cases
from jaxcover.layout import PlannedPolicy, actor_policy
from jaxcover.metrics import CLOSE_APPROACH
from jaxcover.report import write_results

_POLICIES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "policies")
# python eval.py's default: the actor that reads its layout target (configs/plan_obs.yaml)
SHIPPED_POLICY = os.path.join(_POLICIES, "shipped.msgpack")
# the residual actor cloned from the planner expert (configs/planner.yaml; no layout input)
RESIDUAL_POLICY = os.path.join(_POLICIES, "residual.msgpack")
# the paper's pipeline, BC from the controller then MAPPO (configs/mappo.yaml)
MAPPO_POLICY = os.path.join(_POLICIES, "mappo.msgpack")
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
    separation=CLOSE_APPROACH,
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
CONTROLLER_KEYS = ("c", "a_h", "a_i", "noise")


def parse_controller(spec: str) -> ControllerConfig:
    """``eval.py --controller``: a preset (``calibrated``, ``paper``) or ``NAME=VALUE,...`` over
    :class:`ControllerConfig`'s gains (``c``, ``a_h``, ``a_i``, ``noise``), e.g.
    ``c=0.5,a_h=1,a_i=1``. Gains not named keep the calibrated defaults."""
    spec = spec.strip()
    if spec in CONTROLLER_PRESETS:
        kw = dict(CONTROLLER_PRESETS[spec])
    else:
        try:
            kw = parse_settings(spec, dict.fromkeys(CONTROLLER_KEYS, float), "controller")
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
    policy = actor_policy(
        cfg.network, params, ctrl_cfg=cfg.controller, layout_cfg=cfg.layout, flat_vmap=True
    )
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


def gains_text(cfg: ControllerConfig) -> str:
    """``c=0.5, a_h=1, a_i=1, noise=0``: a controller's settings as eval.py prints them."""
    return ", ".join(f"{k}={getattr(cfg, k):g}" for k in CONTROLLER_KEYS)


def controller_name(cfg: ControllerConfig) -> str:
    """A controller column's method name: ``controller`` for the calibrated gains,
    ``controller (paper gains)`` for the unit-gain preset, else the gains."""
    for name, preset in CONTROLLER_PRESETS.items():
        if cfg == ControllerConfig(**preset):
            return "controller" if name == "calibrated" else f"controller ({name} gains)"
    return f"controller ({gains_text(cfg)})"


def load_columns(columns):
    """The default table's methods: {name: policy} for each (name, file) of ``columns``, run in
    the widest of their environments, and that environment's (EnvConfig, ControllerConfig).
    Their environments may differ in the reward and the range sensor only. A residual column
    built on other controller gains than that environment's is preceded by its base
    controller's column (:func:`controller_name`)."""
    loaded = [(name, path, *load_policy_for_eval(path)) for name, path in columns]
    strip = lambda e: dataclasses.replace(  # noqa: E731
        e, obs_rays=0, **{f: getattr(EnvConfig(), f) for f in _REWARD_FIELDS}
    )
    _, wide_path, _, wide = max(loaded, key=lambda x: x[3].env.obs_rays)
    pols = {}
    for name, path, pol, c in loaded:
        if strip(c.env) != strip(wide.env):
            raise ValueError(
                f"{path!r} ({name}) was trained with other env settings than "
                f"{wide_path!r}; evaluate it with --policy"
            )
        if c.controller != wide.controller:
            pols[controller_name(c.controller)] = make_controller_policy(c.controller)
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
    """A policy file beside the controller of its config (train.py's final table): the rows
    and excluded pairs of :func:`evaluate_methods`, also written to ``out_dir`` / ``out_json``
    (:func:`jaxcover.report.write_results`). Agents and domains default to the config's."""
    policy, cfg = load_policy_for_eval(path)
    agents = tuple(agents or cfg.eval.agents)
    pols = {"policy": policy, "controller": make_controller_policy(cfg.controller)}
    rows, excluded = evaluate_methods(
        pols, cfg.env, domains or cfg.eval.domains, agents, episodes, mesh=mesh
    )
    write_results(rows, excluded, out_json=out_json, out_dir=out_dir)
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


def planner_pairs(env_cfg, domains, agents, figures=False):
    """The (domain, n) pairs the planner expert needs targets for: every pair evaluated, and
    with ``figures`` the figures' episodes too (without targets it acts as the controller)."""
    pairs = [(d, n) for d in D.load_domains(domains) for n in agents]
    if figures:
        have = {(d.name, n) for d, n in pairs}
        for d, n in figure_cases(env_cfg, domains).values():
            if (d.name, n) not in have:
                have.add((d.name, n))
                pairs.append((d, n))
    return pairs


def planner_policy(env_cfg, ctrl_cfg, domains, agents, figures=False):
    """The planner expert with targets for :func:`planner_pairs`."""
    pairs = planner_pairs(env_cfg, domains, agents, figures)
    print(f"planner: minimum-Phi targets for {len(pairs)} (domain, agents) pairs ...", flush=True)
    cfg = PlannerConfig()
    table = planner.make_target_table(pairs, env_cfg.max_agents, cfg.seed)
    return planner.make_planner_policy(table, cfg, ctrl_cfg)
