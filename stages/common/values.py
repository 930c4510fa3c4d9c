"""What a score over the demonstrated (option, state, action) points knows about the task: its
agreement with the optimal advantage A*(s, a) of the task's own reward (issue 27; docs/choices.md,
"What the values know").

Each point i has a state s_i, a score x_i (the recovered value, its negation, the demonstrated
count or share, the fitted expert's log-probability) and the task's A*(s_i, a_i) <= 0. Two
measures, each with its uncertainty clustered by state (the points of one state are not
independent: a state's values come from one fit):

- `auc`: how well x separates the demonstrated optimal actions (A* >= -tol) from the noisy
  expert's others: the probability that a random optimal point scores above a random other one
  (ties half), the Mann-Whitney statistic;
- `within_state_order`: how well x orders the actions demonstrated at one state: over every pair
  of points of one state whose A* differ, the probability that the better one scores higher
  (ties half).

`cluster_bootstrap` resamples states with replacement (every point of a drawn state) for a
standard error and a two-sided p-value against 0.5 (chance); `logistic_lr` asks whether a score
adds to others in a logistic model of "optimal" (a likelihood-ratio test, which treats the points
as independent, so its p is optimistic).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.special import expit
from scipy.stats import chi2, rankdata

OPTIMAL_TOL = 1e-9  # A* at or above -tol (times the reward's scale) counts as an optimal action


def auc(score: np.ndarray, positive: np.ndarray) -> float:
    """P(score of a positive > score of a negative) + P(tie) / 2 (nan without both kinds):
    score (n,), positive (n,) bool; by ranks, O(n log n)."""
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(score)  # ties get their mean rank: a tie counts one half
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def within_state_order(score: np.ndarray, advantage: np.ndarray, state: np.ndarray) -> float:
    """Over every pair of points of one state whose advantages differ, the share in which the
    point of larger advantage has the larger score (ties in score half); nan without such pairs.
    score, advantage, state (n,)."""
    order = np.argsort(state, kind="stable")
    s, x, adv = state[order], score[order], advantage[order]
    starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
    ends = np.r_[starts[1:], len(s)]
    agree, pairs = 0.0, 0
    for lo, hi in zip(starts, ends, strict=True):  # per state: a few points each
        if hi - lo < 2:
            continue
        dx = np.sign(x[lo:hi, None] - x[None, lo:hi])
        da = np.sign(adv[lo:hi, None] - adv[None, lo:hi])
        mine = np.triu(da != 0, k=1)
        pairs += int(mine.sum())
        agree += float(np.sum((dx * da)[mine] > 0) + 0.5 * np.sum((dx == 0) & mine))
    return agree / pairs if pairs else float("nan")


def cluster_bootstrap(
    statistic: Callable[[np.ndarray], float],
    clusters: np.ndarray,
    *,
    n_boot: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(n_boot,) the statistic of point indices (m,) -> float on resamples that draw the clusters
    (n,) labels with replacement, each drawn cluster bringing all its points."""
    labels, inverse = np.unique(clusters, return_inverse=True)
    members = np.split(np.argsort(inverse, kind="stable"), np.cumsum(np.bincount(inverse))[:-1])
    out = np.empty(n_boot)
    for b in range(n_boot):
        draw = rng.integers(len(labels), size=len(labels))
        out[b] = statistic(np.concatenate([members[c] for c in draw]))
    return out


def against_chance(estimate: float, boot: np.ndarray) -> dict:
    """The estimate, its bootstrap standard error and a two-sided p-value against 0.5: twice the
    share of resamples on the other side of 0.5 (at least 1 / n_boot)."""
    boot = boot[np.isfinite(boot)]
    if not np.isfinite(estimate) or len(boot) < 2:
        return {"value": None, "se": None, "p": None}
    side = boot <= 0.5 if estimate > 0.5 else boot >= 0.5
    p = min(1.0, max(2.0 * float(side.mean()), 1.0 / len(boot)))
    return {"value": float(estimate), "se": float(boot.std(ddof=1)), "p": p}


