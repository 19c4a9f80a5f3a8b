"""The episodes the paper's figures (Sec. V) show, and :func:`make_all_figures`, which runs
their rollouts and draws them with :mod:`jaxcover.plots` (matplotlib, imported when drawing):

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

import os
import time
from collections.abc import Mapping

import jax
import numpy as np

from jaxcover import domains as D
from jaxcover import tasks
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv
from jaxcover.metrics import CLOSE_APPROACH
from jaxcover.rollout import rollout_batch, start_state

# Random training polygons shown at each agent count when the evaluated domain set contains
# them: those jaxcover.config.PAPER_ENVS trains at 8 and 9 agents, which admit an l_d-subcover
# (min Phi 0.140 and 0.130, jaxcover/data/subcover.json). No random training polygon admits one
# at 6 agents; train_random107 comes closest (0.303).
_PREFERRED_RANDOM = {6: "train_random107", 8: "train_random107", 9: "train_random104"}


def _is_convex(vertices) -> bool:
    v = np.asarray(vertices, np.float64)
    e = np.roll(v, -1, axis=0) - v
    f = np.roll(e, -1, axis=0)
    cross = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
    return bool(np.all(cross >= -1e-12) or np.all(cross <= 1e-12))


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


def _recorded(env, policy, keys, params):
    """The figures' rollouts with positions (:func:`jaxcover.rollout.rollout_batch`); a planned
    policy's plans made first, host-side, as the evaluation makes them
    (:meth:`jaxcover.layout.PlannedPolicy.make_plans`)."""
    if getattr(policy, "make_plans", None) is None:
        run = jax.jit(lambda k, p: rollout_batch(env, policy, k, p, record_positions=True))
        return run(keys, params)
    starts = jax.jit(jax.vmap(lambda k, p: start_state(env, k, p)))(keys, params)
    plans = policy.make_plans(starts, params)
    run = jax.jit(
        lambda k, p, s, pl: rollout_batch(
            env, policy, k, p, record_positions=True, start=s, plan=pl
        )
    )
    return run(keys, params, starts, plans)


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
    and possibly ``"policy"``). One jit-compiled batch rollout per method covers all cases
    (agent counts and domains are traced parameters), so compilation happens once per method.
    Cases with more agents than ``env_cfg.max_agents`` are skipped. Returns {figure: path}.
    """
    from jaxcover import plots  # matplotlib (Agg): imported only when figures are drawn

    t_start = time.perf_counter()
    if not pols:
        pols = {"controller": make_controller_policy(ctrl_cfg)}
    names = plots.method_order(pols)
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
        out = jax.device_get(_recorded(env, pols[m], keys, params))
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
        written["fig3"] = plots.fig_trajectories(
            P("fig3_square9.png"), sq, 9, both("square9"), dt=dt, title="square, 9 agents"
        )
        written["fig4"] = plots.fig_phi(
            P("fig4_phi_square9.png"),
            {m: trajs[m]["square9"][2] for m in names},
            dt=dt,
            title=r"square, 9 agents: $\Phi$(t)",
        )
        written["separation"] = plots.fig_separation(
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
            written[key] = plots.fig_trajectories(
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
        written["fig1"] = plots.fig_final_configurations(
            P("fig1_final.png"),
            fc,
            dt=dt,
            ncols=3,
            title=f"{main}: final configurations, tails of the last 15 s",
        )
    zs = [t for t in ("zs5", "zs7") if t in cases]
    if zs:
        zc = [(f"{cases[t][1]} agents", sq.vertices, *trajs[main][t][:2]) for t in zs]
        written["fig8"] = plots.fig_zero_shot(
            P("fig8_zero_shot.png"),
            zc,
            dt=dt,
            title=f"{main}: {' and '.join(str(cases[t][1]) for t in zs)} agents on the square",
        )
    if gif and "square9" in cases:
        written["gif"] = plots.animate_episode(
            P("episode_square9.gif"), sq, 9, both("square9"), dt=dt
        )
    if verbose:
        print(f"figures: rollouts {t_roll:.1f}s, total {time.perf_counter() - t_start:.1f}s")
    return written
