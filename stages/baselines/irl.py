"""Baseline IRL methods on a known tabular model: ME-IRL and LPAL (SPEC section 7, issue 4).

Shapes: P[s, a, s'] (S, A, S); features (S, f) of the state reward r(s) = features @ w; `terminal`
(S,) bool marks states where an episode ends on arrival (value 0, no further steps); `p0` (S,)
the start distribution; demonstrations enter through `counts` (S, A), the discounted empirical
visits c(s, a) = (1/N) sum_tau sum_t gamma^t 1[s_t = s, a_t = a].

ME-IRL (Ziebart et al. 2008), in its discounted causal form: the soft-optimal policy
`pi(a|s) = exp(Q(s,a) - V(s))`, `Q = r + gamma P V`, `V = logsumexp_a Q` (scipy's logsumexp),
maximises the discounted log-likelihood `L(w) = sum_{s,a} c(s,a) log pi_w(a|s) - (l2/2) ||w||^2`.
Its exact gradient uses `F = dQ/dw`, the discounted feature expectations from (s, a) under pi:
`F(s,a) = phi(s) + gamma sum_s' P(s'|s,a) sum_a' pi(a'|s') F(s',a')`, one linear solve.

LPAL (Syed, Bowling & Schapire 2008): the linear program over discounted occupancy measures
x(s, a) >= 0 with the Bellman flow constraints, maximising B subject to
B <= sum_{s,a} x(s,a) phi_i(s) - mu_E,i for every feature i (scipy.optimize.linprog, HiGHS).
The recovered reward is the worst-case feature weighting of that max-min game: the dual values
of the B-constraints, a distribution over the features.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog, minimize
from scipy.special import logsumexp, softmax

from stages.common.errors import UserError


def discounted_counts(
    state: np.ndarray,
    action: np.ndarray,
    time: np.ndarray,
    n_traj: int,
    *,
    gamma: float,
    n_states: int,
    n_actions: int,
) -> np.ndarray:
    """(S, A) c(s, a) = (1/N) sum over demonstration steps of gamma^t."""
    c = np.zeros((n_states, n_actions))
    np.add.at(c, (state, action), gamma ** time.astype(float))
    return c / n_traj


def start_distribution(first_states: np.ndarray, n_states: int) -> np.ndarray:
    return np.bincount(first_states, minlength=n_states) / len(first_states)


# --- ME-IRL -------------------------------------------------------------------------------------------


def soft_policy(
    P: np.ndarray,
    r: np.ndarray,
    *,
    gamma: float,
    terminal: np.ndarray,
    tol: float = 1e-12,
    max_iter: int = 500,
) -> tuple[np.ndarray, np.ndarray]:
    """Soft-optimal Q (S, A) and policy (S, A) for the state reward r (S,), by soft policy iteration
    (each step solves the soft Bellman equation of the current policy exactly), starting from and
    checked against soft value iteration's fixed point condition."""
    S, A = r.shape[0], P.shape[1]
    live = ~terminal
    Pl = P * live[None, None, :]  # arrivals in terminal states end the episode: value 0
    pi = np.full((S, A), 1.0 / A)
    for _ in range(max_iter):
        # V = sum_a pi (r + gamma P V - log pi)  ->  (I - gamma P_pi) V = r + H(pi)
        P_pi = np.einsum("sa,sat->st", pi, Pl)
        ent = -np.sum(pi * np.log(np.maximum(pi, 1e-300)), axis=1)
        V = np.linalg.solve(np.eye(S) - gamma * P_pi, r + ent)
        Q = r[:, None] + gamma * Pl @ V
        new = softmax(Q, axis=1)
        if np.max(np.abs(new - pi)) < tol:
            pi = new
            break
        pi = new
    Q = r[:, None] + gamma * Pl @ logsumexp(Q, axis=1)
    return Q, softmax(Q, axis=1)


def feature_expectations_sa(
    P: np.ndarray, pi: np.ndarray, features: np.ndarray, *, gamma: float, terminal: np.ndarray
) -> np.ndarray:
    """F (S, A, f) = discounted feature expectations from (s, a) under pi: dQ/dw.

    F(s, a) = phi(s) + gamma sum_t P_l(t | s, a) G(t) with G the state feature expectations,
    G = sum_b pi(b | .) F(., b), which solve (I - gamma P_pi) G = Phi: one S x S system instead of
    the (S A) x (S A) one of F itself (P_l: arrivals in terminal states end the episode)."""
    Pl = P * (~terminal)[None, None, :]
    P_pi = np.einsum("sa,sat->st", pi, Pl)
    G = np.linalg.solve(np.eye(P.shape[0]) - gamma * P_pi, features)  # (S, f)
    return features[:, None, :] + gamma * np.einsum("sat,tf->saf", Pl, G)


