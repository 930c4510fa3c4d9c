"""Statistics behind the reproduction report: each of the paper's claims as a number with its
standard error and a verdict (SPEC section 7, issue 4).

A claim "A is better than B" agrees when the difference of the per-run means exceeds twice its
standard error, disagrees when it is below minus twice, and is inconclusive in between.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Comparison:
    difference: float  # mean(A) - mean(B), in the units of the returns
    standard_error: float

    @property
    def verdict(self) -> str:
        if self.difference > 2 * self.standard_error:
            return "agree"
        if self.difference < -2 * self.standard_error:
            return "disagree"
        return "inconclusive"

    def text(self) -> str:
        return f"{self.difference:+.3g} ± {self.standard_error:.2g}"


def per_run_mean(returns: np.ndarray) -> np.ndarray:
    """(runs,) the mean over episodes or iterations of each run's curve (runs, T): the area under it."""
    return np.asarray(returns, float).mean(axis=1)


def compare_runs(a: np.ndarray, b: np.ndarray) -> Comparison:
    """A against B from per-run values (runs_a,), (runs_b,), independent runs."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b)) if len(a) > 1 and len(b) > 1 else 0.0
    return Comparison(float(a.mean() - b.mean()), float(se))


def iterations_to_reach(returns: np.ndarray, target: float) -> np.ndarray:
    """(runs,) the first iteration (1-based) from which a run's return stays >= target, or
    T + 1 when it never settles there; returns (runs, T)."""
    ok = np.asarray(returns) >= target
    T = ok.shape[1]
    out = np.full(ok.shape[0], T + 1)
    for r in range(ok.shape[0]):
        bad = np.flatnonzero(~ok[r])
        out[r] = 1 if len(bad) == 0 else (bad[-1] + 2 if bad[-1] < T - 1 else T + 1)
    return out


def last_tenth(n: int) -> int:
    """How many of n episodes or iterations make "the last 10%" the summaries report: n // 10,
    at least one."""
    return max(1, n // 10)


def normalised_return(r: float, r_random: float | None, r_demonstrator: float | None) -> float | None:
    """(R - R_random) / (R_demonstrator - R_random): 0 is a uniformly random policy's return, 1 the
    demonstrator's (the imitation library's benchmark scale). None when a reference is unknown
    or the demonstrator did no better than random (the scale has no unit)."""
    if r_random is None or r_demonstrator is None or not r_demonstrator > r_random:
        return None
    return float((r - r_random) / (r_demonstrator - r_random))
