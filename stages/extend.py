"""Extend: the recovered reward at state-action pairs no demonstration visited (paper section 7.2).

Kernel k-NN regression with the Gaussian kernel
`K((s,a),(s',a')) = exp(-||s-s'||^2 / (2 sigma_S^2) - ||a-a'||^2 / (2 sigma_A^2))`: coordinates
are scaled by 1/sigma first, so the kernel's order is the Euclidean order of a k-d tree
(scipy.spatial.cKDTree), and `R(x) = sum_j K(x, x_j) R_j / sum_j K(x, x_j)` over the k nearest
support points.

Four rooms (tabular): each option's reward R_w(s, a) is known at its visited points; the rest is
zero (`--method zero`) or kernel k-NN over (row, column, one-hot action) within the option
(`--method knn`). The merged reward is `R(s, a) = sum_w pi_Omega(w|s) R_w(s, a)` (paper section 6).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def kernel_knn(support: np.ndarray, values: np.ndarray, query: np.ndarray, *, k: int) -> np.ndarray:
    """Kernel k-NN regression on pre-scaled coordinates.

    support (m, d), values (m,), query (q, d) -> (q,). The weights exp(-||x - x_j||^2 / 2) are taken
    relative to the nearest neighbour so that far queries do not underflow to 0/0.
    """
    if support.shape[1] != query.shape[1]:
        raise ValueError(f"query has dimension {query.shape[1]}, the model {support.shape[1]}")
    return _kernel_average(cKDTree(support), values, query, k)


def _kernel_average(tree: cKDTree, values: np.ndarray, query: np.ndarray, k: int) -> np.ndarray:
    k = min(k, len(values))
    dist, idx = tree.query(query, k=k)
    dist, idx = dist.reshape(len(query), k), idx.reshape(len(query), k)
    weight = np.exp(-0.5 * (dist**2 - dist[:, :1] ** 2))
    return (weight * values[idx]).sum(axis=1) / weight.sum(axis=1)


def tabular_coordinates(
    cells: np.ndarray, actions: np.ndarray, *, n_actions: int, sigma_s: float, sigma_a: float
) -> np.ndarray:
    """(n, 2 + A) scaled coordinates (row, column) / sigma_S and one-hot(a) / sigma_A."""
    return np.hstack([cells / sigma_s, np.eye(n_actions)[actions] / sigma_a])


def extend_tabular(
    *,
    option: np.ndarray,
    state: np.ndarray,
    action: np.ndarray,
    reward: np.ndarray,
    cells: np.ndarray,
    n_options: int,
    n_actions: int,
    method: str,
    k: int,
    sigma_s: float,
    sigma_a: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Option-wise reward tables (K, S, A) and the visited mask (K, S, A) from point rewards (n,)."""
    S = len(cells)
    table = np.zeros((n_options, S, n_actions))
    visited = np.zeros((n_options, S, n_actions), dtype=bool)
    table[option, state, action] = reward
    visited[option, state, action] = True
    if method == "zero":
        return table, visited
    if method != "knn":
        raise ValueError(f"unknown extension method '{method}': choose zero or knn")
    all_s = np.repeat(np.arange(S), n_actions)
    all_a = np.tile(np.arange(n_actions), S)
    for w in range(n_options):
        mine = option == w
        if not mine.any():
            continue
        support = tabular_coordinates(
            cells[state[mine]], action[mine], n_actions=n_actions, sigma_s=sigma_s, sigma_a=sigma_a
        )
        todo = ~visited[w, all_s, all_a]
        query = tabular_coordinates(
            cells[all_s[todo]], all_a[todo], n_actions=n_actions, sigma_s=sigma_s, sigma_a=sigma_a
        )
        table[w, all_s[todo], all_a[todo]] = kernel_knn(support, reward[mine], query, k=k)
    return table, visited


def merge_options(table: np.ndarray, pi_omega: np.ndarray) -> np.ndarray:
    """R(s, a) = sum_w pi_Omega(w|s) R_w(s, a): table (K, S, A), pi_omega (S, K) -> (S, A)."""
    return np.einsum("sw,wsa->sa", pi_omega, table)


class RewardModel:
    """The extended continuous reward R(s, a) of `/extend` (car on the hill).

    Support points: states (n, d), actions (n,), values (n,). Coordinates are scaled per dimension
    by `state_scale` (d,) and `action_scale`, then by 1/sigma_S and 1/sigma_A, so the kernel's
    order is the k-d tree's Euclidean order. Call it on states (m, d) and actions (m,).
    """

    def __init__(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        values: np.ndarray,
        *,
        state_scale: np.ndarray,
        action_scale: float,
        sigma_s: float,
        sigma_a: float,
        k: int,
    ) -> None:
        self.state_scale = np.asarray(state_scale, float)
        self.action_scale, self.sigma_s, self.sigma_a, self.k = float(action_scale), sigma_s, sigma_a, k
        self.values = np.asarray(values, float)
        self._support = self.coordinates(states, actions)
        self._tree = cKDTree(self._support)

    @property
    def state_dim(self) -> int:
        return len(self.state_scale)

    def coordinates(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        states = np.asarray(states, float)
        actions = np.asarray(actions, float)
        if states.ndim != 2 or states.shape[1] != self.state_dim:
            raise ValueError(
                f"the reward model takes states of shape (m, {self.state_dim}), got {states.shape}"
            )
        if actions.shape != (len(states),):
            raise ValueError(f"the reward model takes actions of shape ({len(states)},), got {actions.shape}")
        s = states / self.state_scale / self.sigma_s
        a = actions[:, None] / self.action_scale / self.sigma_a
        return np.hstack([s, a])

    def __call__(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return _kernel_average(self._tree, self.values, self.coordinates(states, actions), self.k)
