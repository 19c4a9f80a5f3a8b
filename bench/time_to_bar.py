"""Time-to-bar of a BC + DAgger run: every round's actor evaluated like Table 1.

``train.py`` writes the actor after each DAgger fit to ``RUN_DIR/dagger/round_RR.msgpack`` with
the wall-clock at which it existed (seconds since ``train.py`` started: compile, the planner's
targets and the expert data included). This evaluates each of them and the controller on the
same episodes (Table 1's: ``--episodes`` per agent count on the training domains, key 0) and
prints, per round, success / mean convergence time / time ratio at each count, and whether the
issues' bar is met (success at least the controller's and 90%, time at most 0.8x; see
``jaxcover.evaluation.meets_bar``). Time-to-bar is the wall-clock of the first round that meets
it at every count.

    python train.py --config configs/planner.yaml --out runs/planner
    python bench/time_to_bar.py runs/planner [--episodes 1000] [--agents 6 8 9] [--every 2]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
import time

from jaxcover import checkpoint as ckpt
from jaxcover import evaluation as EV
from jaxcover import methods
from jaxcover.controller import make_controller_policy
from jaxcover.layout import actor_policy


def round_files(run_dir: str, seed_index: int = 0) -> list[tuple[int, str]]:
    pat = (
        r"round_(\d+)\.msgpack$" if seed_index == 0 else rf"round_(\d+)_seed{seed_index}\.msgpack$"
    )
    found = []
    for f in glob.glob(os.path.join(run_dir, "dagger", "round_*.msgpack")):
        m = re.search(pat, os.path.basename(f))
        if m:
            found.append((int(m.group(1)), f))
    return sorted(found)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--episodes", type=int, default=1000, help="episodes per agent count")
    ap.add_argument("--agents", type=int, nargs="+", default=[6, 8, 9])
    ap.add_argument("--domains", default="train")
    ap.add_argument("--every", type=int, default=1, help="evaluate every k-th round (and the last)")
    ap.add_argument("--rounds", type=int, nargs="+", default=None, help="only these rounds")
    ap.add_argument("--seed-index", type=int, default=0, help="of a --seeds K run")
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)
    files = round_files(args.run_dir, args.seed_index)
    if not files:
        sys.exit(f"error: no dagger/round_*.msgpack in {args.run_dir!r} (a BC + DAgger run)")
    last = files[-1][0]
    files = [(r, f) for r, f in files if r % args.every == 0 or r == last]
    if args.rounds is not None:
        files = [(r, f) for r, f in files if r in args.rounds]
        if not files:
            sys.exit(f"error: none of rounds {args.rounds} in {args.run_dir!r}/dagger")
    t0 = time.perf_counter()
    policies, info, cfg = {}, {}, None
    for r, f in files:
        params, c, extra = ckpt.load_policy(f)
        cfg = cfg or c
        policies[f"round {r}"] = actor_policy(
            c.network, params, ctrl_cfg=c.controller, layout_cfg=c.layout
        )
        info[f"round {r}"] = extra
    policies["controller"] = make_controller_policy(cfg.controller)
    rows, _ = methods.evaluate_methods(
        policies, cfg.env, args.domains, tuple(args.agents), args.episodes
    )
    by = {(row["method"], row["agents"]): row for row in rows}
    counts = [n for n in args.agents if ("controller", n) in by]
    head = "| round | seconds since start | " + " | ".join(f"n={n}" for n in counts) + " | bar |"
    print(f"{args.run_dir}: {args.episodes} episodes per count ({time.perf_counter() - t0:.0f} s)")
    print(head)
    print("|" + "---|" * (len(counts) + 3))
    ctrl = " | ".join(
        f"{100 * by['controller', n]['success_rate']:.1f}% / {by['controller', n]['convergence_time_mean']:.2f}"
        for n in counts
    )
    print(f"| controller | | {ctrl} | |")
    out, first = [], None
    for r, _ in files:
        m = f"round {r}"
        cells, met = [], []
        for n in counts:
            p, c = by[m, n], by["controller", n]
            ratio = p["convergence_time_mean"] / c["convergence_time_mean"]
            ok = EV.meets_bar(p, c)
            met.append(ok)
            cells.append(
                f"{'**' if ok else ''}{100 * p['success_rate']:.1f}% / "
                f"{p['convergence_time_mean']:.2f} ({ratio:.2f}){'**' if ok else ''}"
            )
            out.append({"round": r, **{k: v for k, v in p.items() if k != "per_domain"}})
        secs = info[m].get("seconds_since_start")
        all_met = all(met)
        if all_met and first is None:
            first = (r, secs)
        print(
            f"| {r} | {'' if secs is None else f'{secs:.0f}'} | "
            + " | ".join(cells)
            + f" | {'met' if all_met else ''} |"
        )
    if first is None:
        print("time-to-bar: the bar is not met by any evaluated round")
    elif [r for r, _ in files if r <= first[0]] != list(range(first[0] + 1)):  # rounds skipped
        print(f"time-to-bar: round {first[0]} (first of the evaluated rounds), {first[1]} s")
    else:
        print(f"time-to-bar: round {first[0]}, {first[1]} s after train.py started")
    if args.json:
        ctrl_rows = [
            {k: v for k, v in by["controller", n].items() if k != "per_domain"} for n in counts
        ]
        with open(args.json, "w") as f:
            json.dump({"rounds": out, "controller": ctrl_rows, "time_to_bar": first}, f, indent=1)


if __name__ == "__main__":
    main()
