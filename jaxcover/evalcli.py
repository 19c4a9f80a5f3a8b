"""Command-line evaluation (``python eval.py``), shared by ``train.py``'s final table.

``--policy A,B,...`` (or a run directory trained with ``--seeds K``) evaluates several policies on
the same episodes and adds a table of the mean and spread across them. ``--devices N`` splits the
episodes over N devices (same results); multi-host launches as for ``train.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import sys
import threading
import time

import jax
import numpy as np

from jaxcover import checkpoint as ckpt
from jaxcover import domains as D
from jaxcover import figures, parallel
from jaxcover import robustness as R
from jaxcover import safety as S
from jaxcover.config import LayoutConfig
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.methods import (  # noqa: F401  (also re-exported: the library part of eval.py)
    CONTROLLER_KEYS,
    CONTROLLER_PRESETS,
    MAPPO_POLICY,
    RESIDUAL_POLICY,
    SHIPPED_POLICY,
    evaluate_methods,
    evaluate_policy_file,
    expand_policy_paths,
    feasibility_table,
    gains_text,
    load_columns,
    load_policy_for_eval,
    narrowed,
    parse_controller,
    planner_pairs,
    planner_policy,
    policy_labels,
    with_layout,
)
from jaxcover.metrics import CLOSE_APPROACH
from jaxcover.report import (
    format_excluded,
    format_motion_table,
    format_seed_table,
    format_summary,
    summarize_across_seeds,
    write_results,
)

# python eval.py's columns beside the controller: (method name, policy file); the name says
# how each was trained
DEFAULT_COLUMNS = (
    ("MAPPO (BC + PPO)", MAPPO_POLICY),
    ("layout actor (BC + DAgger)", SHIPPED_POLICY),
)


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


def _figures_beside(make):
    """Start ``make()`` (the figures: their rollouts, then matplotlib) beside the evaluation,
    in a daemon thread where there is one process (several processes start their programs in
    the same order: there it runs when called). Returns ``wait()`` -> its result (or raises
    its error)."""
    if jax.process_count() > 1:
        return make
    out = {}

    def run():
        try:
            out["result"] = make()
        except BaseException as e:  # re-raised by wait()
            out["error"] = e

    thread = threading.Thread(target=run, name="figures", daemon=True)
    thread.start()

    def wait():
        thread.join()
        if "error" in out:
            raise out["error"]
        return out["result"]

    return wait


def _check_outputs(out_dir: str, out_json: str | None) -> None:
    """Fail before the evaluation, not after it, if the results cannot be written."""
    ckpt.check_creatable("--out", out_dir, directory=True)
    if out_json is not None:
        ckpt.check_creatable("--json", out_json, directory=False)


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
        default=CLOSE_APPROACH,
        metavar="D",
        help="the motion table's close-approach distance: the share of episodes in which two "
        f"agents come closer than D m at some step (default {CLOSE_APPROACH:g})",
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
        parallel.enable_compilation_cache()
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
                "planner": planner_policy(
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
            ctrl_cfg = baseline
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
    draw = None
    if not a.no_figures and main_proc and importlib.util.find_spec("matplotlib") is not None:
        draw = _figures_beside(
            lambda: figures.make_all_figures(
                a.out,
                env_cfg,
                ctrl_cfg,
                pols=fig_pols or pols,
                domain_spec=a.domains,
                seed=a.seed,
                separation=avoid.distance or a.separation,
            )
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
        "controller": {k: getattr(ctrl_cfg, k) for k in CONTROLLER_KEYS},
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
        notes.append(
            f"The controller column runs eqn:fi with {gains_text(ctrl_cfg)} (--controller)."
        )
    if noise:
        notes.append(f"Every method under {noise.describe()} (jaxcover.robustness).")
    try:  # every file is attempted; the tables are printed below either way
        write_results(rows, excluded, out_json=a.json, out_dir=a.out, extra=extra, notes=notes)
        write_error = None
    except OSError as e:
        write_error = e
    print("\n".join(notes + format_summary(rows)))
    print("\nmotion, over all episodes (beyond the paper):\n" + format_motion_table(rows))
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
        print(format_excluded(excluded))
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
    if draw is not None:
        draw()
        note = f" (first policy: {paths[0]})" if fig_pols and paths else ""
        if columns is not None:
            note = f" (policy: {columns[-1][0]}, {columns[-1][1]})"
        print(f"figures written to {a.out}/{note}")
