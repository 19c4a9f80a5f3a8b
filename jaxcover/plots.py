"""Drawing the paper's figures (Sec. V) and an episode animation with matplotlib (Agg, PNG/GIF).

Figure functions take plain arrays (NumPy or JAX) or :class:`jaxcover.rollout.Trajectory` objects
recorded with ``record_positions=True``: Fig. 1 (final configurations), Figs. 3, 5, 6
(trajectory snapshots), Fig. 4 (Phi over time), Fig. 8 (zero-shot counts), the closest approach
of two agents, and a GIF. Controller and policy are drawn side by side in fixed styles. The
episodes the figures show and their rollouts: :mod:`jaxcover.figures`; training curves:
:mod:`jaxcover.curves`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")

import jax  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402
from PIL import Image  # noqa: E402

from jaxcover.metrics import min_separation  # noqa: E402

PHI_THRESHOLD = 0.15
DEFAULT_DT = 0.1

# Line styles of Fig. 4: controller dashed red, policy solid blue; anything else cycles.
_METHOD_STYLE = {
    "controller": dict(color="tab:red", linestyle="--"),
    "policy": dict(color="tab:blue", linestyle="-"),
}
_OTHER_COLORS = ["tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:gray"]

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


def method_order(names) -> list[str]:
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


def save_figure(fig, path, dpi=150):
    """Write ``fig`` to ``path`` (its directory created) and close it; returns ``path``."""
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
    names = method_order(rollouts)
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
    return save_figure(fig, path)


def fig_phi(
    path, phi_curves: Mapping, dt=DEFAULT_DT, threshold=PHI_THRESHOLD, zoom_seconds=20.0, title=None
):
    """Fig. 4: Phi(t) per method, whole duration (log scale) and the last ``zoom_seconds``
    (linear), with the success threshold as a horizontal line."""
    names = method_order(phi_curves)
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
    return save_figure(fig, path)


def closest_approach(pos, agent_mask) -> np.ndarray:
    """(T+1,) the smallest distance between two real agents at each sample of ``pos``
    (T+1, A, 2) (inf with fewer than two): :func:`jaxcover.metrics.min_separation` per sample."""
    per_sample = jax.vmap(min_separation, in_axes=(0, None))
    return np.asarray(per_sample(np.asarray(pos, np.float32), np.asarray(agent_mask, bool)))


def fig_separation(path, rollouts: Mapping, dt=DEFAULT_DT, distance=None, title=None):
    """Beyond the paper: the closest approach of two agents over time per method (``rollouts``
    {method: (pos (T+1, A, 2), agent_mask)}, the same episode), with ``distance`` (e.g. a
    separation layer's D or the close-approach distance) as a horizontal line."""
    names = method_order(rollouts)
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
    return save_figure(fig, path)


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
    return save_figure(fig, path)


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
    names = method_order(rollouts)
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

    # The still parts (outlines, axes, titles) drawn once; each frame restores them and draws
    # only the moving artists (as FuncAnimation's blitting does on screen; its save redraws all).
    fig.set_dpi(dpi)
    for a in draw(frames[0]):
        a.set_animated(True)
    fig.canvas.draw()
    still = fig.canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in frames:
        fig.canvas.restore_region(still)
        for a in draw(k):
            fig.draw_artist(a)
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()))
    plt.close(fig)
    d = os.path.dirname(os.fspath(path_gif))
    if d:
        os.makedirs(d, exist_ok=True)
    images[0].save(
        path_gif, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
    )
    return path_gif
