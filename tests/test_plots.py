"""Figures: every function writes a readable, non-trivial image (tiny fake data, one driver run)."""

import json
import os

import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image

from jaxcover import curves, figures, plots
from jaxcover import domains as D
from jaxcover.controller import ControllerConfig, make_controller_policy
from jaxcover.env import EnvConfig
from jaxcover.rollout import Trajectory

DT = 0.1


def fake_pos(n_agents=9, max_agents=9, steps=80, seed=0):
    """Agents move from a line below the square to a grid inside it; padded rows stay at 0."""
    rng = np.random.default_rng(seed)
    k = int(np.ceil(np.sqrt(n_agents)))
    g = np.linspace(-10 / 3, 10 / 3, k)
    goal = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)[:n_agents]
    start = np.stack([np.linspace(-8, 8, n_agents), np.full(n_agents, -12.0)], -1)
    s = np.linspace(0, 1, steps + 1)[:, None, None]
    pos = np.zeros((steps + 1, max_agents, 2))
    pos[:, :n_agents] = start + (goal - start) * (1 - (1 - s) ** 3)
    pos[:, :n_agents] += 0.05 * rng.normal(size=(steps + 1, n_agents, 2))
    mask = np.arange(max_agents) < n_agents
    return pos, mask


def fake_traj(n_agents=9, max_agents=9, steps=80, seed=0):
    pos, mask = fake_pos(n_agents, max_agents, steps, seed)
    phi = 50.0 * np.exp(-np.arange(steps + 1) * DT) + 0.01
    return Trajectory(phi=phi, reward=np.zeros((steps, max_agents)), pos=pos, agent_mask=mask)


def check_image(path, min_bytes=1000):
    assert os.path.isfile(path), path
    assert os.path.getsize(path) > min_bytes, (path, os.path.getsize(path))
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.size[0] > 50 and im.size[1] > 50


def test_trajectory_panel_draws_only_real_agents(tmp_path):
    pos, mask = fake_pos(n_agents=5, max_agents=9)
    fig, ax = plt.subplots()
    plots.trajectory_panel(ax, D.square().vertices, pos, mask, t_index=40, tail_steps=20, l_d=2.0)
    tails = [ln for ln in ax.lines if ln.get_linestyle() == "--"]
    assert len(tails) == 5
    assert all(len(ln.get_xdata()) == 21 for ln in tails)
    assert len(ax.patches) == 5 + 1  # 5 disks + the domain fill
    np.testing.assert_allclose(ax.collections[-1].get_offsets(), pos[40, :5])
    fig.savefig(tmp_path / "panel.png")
    plt.close(fig)
    check_image(tmp_path / "panel.png")


@pytest.mark.parametrize("methods", [("controller",), ("controller", "policy")])
def test_fig_trajectories(tmp_path, methods):
    rollouts = {m: fake_traj(seed=i) for i, m in enumerate(methods)}
    # times beyond the 8 s episode are clamped to its end (and de-duplicated)
    out = plots.fig_trajectories(tmp_path / "traj.png", D.square(), 9, rollouts, dt=DT)
    check_image(out)


def test_fig_phi(tmp_path):
    phi = {"policy": fake_traj().phi, "controller": 2 * fake_traj().phi}
    check_image(plots.fig_phi(tmp_path / "phi.png", phi, dt=DT))
    check_image(plots.fig_phi(tmp_path / "phi1.png", {"controller": np.zeros(50)}, dt=DT))


def test_closest_approach_and_its_figure(tmp_path):
    """The closest approach per sample, padded agents ignored; the figure is written."""
    pos = np.zeros((3, 4, 2))
    pos[:, 1, 0] = [3.0, 2.0, 1.0]  # agent 1 walks toward agent 0
    pos[:, 2, 1] = 5.0
    pos[:, 3] = 0.0  # a padded slot on top of agent 0
    mask = np.array([True, True, True, False])
    np.testing.assert_allclose(plots.closest_approach(pos, mask), [3.0, 2.0, 1.0])
    assert np.isinf(plots.closest_approach(pos[:, :1], mask[:1])).all()
    tr = {"policy": (pos, mask), "controller": (pos + 0.1, mask)}
    check_image(plots.fig_separation(tmp_path / "sep.png", tr, dt=DT, distance=0.5))


def test_fig_final_and_zero_shot(tmp_path):
    poly = D.random_polygon(101)
    cases = []
    for n, d in ((6, D.pentagon()), (8, D.heptagon()), (9, D.square()), (6, poly)):
        pos, mask = fake_pos(n_agents=n)
        cases.append((f"{d.name}, {n}", d.vertices, pos, mask))
    check_image(plots.fig_final_configurations(tmp_path / "final.png", cases, dt=DT))
    zs = [(f"{n} agents", D.square().vertices, *fake_pos(n_agents=n)) for n in (5, 7)]
    check_image(plots.fig_zero_shot(tmp_path / "zs.png", zs, dt=DT, times=(4, 8)))


def test_animate_episode(tmp_path):
    rollouts = {"controller": fake_traj(seed=0), "policy": fake_traj(seed=1)}
    out = plots.animate_episode(tmp_path / "ep.gif", D.square(), 9, rollouts, every=4, dt=DT)
    check_image(out)
    assert os.path.getsize(out) < 2_000_000
    with Image.open(out) as im:
        assert im.n_frames == 21  # steps 0, 4, ..., 80


