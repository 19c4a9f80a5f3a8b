"""Evaluation rows as results: the comparison with the controller (the paper's claim and the
bar), the Markdown tables eval.py prints, and the results files (JSON, Markdown, CSV).

The rows are :func:`jaxcover.evaluation.evaluate`'s: one dict per (method, agent count).
"""

from __future__ import annotations

import json
import os

import numpy as np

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