def me_irl_objective(
    w: np.ndarray,
    P: np.ndarray,
    features: np.ndarray,
    counts: np.ndarray,
    *,
    gamma: float,
    terminal: np.ndarray,
    l2: float,
) -> tuple[float, np.ndarray]:
    """L(w) and its exact gradient (the module docstring's formulas)."""
    Q, pi = soft_policy(P, features @ w, gamma=gamma, terminal=terminal)
    logpi = Q - logsumexp(Q, axis=1, keepdims=True)
    F = feature_expectations_sa(P, pi, features, gamma=gamma, terminal=terminal)
    dlog = F - np.einsum("sb,sbf->sf", pi, F)[:, None, :]  # d log pi(a|s) / dw
    value = float(np.sum(counts * logpi)) - 0.5 * l2 * w @ w
    grad = np.einsum("sa,saf->f", counts, dlog) - l2 * w
    return value, grad


def state_visitation(
    P: np.ndarray, pi: np.ndarray, p0: np.ndarray, *, gamma: float, terminal: np.ndarray
) -> np.ndarray:
    """(S,) D(s) = sum_t gamma^t P(s_t = s) from p0 under pi, before any terminal arrival (forward
    direction: D = p0 + gamma P_pi^T D)."""
    S = len(p0)
    P_pi = np.einsum("sa,sat->st", pi, P * (~terminal)[None, None, :])
    return np.linalg.solve((np.eye(S) - gamma * P_pi).T, p0 * ~terminal)


@dataclass(frozen=True)
class MeIrlResult:
    weights: np.ndarray  # (f,)
    reward: np.ndarray  # (S,) r(s) = features @ w
    policy: np.ndarray  # (S, A) soft-optimal policy
    log_likelihood: float
    iterations: int


def me_irl(
    P: np.ndarray,
    features: np.ndarray,
    counts: np.ndarray,
    *,
    gamma: float,
    terminal: np.ndarray,
    l2: float = 1e-3,
    max_iter: int = 200,
) -> MeIrlResult:
    """Maximise the ME-IRL log-likelihood by L-BFGS from w = 0."""

    def neg(w: np.ndarray) -> tuple[float, np.ndarray]:
        v, g = me_irl_objective(w, P, features, counts, gamma=gamma, terminal=terminal, l2=l2)
        return -v, -g

    res = minimize(
        neg,
        np.zeros(features.shape[1]),
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": max_iter, "gtol": 1e-8},
    )
    _, pi = soft_policy(P, features @ res.x, gamma=gamma, terminal=terminal)
    return MeIrlResult(
        weights=res.x,
        reward=features @ res.x,
        policy=pi,
        log_likelihood=-float(res.fun),
        iterations=int(res.nit),
    )


# --- LPAL ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LpalResult:
    occupancy: np.ndarray  # (S, A) x(s, a)
    value: float  # B* = min_i (mu_i(x) - mu_E,i)
    weights: np.ndarray  # (f,) dual values of the feature constraints: the worst-case weighting
    reward: np.ndarray  # (S,) features @ weights
    policy: np.ndarray  # (S, A) x normalised per state (uniform where x = 0)


def lpal(
    P: np.ndarray,
    features: np.ndarray,
    mu_expert: np.ndarray,
    p0: np.ndarray,
    *,
    gamma: float,
    terminal: np.ndarray,
) -> LpalResult:
    """Solve LPAL's linear program; mu_expert (f,) are the expert's discounted feature expectations
    (sums over time, means over trajectories: the same normalisation as x)."""
    S, A, _ = P.shape
    f = features.shape[1]
    n = S * A
    live = ~terminal
    # variables z = [x (S*A), B]; maximise B
    c = np.zeros(n + 1)
    c[-1] = -1.0
    # flow: sum_a x(s', a) - gamma sum_{s,a} P(s'|s,a) x(s,a) = p0(s') for live s'; x = 0 at terminal s
    E = sp.kron(sp.eye(S), np.ones((1, A)))  # (S, S*A)
    T = sp.csr_matrix(P.reshape(n, S).T)  # (S', S*A)
    flow = sp.csr_matrix(E - gamma * T)[np.flatnonzero(live)]
    A_eq = sp.hstack([flow, sp.csr_matrix((flow.shape[0], 1))])
    b_eq = p0[live]
    # B - sum_{s,a} x(s,a) phi_i(s) <= -mu_E,i
    Phi = np.repeat(features, A, axis=0)  # (S*A, f)
    A_ub = sp.hstack([sp.csr_matrix(-Phi.T), sp.csr_matrix(np.ones((f, 1)))])
    b_ub = -mu_expert
    bounds = [(0, 0) if terminal[s] else (0, None) for s in range(S) for _ in range(A)] + [(None, None)]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
    if res.status != 0:
        raise UserError(f"LPAL's linear program failed: {res.message}")
    x = res.x[:n].reshape(S, A)
    weights = -res.ineqlin.marginals  # duals of the <= constraints are non-positive in HiGHS' sign
    totals = x.sum(axis=1, keepdims=True)
    policy = np.where(totals > 0, x / np.where(totals > 0, totals, 1.0), 1.0 / A)
    return LpalResult(
        occupancy=x, value=float(res.x[-1]), weights=weights, reward=features @ weights, policy=policy
    )
