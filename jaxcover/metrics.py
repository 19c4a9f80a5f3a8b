"""The paper's evaluation metrics (Sec. V-B).

A trajectory succeeds if Phi falls below the threshold (0.15) before the end (30 s) and stays
below for the rest of the simulation; its convergence time is the first time after which Phi
stays below. Phi curves are sampled at t = 0, dt, ..., T dt. "Before the end" is strict: a curve
that is below only at its last sample (t = T dt) has not converged before 30 s and fails.

Beyond the paper, :class:`Motion` sums what the paper's metrics do not see and a vehicle's
operator asks next: how close two vehicles came, how far they drove, how hard they accelerated
and how long they spent outside the domain (accumulated inside the rollout's scan by
:func:`motion_start` / :func:`motion_step`, per episode by :func:`motion_means`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxcover.envdefs import pair_mask

PHI_THRESHOLD = 0.15
CLOSE_APPROACH = 0.5  # m: the default close-approach distance of the motion statistics


def success_and_time(phi, dt: float, threshold: float = PHI_THRESHOLD):
    """Success flags (...,) and convergence times (...,) in seconds (NaN where failed).

    ``phi`` has time on its last axis, sample k at time k*dt. The convergence time is the
    first sample from which Phi stays below ``threshold``; success needs it before the last
    sample (the end of the simulation), so at least the last two samples are below.
    """
    phi = jnp.asarray(phi)
    t = phi.shape[-1]
    above = ~(phi < threshold)  # NaN counts as above
    idx = jnp.arange(t)
    first_below = jnp.max(jnp.where(above, idx, -1), axis=-1) + 1  # stays below from here
    success = first_below < t - 1
    time = first_below.astype(jnp.float32) * dt
    return success, jnp.where(success, time, jnp.nan)


def wilson_interval(k: int, n: int, z: float = 1.96):
    """95% Wilson score interval for a binomial proportion k/n."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


# 97.5% quantiles of Student's t with 1..30 degrees of freedom (two-sided 95% intervals)
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042)  # fmt: skip


def t_quantile_975(df: int) -> float:
    """t_{0.975, df}: the table up to 30, then the Cornish-Fisher expansion about 1.96
    (within 1e-4 from df = 30 up; 1.96 in the limit)."""
    if df < 1:
        raise ValueError(f"t quantile needs df >= 1, got {df}")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def mean_interval(x):
    """Mean and 95% Student-t interval of the finite entries of x (NaN bounds with fewer than
    two: one time says nothing about the spread)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(x.mean())
    if len(x) < 2:
        return m, float("nan"), float("nan")
    h = t_quantile_975(len(x) - 1) * float(x.std(ddof=1)) / np.sqrt(len(x))
    return m, m - h, m + h


def summarize(success, time):
    """Success rate, its Wilson CI, and mean convergence time over successes with a CI."""
    success = np.asarray(success, dtype=bool)
    time = np.asarray(time, dtype=np.float64)
    n, k = int(success.size), int(success.sum())
    lo, hi = wilson_interval(k, n)
    m, tlo, thi = mean_interval(time[success])
    return {
        "episodes": n,
        "successes": k,
        "success_rate": k / n if n else float("nan"),
        "success_ci_low": lo,
        "success_ci_high": hi,
        "convergence_time_mean": m,
        "convergence_time_ci_low": tlo,
        "convergence_time_ci_high": thi,
    }


# --- motion: separation, path, effort, time outside (beyond the paper) ----------------------


@struct.dataclass
class Motion:
    """Per episode (any leading batch shape). Sums while the episode runs, means after
    :func:`motion_means`: ``min_separation`` the closest two real agents came at any sample
    (m; inf with one agent), ``path_length`` the distance driven per agent (m), ``effort`` the
    mean |dv/dt| per agent and step (m/s^2: the applied acceleration where the speed bound is
    inactive), ``outside`` the share of agent-steps outside the domain."""

    min_separation: jax.Array
    path_length: jax.Array
    effort: jax.Array
    outside: jax.Array


def min_separation(pos, mask):
    """The smallest distance between two real agents, (A, 2) positions; inf with fewer than 2."""
    d = pos[:, None, :] - pos[None, :, :]
    r = jnp.sqrt(jnp.sum(d * d, axis=-1))
    return jnp.min(jnp.where(pair_mask(mask), r, jnp.inf))


def motion_start(pos, mask) -> Motion:
    """The sums at t = 0 (separation of the start positions)."""
    zero = jnp.zeros((), jnp.float32)
    return Motion(min_separation(pos, mask), zero, zero, zero)


def motion_step(m: Motion, pos, vel, new_pos, new_vel, inside, mask, dt) -> Motion:
    """``m`` after one step from (pos, vel) to (new_pos, new_vel); ``inside`` (A,) after it."""
    norm = lambda x: jnp.sqrt(jnp.sum(x * x, axis=-1))
    real = lambda x: jnp.sum(jnp.where(mask, x, 0.0))
    return Motion(
        min_separation=jnp.minimum(m.min_separation, min_separation(new_pos, mask)),
        path_length=m.path_length + real(norm(new_pos - pos)),
        effort=m.effort + real(norm(new_vel - vel)) / dt,
        outside=m.outside + real((~inside).astype(jnp.float32)),
    )


def motion_means(m: Motion, n_agents, steps: int) -> Motion:
    """Sums over agents and steps -> per agent (path) and per agent-step (effort, outside)."""
    n = jnp.maximum(jnp.asarray(n_agents, jnp.float32), 1.0)
    return Motion(
        m.min_separation, m.path_length / n, m.effort / (n * steps), m.outside / (n * steps)
    )