def logistic_fit(X: np.ndarray, y: np.ndarray, *, ridge: float = 1e-8, iterations: int = 100) -> np.ndarray:
    """Logistic regression of y (n,) bool on X (n, k) (a column of ones included by the caller) by
    Newton's method with a tiny ridge (separable data stay finite); the coefficients (k,)."""
    w = np.zeros(X.shape[1])
    for _ in range(iterations):
        p = expit(X @ w)
        grad = X.T @ (y - p) - ridge * w
        hess = (X * (p * (1 - p))[:, None]).T @ X + ridge * np.eye(X.shape[1])
        step = np.linalg.solve(hess, grad)
        w += step
        if np.abs(step).max() < 1e-10:
            break
    return w


def log_likelihood(X: np.ndarray, y: np.ndarray, w: np.ndarray) -> float:
    z = X @ w
    return float(np.sum(np.where(y, -np.logaddexp(0.0, -z), -np.logaddexp(0.0, z))))


def standardised(x: np.ndarray) -> np.ndarray:
    sd = x.std()
    return (x - x.mean()) / sd if sd > 0 else np.zeros_like(x)


def logistic_lr(base: list[np.ndarray], extra: np.ndarray, y: np.ndarray) -> dict:
    """Does `extra` (n,) add to the `base` scores in a logistic model of y (n,) bool? The
    likelihood-ratio statistic 2 (ll(base + extra) - ll(base)) and its chi-squared(1) p-value
    (standardised columns and an intercept)."""
    ones = np.ones((len(y), 1))
    X0 = np.hstack([ones, *[standardised(b)[:, None] for b in base]])
    X1 = np.hstack([X0, standardised(extra)[:, None]])
    lr = max(
        0.0, 2.0 * (log_likelihood(X1, y, logistic_fit(X1, y)) - log_likelihood(X0, y, logistic_fit(X0, y)))
    )
    return {"lr": lr, "p": float(chi2.sf(lr, 1))}


def values_information(
    scores: dict[str, np.ndarray],
    advantage: np.ndarray,
    state: np.ndarray,
    *,
    n_boot: int = 200,
    seed: int = 0,
    added_to: tuple[str, ...] = (),
) -> dict:
    """Per score (name -> (n,) over the points): the AUC separating the optimal points (A* >=
    -OPTIMAL_TOL times the advantages' scale) from the others and the within-state order, each
    with its state-clustered bootstrap s.e. and p against chance (`against_chance`); and, for
    every score not in `added_to`, whether it adds to the `added_to` scores in a logistic model
    (`logistic_lr`). advantage, state (n,). The points' counts: optimal, other, states."""
    scale = max(1.0, float(np.abs(advantage).max()))
    optimal = advantage >= -OPTIMAL_TOL * scale
    rng = np.random.default_rng(seed)
    out: dict = {
        "points": int(len(state)),
        "optimal": int(optimal.sum()),
        "states": int(len(np.unique(state))),
        "scores": {},
    }
    for name, x in scores.items():
        boot_auc = cluster_bootstrap(lambda i, x=x: auc(x[i], optimal[i]), state, n_boot=n_boot, rng=rng)
        boot_order = cluster_bootstrap(
            lambda i, x=x: within_state_order(x[i], advantage[i], state[i]), state, n_boot=n_boot, rng=rng
        )
        row = {
            "auc": against_chance(auc(x, optimal), boot_auc),
            "within_state": against_chance(within_state_order(x, advantage, state), boot_order),
        }
        if added_to and name not in added_to and optimal.any() and (~optimal).any():
            row["adds_to"] = {"scores": list(added_to)} | logistic_lr(
                [scores[b] for b in added_to], x, optimal
            )
        out["scores"][name] = row
    return out
