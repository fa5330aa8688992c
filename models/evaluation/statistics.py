"""How sure a comparison over evaluation pairs is: a paired bootstrap of ours against BC.

The same pairs go to both planners, so the comparison is *paired*: resampling pairs (with
replacement) and recomputing both means on each resample keeps the pair-to-pair variation of the
terrain, which moves both planners alike, out of the interval. The percentile interval of
``resamples`` such draws is reported at ``level`` (95 %), for the mean difference in metres and for
the relative figure the paper reports, ``1 - mean(ours) / mean(bc)`` in percent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrains.errors import NoeError

RESAMPLES = 10_000
"""Bootstrap resamples: the interval's ends move by well under a tenth of a percent between seeds."""


@dataclass(frozen=True)
class PairedComparison:
    """A planner (``b``) against a reference (``a``) on the same pairs; lower is better for both."""

    n: int
    """Pairs both planners answered."""
    mean_a: float
    """Mean of the reference (BC)."""
    mean_b: float
    """Mean of the compared planner (ours)."""
    difference: float
    """mean(a - b): how much lower b is, in the metric's unit."""
    difference_ci: tuple[float, float]
    """Bootstrap interval of ``difference``."""
    lower_pct: float
    """100 (1 - mean_b / mean_a): how much lower b is, in percent of a."""
    lower_pct_ci: tuple[float, float]
    """Bootstrap interval of ``lower_pct``."""


def paired_bootstrap(a: np.ndarray, b: np.ndarray, *, resamples: int = RESAMPLES, level: float = 0.95,
                     seed: int = 0) -> PairedComparison:
    """Compare per-pair values ``b`` against ``a`` (both (n,)); pairs where either is NaN are dropped."""
    a, b = np.asarray(a, dtype=np.float64).ravel(), np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise NoeError(f"paired values need one value per pair for both planners, got {a.shape} and {b.shape}")
    if not 0 < level < 1 or resamples < 1:
        raise NoeError(f"need 0 < level < 1 and resamples >= 1, got {level} and {resamples}")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if len(a) == 0:
        raise NoeError("no pair has a value for both planners: nothing to compare")
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(a), size=(resamples, len(a)))
    mean_a, mean_b = a[draws].mean(axis=1), b[draws].mean(axis=1)
    tails = [(1 - level) / 2, (1 + level) / 2]

    def interval(values: np.ndarray) -> tuple[float, float]:
        lo, hi = np.quantile(values, tails)
        return float(lo), float(hi)

    return PairedComparison(
        n=len(a), mean_a=float(a.mean()), mean_b=float(b.mean()),
        difference=float((a - b).mean()), difference_ci=interval(mean_a - mean_b),
        lower_pct=float(100.0 * (1.0 - b.mean() / a.mean())),
        lower_pct_ci=interval(100.0 * (1.0 - mean_b / mean_a)),
    )
