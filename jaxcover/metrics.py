"""The paper's evaluation metrics (Sec. V-B).

A trajectory succeeds if Phi falls below the threshold (0.15) before the end (30 s) and stays
below for the rest of the simulation; its convergence time is the first time after which Phi
stays below. Phi curves are sampled at t = 0, dt, ..., T dt.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

PHI_THRESHOLD = 0.15


def success_and_time(phi, dt: float, threshold: float = PHI_THRESHOLD):
    """Success flags (...,) and convergence times (...,) in seconds (NaN where failed).

    ``phi`` has time on its last axis, sample k at time k*dt.
    """
    phi = jnp.asarray(phi)
    t = phi.shape[-1]
    above = ~(phi < threshold)  # NaN counts as above
    success = ~above[..., -1]
    idx = jnp.arange(t)
    last_above = jnp.max(jnp.where(above, idx, -1), axis=-1)
    time = (last_above + 1).astype(jnp.float32) * dt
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


def mean_interval(x, z: float = 1.96):
    """Mean and normal-approximation 95% interval of the finite entries of x."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), float("nan"), float("nan")
    m = float(x.mean())
    if len(x) < 2:
        return m, m, m
    h = z * float(x.std(ddof=1)) / np.sqrt(len(x))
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
