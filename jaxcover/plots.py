"""The paper's figures (Sec. V) and an episode animation, with matplotlib (Agg backend, PNG/GIF).

Figure functions take plain arrays (NumPy or JAX) or :class:`jaxcover.rollout.Trajectory` objects
recorded with ``record_positions=True``; :func:`make_all_figures` runs the rollouts and writes:

* ``fig1_final.png`` (Fig. 1): final configurations, tails of the last 15 s, 6/8/9 agents on
  convex (pentagon, heptagon, square) and non-convex (random) domains;
* ``fig3_square9.png`` (Fig. 3): 9 agents on the square, snapshots at 5, 10, 30 s, controller
  left and policy right, dashed tails of the last 10 s;
* ``fig4_phi_square9.png`` (Fig. 4): Phi over time for the same episode (controller dashed red,
  policy solid blue), whole duration and the last 20 s, threshold 0.15;
* ``fig5_poly8.png``, ``fig6_poly9.png`` (Figs. 5, 6): as Fig. 3 on random non-convex polygons;
* ``fig8_zero_shot.png`` (Fig. 8): 5 and 7 agents on the square (unseen in training);
* ``episode_square9.gif``: the Fig. 3 episode, controller and policy side by side.

Both methods see the same episode key (the same initial line) in every comparison.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")

import jax  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from jaxcover import domains as D  # noqa: E402
from jaxcover import tasks  # noqa: E402
from jaxcover.config import load_config  # noqa: E402
from jaxcover.controller import make_controller_policy  # noqa: E402
from jaxcover.env import CoverageEnv  # noqa: E402
from jaxcover.metrics import CLOSE_APPROACH, min_separation  # noqa: E402
from jaxcover.rollout import rollout  # noqa: E402

PHI_THRESHOLD = 0.15
DEFAULT_DT = 0.1

# Line styles of Fig. 4: controller dashed red, policy solid blue; anything else cycles.
_METHOD_STYLE = {
    "controller": dict(color="tab:red", linestyle="--"),
    "policy": dict(color="tab:blue", linestyle="-"),
}
_OTHER_COLORS = ["tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:gray"]

# Random training polygons shown at each agent count when the evaluated domain set contains
# them: those jaxcover.config.PAPER_ENVS trains at 8 and 9 agents, which admit an l_d-subcover
# (min Phi 0.140 and 0.130, jaxcover/data/subcover.json). No random training polygon admits one
# at 6 agents; train_random107 comes closest (0.303).
_PREFERRED_RANDOM = {6: "train_random107", 8: "train_random107", 9: "train_random104"}


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------


def _vertices(domain) -> np.ndarray:
    """(m, 2) vertices of a Domain, a Polygon (real vertices only) or an array."""
    if hasattr(domain, "vertices") and hasattr(domain, "mask"):  # geometry.Polygon
        return np.asarray(domain.vertices, np.float64)[np.asarray(domain.mask, bool)]
    if hasattr(domain, "vertices"):  # domains.Domain
        return np.asarray(domain.vertices, np.float64)
    return np.asarray(domain, np.float64)


def _domain_name(domain, default="domain") -> str:
    return getattr(domain, "name", default)


def _area(vertices) -> float:
    v = np.asarray(vertices, np.float64)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))


def _is_convex(vertices) -> bool:
    v = np.asarray(vertices, np.float64)
    e = np.roll(v, -1, axis=0) - v
    f = np.roll(e, -1, axis=0)
    cross = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
    return bool(np.all(cross >= -1e-12) or np.all(cross <= 1e-12))


def _traj_arrays(traj):
    """(pos (T+1, A, 2), mask (A,)) from a Trajectory, a (pos, mask) pair or a pos array."""
    if hasattr(traj, "pos"):
        pos, mask = traj.pos, traj.agent_mask
    elif isinstance(traj, tuple | list) and len(traj) == 2:
        pos, mask = traj
    else:
        pos, mask = traj, None
    if pos is None:
        raise ValueError("trajectory has no positions: roll out with record_positions=True")
    pos = np.asarray(pos, np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise ValueError(f"positions must have shape (T+1, A, 2), got {pos.shape}")
    mask = np.ones(pos.shape[1], bool) if mask is None else np.asarray(mask, bool)
    return pos, mask


def _agent_colors(n: int):
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20" if n <= 20 else "hsv")
    if n > 20:
        return [cmap(k / n) for k in range(n)]
    return [cmap(k) for k in range(n)]


def _ordered(names) -> list[str]:
    """Controller first (left column), then policy, then the rest in the given order."""
    names = list(names)
    first = [m for m in ("controller", "policy") if m in names]
    return first + [m for m in names if m not in first]


def _style(name: str, k: int) -> dict:
    if name in _METHOD_STYLE:
        return dict(_METHOD_STYLE[name])
    return dict(color=_OTHER_COLORS[k % len(_OTHER_COLORS)], linestyle="-")


def _time_indices(times, n_steps: int, dt: float) -> list[int]:
    """Step indices for times in seconds, clamped to the recorded range, duplicates dropped."""
    out = []
    for t in times:
        k = int(min(max(round(float(t) / dt), 0), n_steps))
        if k not in out:
            out.append(k)
    return out


def _window_limits(vertices, pieces, margin=0.08, cap=1.5):
    """Square-ish axis limits covering the domain and the drawn points (capped near the domain)."""
    v = np.asarray(vertices)
    lo, hi = v.min(axis=0), v.max(axis=0)
    ext = float(np.max(hi - lo))
    clo, chi = lo - cap * ext, hi + cap * ext
    for p in pieces:
        p = np.asarray(p).reshape(-1, 2)
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p):
            lo = np.minimum(lo, np.clip(p.min(axis=0), clo, chi))
            hi = np.maximum(hi, np.clip(p.max(axis=0), clo, chi))
    pad = margin * float(np.max(hi - lo)) + 0.5
    return (lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)


def _visible(pos, mask, t_index, tail_steps):
    t0 = max(0, t_index - tail_steps)
    return pos[t0 : t_index + 1][:, mask]


def _set_limits(ax, lims):
    ax.set_xlim(*lims[0])
    ax.set_ylim(*lims[1])


def _save(fig, path, dpi=150):
    d = os.path.dirname(os.fspath(path))
    if d:
        os.makedirs(d, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# One panel (shared by the static figures and the animation)
# --------------------------------------------------------------------------------------------


class _Panel:
    """Domain outline, one dot and one dashed tail per real agent, optional l_d/2 disks."""

    def __init__(
        self,
        ax,
        polygon_vertices,
        pos,
        agent_mask,
        tail_steps,
        l_d=None,
        dot_size=28.0,
        tail_width=0.9,
    ):
        self.ax = ax
        self.pos, self.mask = _traj_arrays((pos, agent_mask))
        self.tail_steps = int(tail_steps)
        v = _vertices(polygon_vertices)
        ring = np.concatenate([v, v[:1]], axis=0)
        ax.fill(ring[:, 0], ring[:, 1], color="0.96", zorder=0)
        ax.plot(ring[:, 0], ring[:, 1], color="k", lw=1.3, zorder=1)
        idx = np.flatnonzero(self.mask)
        self.idx = idx
        colors = _agent_colors(len(idx))
        self.tails = [ax.plot([], [], ls="--", lw=tail_width, color=c, zorder=2)[0] for c in colors]
        self.disks = []
        if l_d is not None and float(l_d) > 0:
            for c in colors:
                disk = Circle(
                    (0.0, 0.0),
                    0.5 * float(l_d),
                    facecolor=c,
                    edgecolor=c,
                    alpha=0.15,
                    lw=0.6,
                    zorder=1.5,
                )
                ax.add_patch(disk)
                self.disks.append(disk)
        p0 = self.pos[0, idx] if len(idx) else np.zeros((0, 2))
        self.dots = ax.scatter(
            p0[:, 0],
            p0[:, 1],
            s=dot_size,
            c=colors if len(idx) else None,
            edgecolors="k",
            linewidths=0.5,
            zorder=3,
        )
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6, length=2)

    def update(self, t_index):
        t = int(min(max(t_index, 0), self.pos.shape[0] - 1))
        t0 = max(0, t - self.tail_steps)
        seg = self.pos[t0 : t + 1]
        for line, i in zip(self.tails, self.idx, strict=True):
            line.set_data(seg[:, i, 0], seg[:, i, 1])
        now = self.pos[t, self.idx]
        self.dots.set_offsets(now)
        for disk, p in zip(self.disks, now, strict=False):
            disk.center = (float(p[0]), float(p[1]))
        return [*self.tails, self.dots, *self.disks]


def trajectory_panel(ax, polygon_vertices, pos, agent_mask, t_index, tail_steps, l_d=None):
    """Draw the domain, agents at step ``t_index`` as coloured dots and dashed tails of the past
    ``tail_steps`` steps; with ``l_d``, light disks of radius l_d/2 around the agents.

    ``pos`` is (T+1, A, 2), ``agent_mask`` (A,) marks the real agents. Returns ``ax``.
    """
    panel = _Panel(ax, polygon_vertices, pos, agent_mask, tail_steps, l_d)
    panel.update(t_index)
    return ax


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def fig_trajectories(
    path,
    domain,
    n_agents,
    rollouts: Mapping,
    times=(5, 10, 30),
    dt=DEFAULT_DT,
    tail_seconds=10.0,
    title=None,
):
    """Figs. 3, 5, 6: one row per time snapshot, one column per method (controller left, policy
    right), dashed tails of the last ``tail_seconds``. Rows share axis limits across columns."""
    names = _ordered(rollouts)
    if not names:
        raise ValueError("no rollouts to draw")
    v = _vertices(domain)
    data = {m: _traj_arrays(rollouts[m]) for m in names}
    n_steps = min(p.shape[0] for p, _ in data.values()) - 1
    ks = _time_indices(times, n_steps, dt)
    tail = int(round(tail_seconds / dt))
    nr, nc = len(ks), len(names)
    fig, axes = plt.subplots(nr, nc, figsize=(2.6 * nc + 0.3, 2.5 * nr), squeeze=False)
    for r, k in enumerate(ks):
        lims = _window_limits(v, [_visible(*data[m], k, tail) for m in names])
        for c, m in enumerate(names):
            ax = axes[r, c]
            trajectory_panel(ax, v, *data[m], k, tail)
            _set_limits(ax, lims)
            if r == 0:
                ax.set_title(m, fontsize=9)
            if c == 0:
                ax.set_ylabel(f"t = {k * dt:g} s", fontsize=8)
    fig.suptitle(title or f"{_domain_name(domain)}, {n_agents} agents", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def fig_phi(
    path, phi_curves: Mapping, dt=DEFAULT_DT, threshold=PHI_THRESHOLD, zoom_seconds=20.0, title=None
):
    """Fig. 4: Phi(t) per method, whole duration (log scale) and the last ``zoom_seconds``
    (linear), with the success threshold as a horizontal line."""
    names = _ordered(phi_curves)
    if not names:
        raise ValueError("no Phi curves to draw")
    fig, (ax_all, ax_zoom) = plt.subplots(1, 2, figsize=(7.0, 2.7))
    t_end = 0.0
    zoom_max = threshold
    for k, m in enumerate(names):
        phi = np.asarray(phi_curves[m], np.float64).reshape(-1)
        t = np.arange(len(phi)) * dt
        t_end = max(t_end, float(t[-1]))
        st = _style(m, k)
        ax_all.plot(t, np.maximum(phi, 1e-6), lw=1.3, label=m, **st)
        t0 = t[-1] - zoom_seconds
        sel = t >= t0 - 1e-9
        ax_zoom.plot(t[sel], phi[sel], lw=1.3, label=m, **st)
        finite = phi[sel][np.isfinite(phi[sel])]
        if len(finite):
            zoom_max = max(zoom_max, float(finite.max()))
    for ax in (ax_all, ax_zoom):
        ax.axhline(threshold, color="k", lw=0.8, ls=":", label=f"threshold {threshold:g}")
        ax.set_xlabel("t (s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3, lw=0.5)
    ax_all.set_yscale("log")
    ax_all.set_xlim(0, t_end)
    ax_all.set_ylabel(r"$\Phi$", fontsize=9)
    ax_all.set_title("whole episode", fontsize=8)
    ax_zoom.set_xlim(max(0.0, t_end - zoom_seconds), t_end)
    ax_zoom.set_ylim(0, 1.1 * zoom_max)
    ax_zoom.set_title(f"last {zoom_seconds:g} s", fontsize=8)
    ax_all.legend(fontsize=7, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def closest_approach(pos, agent_mask) -> np.ndarray:
    """(T+1,) the smallest distance between two real agents at each sample of ``pos``
    (T+1, A, 2) (inf with fewer than two): :func:`jaxcover.metrics.min_separation` per sample."""
    per_sample = jax.vmap(min_separation, in_axes=(0, None))
    return np.asarray(per_sample(np.asarray(pos, np.float32), np.asarray(agent_mask, bool)))


def fig_separation(path, rollouts: Mapping, dt=DEFAULT_DT, distance=None, title=None):
    """Beyond the paper: the closest approach of two agents over time per method (``rollouts``
    {method: (pos (T+1, A, 2), agent_mask)}, the same episode), with ``distance`` (e.g. a
    separation layer's D or the close-approach distance) as a horizontal line."""
    names = _ordered(rollouts)
    if not names:
        raise ValueError("no trajectories to draw")
    fig, ax = plt.subplots(figsize=(4.2, 2.7))
    for k, m in enumerate(names):
        r = closest_approach(*rollouts[m])
        t = np.arange(len(r)) * dt
        ax.plot(t, r, lw=1.3, label=f"{m} (min {np.min(r):.2f} m)", **_style(m, k))
    if distance:
        ax.axhline(distance, color="k", lw=0.8, ls=":", label=f"{distance:g} m")
    ax.set_xlabel("t (s)", fontsize=8)
    ax.set_ylabel("closest approach (m)", fontsize=8)
    ax.set_ylim(bottom=0)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3, lw=0.5)
    ax.legend(fontsize=7, loc="lower right")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _case_grid(path, cases, ncols, t_of_case, tail_steps, show_disks, suptitle=None):
    cases = list(cases)
    if not cases:
        raise ValueError("no cases to draw")
    ncols = max(1, min(ncols, len(cases)))
    nrows = -(-len(cases) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.4 * ncols, 2.4 * nrows), squeeze=False)
    for ax in axes.flat[len(cases) :]:
        ax.set_visible(False)
    for ax, case in zip(axes.flat, cases, strict=False):
        title, verts, pos, mask = case
        v = _vertices(verts)
        pos, mask = _traj_arrays((pos, mask))
        k = t_of_case(pos)
        l_d = np.sqrt(_area(v) / max(int(mask.sum()), 1)) if show_disks else None
        trajectory_panel(ax, v, pos, mask, k, tail_steps, l_d=l_d)
        _set_limits(ax, _window_limits(v, [_visible(pos, mask, k, tail_steps)]))
        ax.set_title(title, fontsize=8)
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def fig_final_configurations(
    path, cases: Sequence, dt=DEFAULT_DT, tail_seconds=15.0, ncols=3, show_disks=True, title=None
):
    """Fig. 1: a grid of final configurations with tails of the last ``tail_seconds``.

    ``cases`` is a list of ``(title, polygon_vertices, pos (T+1, A, 2), agent_mask)``; with
    ``show_disks`` each agent gets a light disk of radius l_d/2, l_d = sqrt(area / n).
    """
    tail = int(round(tail_seconds / dt))
    return _case_grid(path, cases, ncols, lambda pos: pos.shape[0] - 1, tail, show_disks, title)


