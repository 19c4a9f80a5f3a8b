"""Training curves from a run directory (matplotlib): PPO's metrics.jsonl against env-steps and
wall-clock, and the learner's success after each DAgger fit (bc_metrics.json)."""

from __future__ import annotations

import json
import os

import numpy as np

from jaxcover import tasks
from jaxcover.config import load_config
from jaxcover.plots import plt, save_figure


def read_metrics(path) -> list[dict]:
    """Rows of a metrics.jsonl; for a resumed run, the last row of each (seed, iteration)."""
    rows = {}
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by an interrupted run
            if isinstance(r, dict) and "iteration" in r:
                rows[(int(r.get("seed", 0)), int(r["iteration"]))] = r
    return [rows[k] for k in sorted(rows)]


CURVES = (  # (metrics.jsonl key, title): the rows of fig_training_curves
    ("eval_success_rate", "success rate (mean action)"),
    ("eval_convergence_time", "convergence time (s, mean action)"),
    ("episode_return", "episode return (rollouts)"),
    ("entropy", "entropy"),
    ("approx_kl", "approx. KL"),
    ("clip_frac", "clip fraction"),
    ("explained_variance", "explained variance (all)"),
    ("explained_variance_inside", "explained variance (inside)"),
    ("gain_h", "learned gain: boundary (x a_h)"),  # network.learn_gains
    ("gain_i", "learned gain: interaction (x a_I)"),
    ("gain_c", "learned gain: damping (x c)"),
)


def fig_training_curves(path, run_dir, keys=None):
    """PPO's learning curves from ``run_dir/metrics.jsonl``, one line per seed: each metric of
    ``CURVES`` (or ``keys``) against env-steps (top row of each pair) and against the wall-clock
    since the first row (bottom). Iteration 0 is the BC start (its evaluation only)."""
    src = os.path.join(run_dir, "metrics.jsonl") if os.path.isdir(run_dir) else run_dir
    rows = read_metrics(src)
    if not rows:
        raise ValueError(f"no metrics rows in {src}")
    labels = dict(CURVES)
    keys = list(keys or [k for k, _ in CURVES if any(k in r for r in rows)])
    cfg_path = os.path.join(os.path.dirname(src), "config.yaml")
    if any("env_steps" not in r for r in rows) and os.path.exists(cfg_path):
        cfg = load_config(cfg_path)  # rows without env_steps: the iteration times the batch
        per_iter = tasks.count_envs(cfg.ppo.envs, cfg.ppo.episodes_per_env) * cfg.env.max_steps
        rows = [{"env_steps": r.get("iteration", 0) * per_iter, **r} for r in rows]
    seeds = sorted({int(r.get("seed", 0)) for r in rows})
    t0 = min(float(r.get("time", 0.0)) for r in rows)
    cols = 4
    pairs = -(-len(keys) // cols)
    fig, axes = plt.subplots(2 * pairs, cols, figsize=(3.0 * cols, 2.3 * 2 * pairs), squeeze=False)
    for idx, key in enumerate(keys):
        r0, c = 2 * (idx // cols), idx % cols
        for row, xname in ((r0, "env_steps"), (r0 + 1, "time")):
            ax = axes[row, c]
            for s in seeds:
                pts = [
                    (float(r.get(xname, 0.0)), r[key])
                    for r in rows
                    if int(r.get("seed", 0)) == s
                    and isinstance(r.get(key), int | float)
                    and np.isfinite(r[key])
                ]
                if not pts:
                    continue
                x, val = np.asarray(pts, np.float64).T
                if xname == "time":
                    x = (x - t0) / 60.0
                ax.plot(x, val, lw=1.0, marker="." if len(x) < 30 else None, label=f"seed {s}")
            if key.endswith("success_rate"):
                ax.set_ylim(-0.03, 1.03)
            if key.startswith("explained_variance"):
                ax.set_ylim(-1.05, 1.05)
            ax.set_xlabel("env-steps" if xname == "env_steps" else "wall-clock (min)", fontsize=8)
            ax.set_title(labels.get(key, key), fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3, lw=0.5)
    for idx in range(len(keys), pairs * cols):
        for row in (2 * (idx // cols), 2 * (idx // cols) + 1):
            axes[row, idx % cols].axis("off")
    if len(seeds) > 1:
        axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    return save_figure(fig, path)


def fig_dagger_progress(path, bc_metrics):
    """The learner's success rate and mean convergence time on its own DAgger rollouts after
    each fit, against the wall-clock since BC started (``bc_metrics.json``'s
    ``dagger_progress``, written by ``train.py``; one line per seed)."""
    src = os.path.join(bc_metrics, "bc_metrics.json") if os.path.isdir(bc_metrics) else bc_metrics
    with open(src) as f:
        rows = json.load(f).get("dagger_progress") or []
    if not rows:
        raise ValueError(f"no dagger_progress in {src}")
    seeds = sorted({int(r.get("seed", 0)) for r in rows})
    fig, axes = plt.subplots(1, 2, figsize=(6.0, 2.6))
    for ax, key, title in (
        (axes[0], "success_rate", "learner success rate"),
        (axes[1], "convergence_time", "convergence time (s)"),
    ):
        for s in seeds:
            pts = sorted(
                (r["round"], r["seconds"] / 60, r[key]) for r in rows if int(r.get("seed", 0)) == s
            )
            _, t, val = np.asarray(pts, np.float64).T
            ax.plot(t, val, marker="o", ms=2.5, lw=1.0, label=f"seed {s}")
        if key == "success_rate":
            ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("minutes since BC started", fontsize=8)
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3, lw=0.5)
    if len(seeds) > 1:
        axes[0].legend(fontsize=6)
    fig.tight_layout()
    return save_figure(fig, path)
