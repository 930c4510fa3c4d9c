"""Phase 2: reward features by option reward shaping (paper section 4, Algorithm 1 steps 8-9).

Shapes: phi (n, p) Q-features; pi, pi_omega (n, n) sparse aggregation operators; beta (n,) the
termination probability beta_{w_i}(s_i) at each point.

`--shaping paper`: Psi_raw = (I - Pi) Phi + diag(beta) (Pi - PiOmega) Phi, i.e. row i is
`R'_w(s,a) = Q_U(s,w,a) - sum_a' pi_w(a'|s) Q_U(s,w,a') + beta_w(s) A_Omega(s,w)`.
`--shaping exact`: Psi_raw = (I - Pi) Phi, the within-option advantage, which is potential-based
shaping of the (state, running option) chain with potential Q_Omega (SPEC section 4).
Psi (n, p2) is an orthonormal basis of range(Psi_raw).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from stages.method.phase1 import numerical_rank

ABSOLUTE_FLOOR = 1e-10


def memory_bytes(n: int, p: int, *, reduced: bool, nnz: int = 0, rank: int = 0) -> int:
    """Estimated peak memory of phase 2 for n points and p Q-features, from the sizes alone.
    Dense: Phi (n, p) as read, Pi Phi, Psi_raw and the SVD's U with its workspace, about five
    n x p float64 arrays. Reduced (no Psi): the row space Q (n, r) read, the complement's
    n x (r + 64) columns four times over, and the sparse LU of L (nnz non-zeros) at a tenfold fill
    of 12-byte entries."""
    if reduced:
        return 8 * n * (rank + 4 * (rank + 64)) + 120 * nnz
    return 5 * 8 * n * p


def shaped_reward_features(
    phi: np.ndarray, *, pi: sp.spmatrix, pi_omega: sp.spmatrix, beta: np.ndarray, shaping: str
) -> np.ndarray:
    """Psi_raw (n, p) from the Q-features (paper's option reward shaping)."""
    pi_phi = pi @ phi
    raw = phi - pi_phi
    if shaping == "paper":
        raw = raw + beta[:, None] * (pi_phi - pi_omega @ phi)
    elif shaping != "exact":
        raise ValueError(f"unknown shaping '{shaping}': choose paper or exact")
    return raw


@dataclass(frozen=True)
class RewardFeatures:
    psi: np.ndarray  # (n, p2) orthonormal
    singular_values: np.ndarray  # (p,) of Psi_raw
    dropped: int  # p - p2: directions of Psi_raw that are numerically zero


def orthonormal_range(raw: np.ndarray, *, range_tol: float) -> RewardFeatures:
    """Orthonormal basis of range(raw) by SVD, keeping singular values above range_tol * max and
    above ABSOLUTE_FLOOR (the columns of Phi have unit norm, so Psi_raw is of order one and a
    feature below the floor is rounding noise of an exact zero)."""
    if raw.shape[1] == 0:
        return RewardFeatures(np.zeros((raw.shape[0], 0)), np.zeros(0), 0)
    U, sv, _ = scipy.linalg.svd(raw, full_matrices=False)
    rank = min(numerical_rank(sv, range_tol), int(np.sum(sv > ABSOLUTE_FLOOR)))
    return RewardFeatures(U[:, :rank].copy(), sv, raw.shape[1] - rank)
