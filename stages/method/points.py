"""Points, occupancy weights and the aggregation operators Pi and PiOmega (SPEC section 2).

Tabular domains: the points are the distinct visited triples (w, s, a); `sample_point` (T,) maps
every demonstration step to its point and `mu` (n,) is `(1/N) sum gamma^t` over the steps mapped to
a point (Algorithm 1, step 1).

Aggregation of a Q-feature vector q (n,):
- `Qhat(s, w) = sum_{j in N_w(s)} pi_w(a_j|s) q_j / sum_{j in N_w(s)} pi_w(a_j|s)`, the policy
  renormalised over the visited actions of (w, s) (`group_op`, one row per visited (w, s));
- `Vhat(s) = sum_{w'} pi_Omega(w'|s) Qhat(s, w')` over the options visited at s, pi_Omega
  renormalised over them (`state_op`, one row per visited state);
- `Pi` (n x n): row i is `Qhat(s_i, w_i)`; `PiOmega` (n x n): row i is `Vhat(s_i)`.
All are scipy.sparse CSR matrices; nothing here is dense in n x n. `discounted_incidence` (N x n)
maps point values to discounted trajectory returns (select's C, SPEC sections 5 and 8).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from stages.learners.rollouts import Demonstrations


@dataclass(frozen=True)
class Points:
    option: np.ndarray  # (n,)
    state: np.ndarray  # (n,)
    action: np.ndarray  # (n,)
    mu: np.ndarray  # (n,)
    sample_point: np.ndarray  # (T,)

    @property
    def n(self) -> int:
        return len(self.mu)


def tabular_points(demos: Demonstrations, *, n_states: int, n_actions: int, gamma: float) -> Points:
    """Distinct visited (w, s, a) with weights mu_i = (1/N) sum_{(tau,t) -> i} gamma^t."""
    key = (demos.option * n_states + demos.state) * n_actions + demos.action
    uniq, inverse = np.unique(key, return_inverse=True)
    mu = np.bincount(inverse, weights=gamma ** demos.time.astype(float), minlength=len(uniq))
    mu /= demos.n_trajectories
    return Points(
        option=uniq // (n_states * n_actions),
        state=(uniq // n_actions) % n_states,
        action=uniq % n_actions,
        mu=mu,
        sample_point=inverse.astype(np.int64),
    )


@dataclass(frozen=True)
class Aggregation:
    group_keys: np.ndarray  # (G,) key w * S + s of each visited (w, s)
    group_of_point: np.ndarray  # (n,)
    group_op: sp.csr_matrix  # (G, n): row g gives Qhat(s, w)
    state_ids: np.ndarray  # (Sv,) visited states, sorted
    state_of_point: np.ndarray  # (n,) row of state_op for each point
    state_op: sp.csr_matrix  # (Sv, n): row gives Vhat(s)
    pi: sp.csr_matrix  # (n, n)
    pi_omega: sp.csr_matrix  # (n, n)
    n_states: int

    def advantage_rows(self, option: np.ndarray, state: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """Rows `Qhat(s, w) - Vhat(s)` as linear functionals of q, for (w, s) pairs (r,).

        Returns the (r', n) matrix for the pairs whose (w, s) was visited and the (r,) mask of
        those pairs; a pair never visited has no estimate of Q_Omega(s, w).
        """
        key = option * self.n_states + state
        pos = np.searchsorted(self.group_keys, key)
        pos = np.minimum(pos, len(self.group_keys) - 1)
        ok = self.group_keys[pos] == key
        srow = np.searchsorted(self.state_ids, state)
        srow = np.minimum(srow, len(self.state_ids) - 1)
        ok &= self.state_ids[srow] == state
        B = self.group_op[pos[ok]] - self.state_op[srow[ok]]
        return sp.csr_matrix(B), ok


def row_normalise(M: sp.csr_matrix) -> sp.csr_matrix:
    """Divide each row by its sum (along the row, SPEC section 10)."""
    sums = np.asarray(M.sum(axis=1)).ravel()
    return sp.csr_matrix(sp.diags(1.0 / sums) @ M)


def tabular_aggregation(
    points: Points, *, pi_at_points: np.ndarray, pi_omega_table: np.ndarray
) -> Aggregation:
    """Build Pi and PiOmega over the points.

    pi_at_points (n,): pi_{w_i}(a_i | s_i); pi_omega_table (S, K): pi_Omega(w | s).
    """
    S, K = pi_omega_table.shape
    n = points.n
    gkey = points.option * S + points.state
    group_keys, group_of_point = np.unique(gkey, return_inverse=True)
    G = len(group_keys)
    group_op = row_normalise(sp.csr_matrix((pi_at_points, (group_of_point, np.arange(n))), shape=(G, n)))
    state_ids, state_of_group = np.unique(group_keys % S, return_inverse=True)
    group_option = group_keys // S
    weights = pi_omega_table[group_keys % S, group_option]
    W = row_normalise(sp.csr_matrix((weights, (state_of_group, np.arange(G))), shape=(len(state_ids), G)))
    state_op = sp.csr_matrix(W @ group_op)
    state_of_point = state_of_group[group_of_point]
    return Aggregation(
        group_keys=group_keys,
        group_of_point=group_of_point,
        group_op=group_op,
        state_ids=state_ids,
        state_of_point=state_of_point,
        state_op=state_op,
        pi=sp.csr_matrix(group_op[group_of_point]),
        pi_omega=sp.csr_matrix(state_op[state_of_point]),
        n_states=S,
    )


@dataclass(frozen=True)
class Arrivals:
    """Arrival rows of the termination condition (SPEC section 3, step 2): option w_t arriving at
    s_{t+1}, weight mu1 = gamma^t / N, merged over identical (w, s')."""

    option: np.ndarray  # (r,)
    state: np.ndarray  # (r,)
    mu1: np.ndarray  # (r,)


def tabular_arrivals(demos: Demonstrations, *, n_states: int, gamma: float) -> Arrivals:
    """Every step t whose next step t+1 is in the demonstration gives an arrival (w_t, s_{t+1})."""
    T = len(demos.state)
    has_next = np.ones(T, dtype=bool)
    has_next[demos.offsets[1:] - 1] = False
    t_idx = np.flatnonzero(has_next)
    key = demos.option[t_idx] * n_states + demos.state[t_idx + 1]
    uniq, inverse = np.unique(key, return_inverse=True)
    mu1 = np.bincount(inverse, weights=gamma ** demos.time[t_idx].astype(float), minlength=len(uniq))
    return Arrivals(option=uniq // n_states, state=uniq % n_states, mu1=mu1 / demos.n_trajectories)


@dataclass(frozen=True)
class NeighbourAggregation:
    """Continuous aggregation (SPEC section 2): every sample is a point; `Qhat(x, w)` is the plain
    mean of q over the `knn` samples of option w nearest to x in scaled state space (the actions
    were drawn from the policy, so no density weights); `Vhat(x) = sum_w pi_Omega(w|x) Qhat(x, w)`
    over the options that have samples, pi_Omega renormalised over them."""

    coords: np.ndarray  # (n, d) scaled states of the points
    option: np.ndarray  # (n,)
    n_options: int
    knn: int

    def nearest(self, query: np.ndarray) -> list[np.ndarray | None]:
        """For every option w, the (m, k_w) sample indices of the k_w = min(knn, samples of w)
        samples of option w nearest to each query (m, d), or None for an option without samples.
        One k-d tree query per option, on every core (the same neighbours for any number)."""
        out: list[np.ndarray | None] = []
        for w in range(self.n_options):
            members = np.flatnonzero(self.option == w)
            if len(members) == 0:
                out.append(None)
                continue
            k = min(self.knn, len(members))
            _, nn = cKDTree(self.coords[members]).query(query, k=k, workers=-1)
            out.append(members[nn.reshape(len(query), k)])
        return out

    def q_rows(self, option: np.ndarray, nearest: list[np.ndarray | None]) -> sp.csr_matrix:
        """(m, n) rows giving Qhat(query_j, option_j) for the queries of `nearest`; a row is empty
        for an option with no samples."""
        m = len(option)
        parts = []
        for w, nn in enumerate(nearest):
            ask = np.flatnonzero(option == w)
            if nn is not None and len(ask):
                k = nn.shape[1]
                parts.append((np.repeat(ask, k), nn[ask].ravel(), np.full(len(ask) * k, 1.0 / k)))
        return _rows_matrix(parts, m, len(self.option))

    def v_rows(self, pi_omega: np.ndarray, nearest: list[np.ndarray | None]) -> sp.csr_matrix:
        """(m, n) rows giving Vhat(query_j) with pi_omega (m, K) at the queries of `nearest`."""
        have = np.array([nn is not None for nn in nearest])
        weights = pi_omega * have[None, :]
        weights = weights / weights.sum(axis=1, keepdims=True)
        return _rows_matrix(_weighted_parts(weights, nearest), len(pi_omega), len(self.option))

    def operators(
        self, pi_omega: np.ndarray, nearest: list[np.ndarray | None] | None = None
    ) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """Pi and PiOmega (n, n) over the points, pi_omega (n, K) at the points; `nearest` of the
        points themselves (`nearest(coords)`), found here when not given."""
        nearest = self.nearest(self.coords) if nearest is None else nearest
        return self.q_rows(self.option, nearest), self.v_rows(pi_omega, nearest)

    def advantage_rows(
        self, option: np.ndarray, pi_omega: np.ndarray, nearest: list[np.ndarray | None]
    ) -> sp.csr_matrix:
        """(m, n) rows `Qhat(x_j, w_j) - Vhat(x_j)` for the queries x_j of `nearest`."""
        q, v = self.q_rows(option, nearest), self.v_rows(pi_omega, nearest)
        return sp.csr_matrix(q - v)


def at_rows(nearest: list[np.ndarray | None], rows: np.ndarray) -> list[np.ndarray | None]:
    """`NeighbourAggregation.nearest` for a subset of its queries (the same neighbours)."""
    return [None if nn is None else nn[rows] for nn in nearest]


def _weighted_parts(weights: np.ndarray, nearest: list[np.ndarray | None]) -> list[tuple]:
    """COO parts (rows, cols, vals) of sum_w diag(weights[:, w]) Qhat(., w), weights (m, K); zero
    weights left out (as a product with a diagonal matrix drops them)."""
    parts = []
    for w, nn in enumerate(nearest):
        if nn is None:
            continue
        k = nn.shape[1]
        vals = np.repeat(weights[:, w] / k, k)
        keep = vals != 0
        parts.append((np.repeat(np.arange(len(weights)), k)[keep], nn.ravel()[keep], vals[keep]))
    return parts


def _rows_matrix(parts: list[tuple], m: int, n: int) -> sp.csr_matrix:
    """The (m, n) CSR matrix of COO parts (rows, cols, vals), sorted within rows."""
    if not parts:
        return sp.csr_matrix((m, n))
    rows, cols, vals = (np.concatenate(x) for x in zip(*parts, strict=True))
    out = sp.csr_matrix((vals, (rows, cols)), shape=(m, n))
    out.sort_indices()
    return out


def discounted_incidence(
    sample_point: np.ndarray,
    traj: np.ndarray,
    time: np.ndarray,
    *,
    n_traj: int,
    n_points: int,
    gamma: float,
    start: int = 0,
) -> sp.csr_matrix:
    """C (N, n) with C[tau, i] = sum over steps t >= start of tau at point i of gamma^(t - start)."""
    keep = time >= start
    return sp.csr_matrix(
        (gamma ** (time[keep] - start).astype(float), (traj[keep], sample_point[keep])),
        shape=(n_traj, n_points),
    )
