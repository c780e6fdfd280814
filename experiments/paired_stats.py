"""Paired statistics for the planner bench: medians of per-pair ratios with cluster-bootstrap intervals, and
the paired tests of an ablation (Wilcoxon signed-rank, exact McNemar).

The pairs of the bench are (problem, repeat): the repeats of one problem share its row and goal, so they are
not independent. The bootstrap therefore resamples problems (clusters) with all their repeats, not pairs
one by one, which would give intervals that are too narrow. Percentile intervals of the median, seeded.
The signed-rank and McNemar tests, as textbooks state them, take the pairs as independent: across repeats
of one problem they are not, so their p-values are optimistic; the bootstrap intervals are the honest
figure when the two disagree.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BootstrapConfig", "cluster_bootstrap_ci", "paired_ratio", "paired_test", "mcnemar_exact"]


@dataclass(frozen=True, slots=True)
class BootstrapConfig:
    """``resamples`` bootstrap draws (2000: the Monte-Carlo error of a 95 % percentile bound is then well
    below the spread of 20–50 problems); ``level`` of the interval; ``seed`` of the resampling."""

    resamples: int = 2000
    level: float = 0.95
    seed: int = 0

    def __post_init__(self):
        if int(self.resamples) < 1:
            raise ValueError(f"BootstrapConfig.resamples: must be >= 1, got {self.resamples}")
        if not 0.0 < self.level < 1.0:
            raise ValueError(f"BootstrapConfig.level: in (0, 1), got {self.level}")


def cluster_bootstrap_ci(values: np.ndarray, clusters: np.ndarray, config: BootstrapConfig = BootstrapConfig()
                         ) -> tuple[float, float]:
    """Percentile interval of the median of ``values`` (N,) when whole ``clusters`` (N,) labels are resampled
    with replacement. (nan, nan) for no values."""
    values = np.asarray(values, float)
    clusters = np.asarray(clusters)
    if values.shape != clusters.shape:
        raise ValueError(f"cluster_bootstrap_ci: values {values.shape} and clusters {clusters.shape} differ")
    if not len(values):
        return float("nan"), float("nan")
    labels, inverse = np.unique(clusters, return_inverse=True)
    members = [values[inverse == k] for k in range(len(labels))]
    rng = np.random.default_rng(config.seed)
    picks = rng.integers(0, len(labels), size=(int(config.resamples), len(labels)))
    medians = np.array([np.median(np.concatenate([members[k] for k in row])) for row in picks])
    tail = 50.0 * (1.0 - config.level)
    lo, hi = np.percentile(medians, [tail, 100.0 - tail])
    return float(lo), float(hi)


def paired_ratio(numerator: np.ndarray, denominator: np.ndarray, clusters: np.ndarray,
                 config: BootstrapConfig = BootstrapConfig()) -> dict:
    """Median of the per-pair ratios numerator/denominator, its ``ci95`` [low, high] (cluster bootstrap) and
    ``n`` pairs; None values when there are no pairs."""
    a, b = np.asarray(numerator, float), np.asarray(denominator, float)
    if a.shape != b.shape:
        raise ValueError(f"paired_ratio: numerator {a.shape} and denominator {b.shape} differ")
    if np.any(b <= 0):
        raise ValueError("paired_ratio: every denominator must be > 0")
    if not len(a):
        return {"median": None, "ci95": [None, None], "n": 0}
    r = a / b
    lo, hi = cluster_bootstrap_ci(r, clusters, config)
    return {"median": round(float(np.median(r)), 4), "ci95": [round(lo, 4), round(hi, 4)], "n": int(len(r))}


def paired_test(x: np.ndarray, y: np.ndarray) -> dict:
    """Wilcoxon signed-rank test of paired samples x, y (N,): ``median_difference`` (x − y), two-sided
    ``p_value`` (1.0 when every difference is 0, None for no pairs) and ``n``."""
    from scipy.stats import wilcoxon

    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.shape != y.shape:
        raise ValueError(f"paired_test: x {x.shape} and y {y.shape} differ")
    if not len(x):
        return {"median_difference": None, "p_value": None, "n": 0}
    d = x - y
    p = 1.0 if np.all(d == 0) else float(wilcoxon(x, y).pvalue)
    return {"median_difference": round(float(np.median(d)), 4), "p_value": round(p, 6), "n": int(len(d))}


def mcnemar_exact(ok_a: np.ndarray, ok_b: np.ndarray) -> dict:
    """Exact McNemar test of paired successes: the discordant pairs ``a_only`` and ``b_only`` and the
    two-sided binomial ``p_value`` of a_only among them at 1/2 (1.0 when there are none)."""
    from scipy.stats import binomtest

    a, b = np.asarray(ok_a, bool), np.asarray(ok_b, bool)
    if a.shape != b.shape:
        raise ValueError(f"mcnemar_exact: ok_a {a.shape} and ok_b {b.shape} differ")
    a_only, b_only = int(np.count_nonzero(a & ~b)), int(np.count_nonzero(b & ~a))
    p = 1.0 if a_only + b_only == 0 else float(binomtest(a_only, a_only + b_only, 0.5).pvalue)
    return {"a_only": a_only, "b_only": b_only, "p_value": round(p, 6), "n": int(len(a))}
