"""Command-line evaluation (``python eval.py``), shared by ``train.py``'s final table."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax

from jaxcover import checkpoint as ckpt
from jaxcover import domains as D
from jaxcover import evaluation as EV
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig
from jaxcover.networks import make_actor_policy

SHIPPED_POLICY = os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "policies", "shipped.msgpack"
)
FEASIBILITY_CACHE = os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "data", "subcover.json"
)


def feasibility_table(domain_list, agent_counts, env_cfg: EnvConfig, cache=FEASIBILITY_CACHE):
    """{"domain:n": {"min_phi": x, "feasible": bool}} from the cache, computing missing pairs."""
    table = {}
    if cache and os.path.exists(cache):
        with open(cache) as f:
            table = json.load(f)
    missing = [(d, n) for d in domain_list for n in agent_counts if f"{d.name}:{n}" not in table]
    user = [
        d
        for d, _ in missing
        if not d.name.startswith(
            ("square", "pentagon", "hexagon", "heptagon", "train_", "heldout_")
        )
    ]
    if missing:
        from jaxcover import subcover

        print(f"estimating minimum Phi for {len(missing)} (domain, n) pairs ...", file=sys.stderr)
        new = subcover.subcover_table(
            sorted({d.name: d for d, _ in missing}.values(), key=lambda d: d.name),
            sorted({n for _, n in missing}),
            jax.random.PRNGKey(0),
        )
        table.update(new)
        if cache and not user:
            os.makedirs(os.path.dirname(cache), exist_ok=True)
            with open(cache, "w") as f:
                json.dump(table, f, indent=1, sort_keys=True)
    return table


def evaluate_methods(
    policies: dict,
    env_cfg: EnvConfig,
    domain_spec="train",
    agents=(5, 6, 7, 8, 9),
    episodes=1000,
    seed=0,
    check_feasible=True,
):
    env = CoverageEnv(env_cfg)
    domain_list = D.load_domains(domain_spec)
    feas = feasibility_table(domain_list, agents, env_cfg) if check_feasible else None
    return EV.evaluate(env, policies, domain_list, agents, episodes, jax.random.PRNGKey(seed), feas)


def load_policy_for_eval(path: str):
    """(policy fn, TrainConfig) for a policy file or run directory."""
    params, cfg, _ = ckpt.load_policy(path)
    return make_actor_policy(cfg.network, params, ctrl_cfg=cfg.controller), cfg


def evaluate_policy_file(
    path, episodes=1000, agents=None, domains=None, out_dir=None, out_json=None
):
    policy, cfg = load_policy_for_eval(path)
    agents = tuple(agents or cfg.eval.agents)
    pols = {"policy": policy, "controller": make_controller_policy(cfg.controller)}
    rows, excluded = evaluate_methods(pols, cfg.env, domains or cfg.eval.domains, agents, episodes)
    EV.write_results(rows, excluded, out_json=out_json, out_dir=out_dir)
    return rows, excluded


def _agents(s: str):
    try:
        out = tuple(int(x) for x in s.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--agents must be comma-separated integers, got {s!r}"
        ) from None
    if not out or min(out) < 2:
        raise argparse.ArgumentTypeError(f"--agents needs counts >= 2, got {s!r}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="eval.py",
        description="Evaluate a policy beside the classical controller (paper Table 1 protocol) "
        "and draw the paper's figures. With no arguments: the shipped policy.",
    )
    ap.add_argument(
        "--policy",
        default=None,
        help="policy file, run directory, or 'controller' "
        "(default: the shipped policy, or the controller if none is shipped)",
    )
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--agents", type=_agents, default=(5, 6, 7, 8, 9))
    ap.add_argument(
        "--domains", default="train", help="train, heldout, regular, square, ..., or FILE.json"
    )
    ap.add_argument(
        "--out", default="eval_out", help="directory for table.md, results.{json,csv}, figures"
    )
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument(
        "--no-feasibility", action="store_true", help="evaluate on all domains at every n"
    )
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error("--episodes must be >= 1")

    policy_path = a.policy
    if policy_path is None:
        policy_path = SHIPPED_POLICY if os.path.exists(SHIPPED_POLICY) else "controller"
    try:
        if policy_path == "controller":
            env_cfg, ctrl_cfg, net_cfg = EnvConfig(), ControllerConfig(), None
            pols = {"controller": make_controller_policy(ctrl_cfg)}
        else:
            policy, cfg = load_policy_for_eval(policy_path)
            env_cfg, ctrl_cfg, net_cfg = cfg.env, cfg.controller, cfg.network
            pols = {"policy": policy, "controller": make_controller_policy(ctrl_cfg)}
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
        pols, env_cfg, a.domains, a.agents, a.episodes, a.seed, check_feasible=not a.no_feasibility
    )
    wall = time.perf_counter() - t0
    extra = {"policy": policy_path, "domains": a.domains, "eval_seconds": wall}
    EV.write_results(rows, excluded, out_json=a.json, out_dir=a.out, extra=extra)
    print(EV.format_table(rows))
    if excluded:
        print(
            "excluded (no l_d-subcover at that n): "
            + ", ".join(f"{e['domain']}:{e['agents']}" for e in excluded)
        )
    print(f"evaluation: {wall:.1f}s; results in {a.out}/")
    if not a.no_figures:
        try:
            from jaxcover import plots
        except ImportError:
            return
        plots.make_all_figures(a.out, env_cfg, ctrl_cfg, net_cfg, pols, a.domains)
        print(f"figures written to {a.out}/")
