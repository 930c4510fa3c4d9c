"""Phase 1 as a stage (SPEC section 3): points, aggregation and the Q-feature basis from demonstrations.

`phase1_tabular` for domains whose states are indices (four rooms, imported tabular data),
`phase1_samples` for domains whose every sample is a point with k-NN aggregation (car on the
hill, imported continuous data): each domain passes its expert's policy and termination
objects; `phase1_basis` chooses the dense or the reduced path (SPEC section 8). Each returns
`(arrays, info)`: the datasets of /phase1 and its diagnostics.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from stages.common.arrays import Arrays, csr_arrays
from stages.learners.rollouts import Demonstrations
from stages.method import phase1 as p1
from stages.method import reduced
from stages.method.expert import OptionModel, fit_expert
from stages.method.points import (
    NeighbourAggregation,
    at_rows,
    tabular_aggregation,
    tabular_arrivals,
    tabular_points,
)
from stages.method.policies import LinearBoltzmann, LinearGaussian, LinearSigmoid
from stages.method.row_space import FactoredConstraints, X2Factors, scaled_rows


def basis_arrays(
    name: str,
    basis: np.ndarray,
    spaces: p1.NullSpace | reduced.RowSpace,
    pi: sp.spmatrix,
    pi_omega: sp.spmatrix,
) -> Arrays:
    """The datasets of /phase1 that every domain shares: the basis (Phi on the dense path, the
    constraints' row space on the reduced one) under `name`, the spectra, Pi and PiOmega."""
    return {
        name: basis,
        "singular_values": spaces.singular_values,
        "singular_values_x1": spaces.singular_values_x1,
        "singular_values_x2": spaces.singular_values_x2,
        **csr_arrays("pi", pi),
        **csr_arrays("pi_omega", pi_omega),
    }


def basis_info(spaces: p1.NullSpace | reduced.RowSpace, n: int, rank_tol: float, path: str) -> dict:
    """The diagnostics of /phase1 that every domain shares (SPEC section 3)."""
    return {
        "rank": spaces.rank,
        "p": n - spaces.rank,
        "nullity_x1": spaces.nullity_x1,
        "nullity_x2": spaces.nullity_x2,
        "pinned": spaces.pinned,
        "rank_tol": rank_tol,
        "path": path,
    }


AUTO_DENSE_MAX = 3000  # points up to which --path auto keeps the dense reference path


# ... and the work of the dense path's Hessian test, about p k^3 (one k x k eigenproblem per
# feature of Phase 1's p), up to which it does: 1e11 is about a minute here. A continuous import
# of 2,744 steps with 5^4 RBFs and 2 actions (k = 1,252, p at least 1,492) is 3e12: hours on the
# dense path; the same class on 61 steps has p = 0 (k > n: every point is pinned), no work.
AUTO_DENSE_WORK = 1e11


def dense_work(p: int, k: int) -> float:
    """The dense Hessian test's work for p Phase-1 features and k policy parameters: p k^3."""
    return p * float(k) ** 3


def phase1_basis(
    constraints: FactoredConstraints,
    pi: sp.spmatrix,
    pi_omega: sp.spmatrix,
    *,
    rank_tol: float,
    path: str,
    max_bytes: float,
) -> tuple[Arrays, dict]:
    """Phase 1's basis: Phi (dense path, refused beyond max_bytes) or the constraints' row space
    (reduced path, SPEC section 8), with the spectra, Pi and PiOmega, and their diagnostics.
    `auto` takes the dense path up to AUTO_DENSE_MAX points and within max_bytes while the
    dense Hessian test's work p k^3 (`dense_work`: p the Q-features the dense SVD finds, k the
    policy parameters) stays within AUTO_DENSE_WORK; else reduced (after the dense SVD, the
    reduced path factors the constraints again: a second SVD below 3,000 points). info["auto"]
    says why.

    `constraints` holds X1 and X2 by their factors; the reduced path empties it as it copies them
    into its factorisation, so that they are freed early when the caller keeps no other
    reference."""
    n, k = constraints.a1.shape
    auto = None
    if path == "auto":
        if n > AUTO_DENSE_MAX or p1.dense_path_bytes(n) > max_bytes:
            path, auto = "reduced", f"{n:,} points: beyond the dense path's {AUTO_DENSE_MAX:,} or its memory"
        else:
            ns = p1.compatible_q_features(*constraints.materialised(), rank_tol=rank_tol)
            p = ns.phi.shape[1]
            work = f"the Hessian test's work p k^3 = {p:,} x {k:,}^3 = {dense_work(p, k):.2g}"
            if dense_work(p, k) <= AUTO_DENSE_WORK:
                info = basis_info(ns, n, rank_tol, "dense") | {
                    "auto": f"{work}, within {AUTO_DENSE_WORK:.0e}"
                }
                return basis_arrays("phi", ns.phi, ns, pi, pi_omega), info
            del ns
            path, auto = "reduced", f"{work}, above {AUTO_DENSE_WORK:.0e}"
    if path == "reduced":
        rs = reduced.row_space_of(constraints, rank_tol=rank_tol)
        info = basis_info(rs, n, rank_tol, "reduced") | ({"auto": auto} if auto else {})
        return basis_arrays("row_space", rs.q, rs, pi, pi_omega), info
    p1.check_dense_path(n, max_bytes)
    ns = p1.compatible_q_features(*constraints.materialised(), rank_tol=rank_tol)
    return basis_arrays("phi", ns.phi, ns, pi, pi_omega), basis_info(ns, n, rank_tol, "dense")


def phase1_tabular(
    demos: Demonstrations,
    expert: OptionModel,
    *,
    gamma: float,
    rank_tol: float,
    policy_features: np.ndarray | None = None,
    l2: float = 1e-3,
    terminations: bool = True,
    max_bytes: float = float("inf"),
    path: str = "dense",
) -> tuple[Arrays, dict]:
    """Points, aggregation and the Q-feature basis Phi (Algorithm 1, steps 1-7).

    With `policy_features` (S, f), the expert's parameters are first fitted to the demonstrations
    (`--fit-expert`); otherwise the expert's own parameters are used. `terminations=False` drops
    the termination condition (options with fixed terminations, e.g. CR-IRL's single option).
    """
    S = expert.policy.features.shape[0]
    K, A = expert.policy.n_options, expert.policy.n_actions
    fitted = policy_features is not None
    if fitted:
        expert = fit_expert(
            demos,
            policy_features,
            n_options=K,
            n_actions=A,
            temperature_omega=expert.over_options.temperature,
            l2=l2,
        )
    model, term = expert.policy, expert.termination
    pts = tabular_points(demos, n_states=S, n_actions=A, gamma=gamma)
    pi_at = np.exp(model.log_prob(expert.theta, pts.option, pts.state, pts.action))
    pi_omega = expert.pi_omega
    agg = tabular_aggregation(pts, pi_at_points=pi_at, pi_omega_table=pi_omega)
    a1 = scaled_rows(model.grad_log_prob(expert.theta, pts.option, pts.state, pts.action).to_csr(), pts.mu)
    arr = tabular_arrivals(demos, n_states=S, gamma=gamma)
    B, estimated = agg.advantage_rows(arr.option, arr.state)

    def x2_factors() -> X2Factors:
        dbeta = term.grad_beta(expert.vartheta, arr.option[estimated], arr.state[estimated]).to_csr()
        return dbeta, arr.mu1[estimated], B

    constraints = FactoredConstraints(a1, x2_factors if terminations else None)
    basis, basis_info = phase1_basis(
        constraints, agg.pi, agg.pi_omega, rank_tol=rank_tol, path=path, max_bytes=max_bytes
    )
    beta_at = term.beta(expert.vartheta, pts.option, pts.state)
    arrays: Arrays = {
        "points/option": pts.option,
        "points/state": pts.state,
        "points/action": pts.action,
        "points/mu": pts.mu,
        "points/beta": beta_at,
        "sample_point": pts.sample_point,
        "arrivals/option": arr.option,
        "arrivals/state": arr.state,
        "arrivals/mu1": arr.mu1,
        "arrivals/estimated": estimated,
        "theta": expert.theta,
        "vartheta": expert.vartheta,
        "pi_omega_table": pi_omega,
        "policy_features": np.asarray(model.features, float),
        **basis,
    }
    info = {
        "expert_source": "fitted" if fitted else "demos/expert",
        "policy": {
            "kind": "linear-boltzmann",
            "temperature": model.temperature,
            "n_options": K,
            "n_actions": A,
            "n_features": model.n_features,
        },
        "termination": {"kind": "linear-sigmoid" if terminations else "fixed", "n_features": term.n_features},
        "n_points": pts.n,
        "n_theta": model.n_params,
        "n_vartheta": term.n_params if terminations else 0,
        "n_arrivals": int(len(arr.mu1)),
        "arrivals_without_estimate": int((~estimated).sum()),
        **basis_info,
        "aggregation": "tabular",
    }
    return arrays, info


def sample_arrivals(demos: Demonstrations, gamma: float) -> tuple[np.ndarray, ...]:
    """The arrivals of a sample-indexed domain (every step a point): the steps t (r,) with a next
    step in their trajectory, the option w_t (r,), the arrival state's sample index t + 1 (r,) and
    mu1 = gamma^t / N (r,)."""
    has_next = np.ones(len(demos.action), dtype=bool)
    has_next[demos.offsets[1:] - 1] = False
    t_arr = np.flatnonzero(has_next)
    return (
        t_arr,
        demos.option[t_arr],
        t_arr + 1,
        gamma ** demos.time[t_arr].astype(float) / demos.n_trajectories,
    )


def phase1_samples(
    demos: Demonstrations,
    action: np.ndarray,
    coords: np.ndarray,
    make_policy: Callable[[], LinearBoltzmann | LinearGaussian],
    make_termination: Callable[[], LinearSigmoid],
    theta: np.ndarray,
    vartheta: np.ndarray,
    pi_omega: np.ndarray,
    *,
    n_options: int,
    gamma: float,
    knn: int,
    basis: dict,
    policy_features: np.ndarray | None = None,
) -> tuple[Arrays, dict, int]:
    """Points (every sample), k-NN aggregation and the Q-feature basis Phi of a domain whose every
    demonstration step is a point (car on the hill, imported continuous data; SPEC sections 2-3).

    The parametrisations' "state" index is the sample number: `make_policy()` and
    `make_termination()` make the expert's intra-option policy and termination on a feature
    table with one row per sample. Each is called where it is needed and dropped after, so a
    domain whose table is large (car: 0.3 GB at 10^5 points and 401 features) builds it anew
    rather than holding it through the factorisation. action (T,) as the policy reads them,
    coords (T, d) the scaled states of the k-NN aggregation, theta and vartheta flat, pi_omega
    (T, K); `basis`: `phase1_basis`'s rank_tol, path and max_bytes. `policy_features`, when
    given, are stored in /phase1 (else the domain records how to rebuild them). Returns the
    /phase1 arrays, the diagnostics every such domain shares (from n_points on) and the policy's
    number of features."""
    T = len(action)
    idx = np.arange(T)
    mu = gamma ** demos.time.astype(float) / demos.n_trajectories
    agg = NeighbourAggregation(coords, demos.option, n_options, knn)
    nearest = agg.nearest(coords)  # the arrival states are points too: their neighbours are rows
    Pi, PiO = agg.operators(pi_omega, nearest)
    policy = make_policy()
    n_features, n_theta = policy.n_features, policy.n_params
    a1 = scaled_rows(policy.grad_log_prob(theta, demos.option, idx, action).to_csr(), mu)  # X1^T
    del policy
    beta_at_points = make_termination().beta(vartheta, demos.option, idx)
    t_arr, w_arr, s_arr, mu1 = sample_arrivals(demos, gamma)
    B = agg.advantage_rows(w_arr, pi_omega[s_arr], at_rows(nearest, s_arr))
    del nearest

    def x2_factors() -> X2Factors:  # formed once the policy gradients are copied (row_space.py)
        return make_termination().grad_beta(vartheta, w_arr, s_arr), mu1, B

    constraints = FactoredConstraints(a1, x2_factors)
    del a1  # the reduced path frees the policy gradients once copied into its factorisation
    stored, diagnostics = phase1_basis(constraints, Pi, PiO, **basis)
    out: Arrays = {
        "points/option": demos.option,
        "points/state": idx,
        "points/action": action,
        "points/mu": mu,
        "points/beta": beta_at_points,
        "sample_point": idx,
        "arrivals/option": w_arr,
        "arrivals/state": s_arr,
        "arrivals/mu1": mu1,
        "arrivals/estimated": np.ones(len(t_arr), dtype=bool),
        "theta": theta,
        "vartheta": vartheta,
        "pi_omega_table": pi_omega,
        **({} if policy_features is None else {"policy_features": policy_features}),
        **stored,
    }
    shared = {
        "n_points": T,
        "n_theta": n_theta,
        "n_vartheta": n_options * n_features,
        "n_arrivals": int(len(t_arr)),
        "arrivals_without_estimate": 0,
        **diagnostics,
        "aggregation": f"knn ({knn})",
    }
    return out, shared, n_features
