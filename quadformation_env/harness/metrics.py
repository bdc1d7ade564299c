"""Metrics of a recorded rollout: edge errors, settle time, pair distances, and the intervals of
the summaries.

Numpy and scipy only. Conventions: ``e_ij = |p_i - p_j| - d_ij`` per formation edge (m), from
the true state; the settle time is the first sample time after which every ``|e_ij|`` stays
below a tolerance (:data:`SETTLE_TOL`, ``docs/controller.md`` §12) at every later sample.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np
from scipy import stats

__all__ = [
    "EPS_T",
    "SETTLE_TOL",
    "edge_errors",
    "edge_labels",
    "pair_min_distance",
    "per_episode",
    "settle_time",
    "student_t975",
    "t_interval",
    "wilson_interval",
    "wrap_angle",
]

SETTLE_TOL = 0.05
"""``|e_ij|`` (m) below which an edge counts as settled (``docs/controller.md`` §12)."""
EPS_T = 1e-9
"""Tolerance (s) on time-window boundaries: the env's clock accumulates float error."""


def edge_labels(edges: np.ndarray) -> list[str]:
    """``["e12", "e13", ...]`` (1-based vehicle numbers as in the paper) for ``(E, 2)`` edges."""
    n = int(np.max(edges)) + 1 if len(edges) else 0
    sep = "" if n < 10 else "_"
    return [f"e{int(i) + 1}{sep}{int(j) + 1}" for i, j in edges]


def settle_time(t: np.ndarray, abs_err_max: np.ndarray, tol: float = SETTLE_TOL) -> float | None:
    """First time of ``t`` after which ``abs_err_max < tol`` holds at every later sample.

    Args:
        t: ``(T,)`` sample times. abs_err_max: ``(T,)`` the largest ``|e_ij|`` at each sample.

    Returns:
        The time of the first sample of the final all-good stretch, or ``None`` if the last sample
        is not good.
    """
    bad = np.flatnonzero(~(np.asarray(abs_err_max) < tol))
    if len(bad) == 0:
        return float(t[0])
    k = int(bad[-1]) + 1
    return float(t[k]) if k < len(t) else None


def per_episode(series: np.ndarray, reduce: Callable[[np.ndarray], float] = np.nanmean,
                rows: np.ndarray | slice = slice(None)) -> np.ndarray:
    """``(S,)``: ``reduce`` of each episode's column of a ``(T, S)`` series over the samples ``rows``.

    Column by column on contiguous 1-D rows, so that an episode's number does not depend on the
    batch it ran in (numpy's summation order along an axis of a 2-D array depends on its
    shape). An all-NaN column gives NaN without a warning.
    """
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.array([reduce(np.ascontiguousarray(series[rows, j])) for j in range(series.shape[1])],
                        dtype=np.float64)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into ``[-pi, pi)``, rad."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def pair_min_distance(pos: np.ndarray) -> np.ndarray:
    """Minimum distance over all pairs ``i < j``; ``(..., N, 3) -> (...)``."""
    n = pos.shape[-2]
    iu, ju = np.triu_indices(n, 1)
    return np.linalg.norm(pos[..., iu, :] - pos[..., ju, :], axis=-1).min(-1)


def edge_errors(pos: np.ndarray, edges: np.ndarray, edge_d: np.ndarray) -> np.ndarray:
    """``e_ij = |p_i - p_j| - d_ij``: ``pos (..., N, 3)`` m, ``edges (E, 2)``, ``edge_d (E,)`` m ``-> (..., E)`` m."""
    return np.linalg.norm(pos[..., edges[:, 0], :] - pos[..., edges[:, 1], :], axis=-1) - edge_d


def student_t975(df: int) -> float:
    """Two-sided 95 % quantile of Student's t with ``df`` degrees of freedom."""
    return float(stats.t.ppf(0.975, df))


def t_interval(x) -> tuple[float, float]:
    """95 % t-interval of the mean of the finite values of ``x`` (NaNs if fewer than 2)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if len(x) < 2:
        m = float(x[0]) if len(x) else math.nan
        return (m, m) if len(x) else (math.nan, math.nan)
    m, s = float(x.mean()), float(x.std(ddof=1))
    h = student_t975(len(x) - 1) * s / math.sqrt(len(x))
    return m - h, m + h


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for ``k`` successes in ``n`` trials (``scipy.stats.binomtest``);
    NaNs for ``n = 0``."""
    if n <= 0:
        return math.nan, math.nan
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    lo = 0.0 if k == 0 else max(0.0, float(ci.low))  # exact ends
    hi = 1.0 if k == n else min(1.0, float(ci.high))
    return lo, hi
