"""Metrics of a recorded rollout: edge errors, settle time, pair distances, and the intervals of
the summaries.

Numpy and scipy only. Conventions: ``e_ij = |p_i - p_j| - d_ij`` per formation edge (m), from
the true state; the settle time is the first sample time after which every ``|e_ij|`` stays
below a tolerance (:data:`SETTLE_TOL`, ``docs/controller.md`` §12) at every later sample.

Intervals: the means of continuous metrics get a 95 % percentile-bootstrap interval
(:func:`bootstrap_interval`: :data:`BOOTSTRAP_RESAMPLES` resamples from
``np.random.default_rng(BOOTSTRAP_SEED)``, so deterministic), over the episodes, or
hierarchical (training runs, then episodes within each drawn run) where episodes of several
training runs are pooled, clipped to the quantity's range; rates get a Wilson score interval
(:func:`wilson_interval`). :func:`t_interval` stays for reference: over a few skewed run means it
can reach outside the quantity's range (a negative distance), which the bootstrap cannot.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np
from scipy import stats

__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "BOOTSTRAP_SEED",
    "EPS_T",
    "SETTLE_TOL",
    "bootstrap_interval",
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
BOOTSTRAP_RESAMPLES = 10_000
"""Resamples of :func:`bootstrap_interval`."""
BOOTSTRAP_SEED = 0
"""Seed of :func:`bootstrap_interval`'s ``np.random.default_rng``: the same data give the same interval."""
_BOOTSTRAP_CHUNK = 2_000_000
"""Resampled values drawn at a time (bounds the memory of a bootstrap of many episodes)."""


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
    """95 % t-interval of the mean of the finite values of ``x`` (NaNs if fewer than 2).

    Not used for the reported tables (:func:`bootstrap_interval` is): symmetric and unbounded, so
    over a few skewed values it can leave the quantity's range."""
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


def bootstrap_interval(x, groups=None, *, bounds: tuple[float, float] = (-math.inf, math.inf),
                       confidence: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES,
                       seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile-bootstrap interval (95 % by default) of the mean of the finite values of ``x``.

    Without ``groups`` the episodes are resampled (with replacement, as many as there are). With
    ``groups`` (one label per value, e.g. the training run of each episode) and more than one
    group among the finite values, the bootstrap is hierarchical: each resample draws as many
    groups as there are, with replacement, then within each drawn group as many of its values
    as it has, with replacement; the statistic is the mean over all values drawn (the pooled
    mean, as reported beside it). So the spread between training runs and the spread between a
    run's episodes both enter; where the runs do not differ, the episodes' spread enters twice,
    so the interval is conservative (up to sqrt(2) wider than over the episodes alone); with 3
    runs that differ, its ends lie near the smallest and the largest run mean. ``resamples``
    draws from ``np.random.default_rng(seed)``: deterministic. The interval lies within the
    values' range (a percentile interval of means) and is clipped to ``bounds`` (the quantity's
    range: ``(0, inf)`` for a distance, ``(0, T)`` for a time within an episode of ``T`` s).
    ``(m, m)`` for a single value, NaNs for none.
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    ok = np.isfinite(x)
    g = None if groups is None else np.asarray(groups).ravel()[ok]
    x = x[ok]
    if len(x) == 0:
        return math.nan, math.nan
    if len(x) == 1 or np.all(x == x[0]):
        m = float(np.clip(x[0], *bounds))
        return m, m
    key = (x.tobytes(), None if g is None else (g.dtype.str, g.tobytes()), tuple(map(float, bounds)),
           float(confidence), int(resamples), int(seed))
    if key not in _BOOTSTRAP_CACHE:  # summaries are asked for again by every table, file and figure
        if len(_BOOTSTRAP_CACHE) >= 4096:
            _BOOTSTRAP_CACHE.clear()
        _BOOTSTRAP_CACHE[key] = _bootstrap(x, g, bounds, confidence, int(resamples), int(seed))
    return _BOOTSTRAP_CACHE[key]


_BOOTSTRAP_CACHE: dict[tuple, tuple[float, float]] = {}


def _bootstrap(x: np.ndarray, g: np.ndarray | None, bounds, confidence: float, resamples: int,
               seed: int) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    alpha = 0.5 * (1.0 - confidence)
    labels = None if g is None else np.unique(g)
    if labels is None or len(labels) < 2:
        n = len(x)
        chunk = max(1, _BOOTSTRAP_CHUNK // n)
        means = np.concatenate([x[rng.integers(0, n, size=(min(chunk, resamples - b), n))].mean(axis=1)
                                for b in range(0, resamples, chunk)])
    else:
        parts = [x[g == lab] for lab in labels]
        r, sizes = len(parts), np.array([len(p) for p in parts])
        width = int(sizes.max())
        padded = np.zeros((r, width))
        for k, p in enumerate(parts):
            padded[k, :len(p)] = p
        chunk = max(1, _BOOTSTRAP_CHUNK // (r * width))
        out = []
        equal = bool(np.all(sizes == width))
        for b in range(0, resamples, chunk):
            m = min(chunk, resamples - b)
            runs = rng.integers(0, r, size=(m, r))  # the drawn runs
            n_drawn = sizes[runs]  # (m, r) episodes in each drawn run
            within = rng.integers(0, n_drawn[..., None], size=(m, r, width))  # episodes drawn within each
            vals = padded[runs[..., None], within]
            if not equal:  # as many draws as the run has episodes
                vals = np.where(np.arange(width) < n_drawn[..., None], vals, 0.0)
            out.append(vals.sum(axis=(1, 2)) / n_drawn.sum(axis=1))
        means = np.concatenate(out)
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    lo, hi = float(np.clip(lo, *bounds)), float(np.clip(hi, *bounds))
    return lo, hi