def test_fig_training_curves(tmp_path):
    with open(tmp_path / "metrics.jsonl", "w") as f:
        for seed in (0, 1):
            for it in range(10):
                row = {
                    "seed": seed,
                    "iteration": it,
                    "episode_return": -100.0 + 5 * it + seed,
                    "final_phi": 10.0 / (it + 1),
                    "success_rate": it / 10,
                    "convergence_time": float("nan"),
                }
                f.write(json.dumps(row) + "\n")
        f.write('{"seed": 0, "iter')  # a line cut short by an interrupted run is skipped
    check_image(curves.fig_training_curves(tmp_path / "train.png", str(tmp_path)))
    assert len(curves.read_metrics(tmp_path / "metrics.jsonl")) == 20


@pytest.mark.slow
def test_make_all_figures_controller_only(tmp_path):
    env_cfg = EnvConfig(max_agents=9, max_steps=60)
    ctrl = ControllerConfig()
    written = figures.make_all_figures(
        str(tmp_path),
        env_cfg,
        ctrl,
        pols={"controller": make_controller_policy(ctrl)},
        domain_spec="train",
    )
    expected = {
        "fig1": "fig1_final.png",
        "fig3": "fig3_square9.png",
        "fig4": "fig4_phi_square9.png",
        "fig5": "fig5_poly8.png",
        "fig6": "fig6_poly9.png",
        "fig8": "fig8_zero_shot.png",
        "gif": "episode_square9.gif",
        "separation": "separation_square9.png",
    }
    assert set(written) == set(expected)
    for key, name in expected.items():
        assert os.path.basename(written[key]) == name
        check_image(written[key])


@pytest.mark.slow
def test_make_all_figures_respects_max_agents(tmp_path, monkeypatch):
    titles, real = [], plots.fig_zero_shot
    monkeypatch.setattr(
        plots, "fig_zero_shot", lambda *a, **kw: titles.append(kw["title"]) or real(*a, **kw)
    )
    env_cfg = EnvConfig(max_agents=6, max_steps=20)
    written = figures.make_all_figures(
        str(tmp_path),
        env_cfg,
        ControllerConfig(),
        pols={"controller": make_controller_policy()},
        domain_spec="square",
        gif=False,
    )
    # only 5 and 6 agents fit: Fig. 1 (pentagon and random polygon at 6) and Fig. 8 (5 only)
    assert set(written) == {"fig1", "fig8"}
    assert titles == ["controller: 5 agents on the square"]  # not "5 and 7"
    for p in written.values():
        check_image(p)


@pytest.mark.slow
def test_make_all_figures_with_a_planned_policy(tmp_path):
    """eval.py --layout's figures: the planned policy plans inside each recorded rollout."""
    from jaxcover.layout import LayoutConfig, PlannedPolicy

    ctrl = make_controller_policy()
    small = LayoutConfig(grid=16, lloyd_iters=8, descent_steps=40, restarts=2)
    pols = {"controller": ctrl, "policy": PlannedPolicy("switch", small, policy=ctrl)}
    env_cfg = EnvConfig(max_agents=6, max_steps=20)
    written = figures.make_all_figures(
        str(tmp_path), env_cfg, ControllerConfig(), pols=pols, domain_spec="square", gif=False
    )
    assert set(written) == {"fig1", "fig8"}
    for p in written.values():
        check_image(p)


def test_fig_dagger_progress(tmp_path):
    rows = [  # two seeds, one with no successful rollout (NaN time)
        {
            "seed": s,
            "round": r,
            "seconds": 30.0 * r + s,
            "success_rate": r / 4 * (1 - s),
            "convergence_time": 20.0 - r if s == 0 else float("nan"),
        }
        for r in range(5)
        for s in (0, 1)
    ]
    (tmp_path / "bc_metrics.json").write_text(json.dumps({"dagger_progress": rows}))
    check_image(curves.fig_dagger_progress(tmp_path / "dagger.png", str(tmp_path)))
    (tmp_path / "bc_metrics.json").write_text(json.dumps({"actor_loss": [1.0]}))
    with pytest.raises(ValueError, match="dagger_progress"):
        curves.fig_dagger_progress(tmp_path / "none.png", str(tmp_path))


def test_random_figure_panels_show_pairs_that_admit_a_subcover():
    """Figs. 5/6 and Fig. 1's non-convex panels at 8 and 9 agents show polygons on which an
    l_d-subcover exists (the shipped minimum-Phi table), as the paper's captions claim."""
    from jaxcover.methods import feasibility_table

    cases = figures.figure_cases(EnvConfig(), "train")
    for tag in ("poly8", "poly9", "final_random8", "final_random9"):
        d, n = cases[tag]
        assert feasibility_table([d], (n,))[f"{d.name}:{n}"]["feasible"], (tag, d.name, n)


def test_visible_window_holds_the_tail_and_the_current_sample():
    """The axis window of a frame covers samples t - tail .. t inclusive, real agents only: an
    agent far out at sample t (only) must be inside it."""
    pos = np.zeros((10, 3, 2))
    pos[6, 0] = (40.0, -40.0)  # at the frame's own sample
    mask = np.array([True, True, False])
    pos[:, 2] = 99.0  # padded: never in the window
    got = plots._visible(pos, mask, 6, 3)
    assert got.shape == (4, 2, 2)  # samples 3, 4, 5, 6
    assert got[:, :, 0].max() == 40.0 and got[:, :, 1].min() == -40.0 and got.max() < 99
    assert plots._visible(pos, mask, 2, 5).shape == (3, 2, 2)  # clipped at the start