def fig_zero_shot(
    path,
    cases: Sequence,
    dt=DEFAULT_DT,
    times=(15, 30),
    tail_seconds=10.0,
    show_disks=False,
    title=None,
):
    """Fig. 8: agent counts unseen in training (5 and 7 on the square).

    ``cases`` as for :func:`fig_final_configurations`; one row per case, one column per snapshot
    time (clamped to the episode), dashed tails of the last ``tail_seconds``.
    """
    cases = list(cases)
    if not cases:
        raise ValueError("no cases to draw")
    tail = int(round(tail_seconds / dt))
    grid = []
    for name, verts, pos, mask in cases:
        pos, mask = _traj_arrays((pos, mask))
        for k in _time_indices(times, pos.shape[0] - 1, dt):
            grid.append((f"{name}, t = {k * dt:g} s", verts, pos[: k + 1], mask))
    ncols = max(1, len(grid) // len(cases))
    return _case_grid(
        path,
        grid,
        ncols,
        lambda pos: pos.shape[0] - 1,
        tail,
        show_disks,
        title or "zero-shot agent counts",
    )


def animate_episode(
    path_gif,
    domain,
    n_agents,
    rollouts: Mapping,
    every=3,
    dt=DEFAULT_DT,
    tail_seconds=10.0,
    fps=12,
    dpi=60,
):
    """A GIF of one episode, methods side by side (every ``every``-th step, small and light)."""
    names = _ordered(rollouts)
    if not names:
        raise ValueError("no rollouts to animate")
    v = _vertices(domain)
    data = {m: _traj_arrays(rollouts[m]) for m in names}
    n_steps = min(p.shape[0] for p, _ in data.values()) - 1
    tail = int(round(tail_seconds / dt))
    frames = list(range(0, n_steps + 1, max(1, int(every))))
    if frames[-1] != n_steps:
        frames.append(n_steps)
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.4), squeeze=False)
    lims = _window_limits(v, [p[:, m] for p, m in data.values()])
    panels = []
    for ax, m in zip(axes[0], names, strict=True):
        panels.append(_Panel(ax, v, *data[m], tail, dot_size=18.0, tail_width=0.7))
        _set_limits(ax, lims)
        ax.set_title(m, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    label = fig.suptitle("", fontsize=8)
    fig.tight_layout()

    def draw(k):
        label.set_text(f"{_domain_name(domain)}, {n_agents} agents, t = {k * dt:4.1f} s")
        out = [label]
        for p in panels:
            out += p.update(k)
        return out

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    d = os.path.dirname(os.fspath(path_gif))
    if d:
        os.makedirs(d, exist_ok=True)
    anim.save(path_gif, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return path_gif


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
    return _save(fig, path)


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
    return _save(fig, path)


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def _nonconvex_candidates(domain_spec):
    found = []
    if domain_spec:
        try:
            found = [d for d in D.load_domains(domain_spec) if not _is_convex(d.vertices)]
        except ValueError:
            found = []
    return found or [d for d in D.train_domains() if not _is_convex(d.vertices)]


def _pick_random(cands, n, k):
    want = _PREFERRED_RANDOM.get(n)
    for d in cands:
        if d.name == want:
            return d
    return cands[k % len(cands)]


def figure_cases(env_cfg, domain_spec: str = "train") -> dict:
    """The episodes the figures show: tag -> (domain, n), those with n <= max_agents."""
    cands = _nonconvex_candidates(domain_spec)
    sq = D.square()
    cases = {
        "square9": (sq, 9),
        "poly8": (_pick_random(cands, 8, 1), 8),
        "poly9": (_pick_random(cands, 9, 0), 9),
        "zs5": (sq, 5),
        "zs7": (sq, 7),
        "final_pentagon6": (D.pentagon(), 6),
        "final_heptagon8": (D.heptagon(), 8),
        "final_square9": (sq, 9),
        "final_random6": (_pick_random(cands, 6, 2), 6),
        "final_random8": (_pick_random(cands, 8, 1), 8),
        "final_random9": (_pick_random(cands, 9, 0), 9),
    }
    return {k: c for k, c in cases.items() if 1 <= c[1] <= env_cfg.max_agents}


def make_all_figures(
    out_dir,
    env_cfg,
    ctrl_cfg=None,
    *,
    pols: Mapping | None = None,
    domain_spec="train",
    seed=0,
    gif=True,
    verbose=False,
    separation=None,
):
    """Run the recorded rollouts and write every figure into ``out_dir`` (``separation``: the
    distance marked in the closest-approach figure, m; default
    :data:`jaxcover.metrics.CLOSE_APPROACH`).

    ``pols`` maps method names to ``policy(key, obs, env_params) -> action`` (``"controller"``
    and possibly ``"policy"``). One jit-compiled, vmapped rollout per method covers all cases
    (agent counts and domains are traced parameters), so compilation happens once per method.
    Cases with more agents than ``env_cfg.max_agents`` are skipped. Returns {figure: path}.
    """
    t_start = time.perf_counter()
    if not pols:
        pols = {"controller": make_controller_policy(ctrl_cfg)}
    names = _ordered(pols)
    # Figs. 1 and 8 show one method: the policy when given, else the first other one.
    main = next((m for m in names if m != "controller"), names[0])
    env = CoverageEnv(env_cfg)
    dt = env_cfg.dt
    cases = figure_cases(env_cfg, domain_spec)
    sq = D.square()
    written = {}
    if not cases:
        return written
    tags = list(cases)
    mv = max(D.MAX_VERTICES, *(len(d.vertices) for d, _ in cases.values()))
    params = tasks.params_for(env_cfg, [cases[t] for t in tags], max_vertices=mv)
    base = jax.random.PRNGKey(seed)
    keys = jax.numpy.stack([jax.random.fold_in(base, i) for i in range(len(tags))])

    trajs = {}
    for m in names:
        fn = jax.jit(
            jax.vmap(lambda k, p, pol=pols[m]: rollout(env, pol, k, p, record_positions=True))
        )
        out = jax.device_get(fn(keys, params))
        trajs[m] = {
            t: (np.asarray(out.pos[i]), np.asarray(out.agent_mask[i]), np.asarray(out.phi[i]))
            for i, t in enumerate(tags)
        }
    t_roll = time.perf_counter() - t_start

    def both(tag):
        return {m: trajs[m][tag][:2] for m in names}

    os.makedirs(out_dir, exist_ok=True)
    P = lambda f: os.path.join(out_dir, f)
    if "square9" in cases:
        written["fig3"] = fig_trajectories(
            P("fig3_square9.png"), sq, 9, both("square9"), dt=dt, title="square, 9 agents"
        )
        written["fig4"] = fig_phi(
            P("fig4_phi_square9.png"),
            {m: trajs[m]["square9"][2] for m in names},
            dt=dt,
            title=r"square, 9 agents: $\Phi$(t)",
        )
        written["separation"] = fig_separation(
            P("separation_square9.png"),
            both("square9"),
            dt=dt,
            distance=CLOSE_APPROACH if separation is None else separation,
            title="square, 9 agents: closest approach of two agents",
        )
    for tag, fname, key in (
        ("poly8", "fig5_poly8.png", "fig5"),
        ("poly9", "fig6_poly9.png", "fig6"),
    ):
        if tag in cases:
            d, n = cases[tag]
            written[key] = fig_trajectories(
                P(fname), d, n, both(tag), dt=dt, title=f"{d.name} (non-convex), {n} agents"
            )
    finals = [
        t
        for t in (
            "final_pentagon6",
            "final_heptagon8",
            "final_square9",
            "final_random6",
            "final_random8",
            "final_random9",
        )
        if t in cases
    ]
    if finals:
        fc = [
            (f"{cases[t][0].name}, {cases[t][1]} agents", cases[t][0].vertices, *trajs[main][t][:2])
            for t in finals
        ]
        written["fig1"] = fig_final_configurations(
            P("fig1_final.png"),
            fc,
            dt=dt,
            ncols=3,
            title=f"{main}: final configurations, tails of the last 15 s",
        )
    zs = [t for t in ("zs5", "zs7") if t in cases]
    if zs:
        zc = [(f"{cases[t][1]} agents", sq.vertices, *trajs[main][t][:2]) for t in zs]
        written["fig8"] = fig_zero_shot(
            P("fig8_zero_shot.png"),
            zc,
            dt=dt,
            title=f"{main}: {' and '.join(str(cases[t][1]) for t in zs)} agents on the square",
        )
    if gif and "square9" in cases:
        written["gif"] = animate_episode(P("episode_square9.gif"), sq, 9, both("square9"), dt=dt)
    if verbose:
        print(f"figures: rollouts {t_roll:.1f}s, total {time.perf_counter() - t_start:.1f}s")
    return written
