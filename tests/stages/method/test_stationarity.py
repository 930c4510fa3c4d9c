"""Phase 1 and Phase 2 on a tiny option MDP with exact occupancies (SPEC sections 3 and 4).

Every Phase-1 Q-feature q, turned into the reward whose option-action value is q, must leave the
expert stationary: finite differences of the exact return (a linear solve) give zero gradients in
theta and in vartheta, while a random q does not. The exact shaping `(I - Pi) q` is stationary too;
the paper's extra `beta A_Omega` term leaves a small non-zero gradient, which the test records.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from stages.method import phase1 as p1
from stages.method import phase2 as p2
from stages.method.points import Points, tabular_aggregation
from stages.method.policies import LinearBoltzmann, LinearSigmoid
from tests.exact import finite_difference_gradient, random_tiny_mdp


def exact_constraints(mdp, theta, vartheta):
    """The Phase-1 constraints X1 (policy gradient) and X2 (termination gradient) on every
    (w, s, a), with exact occupancy weights; also the aggregation and the points (w, s, a)."""
    K, S, A = mdp.n_options, mdp.S, mdp.A
    policy = LinearBoltzmann(mdp.features, K, A, mdp.temperature)
    term = LinearSigmoid(mdp.features, K)
    w, s, a = (x.ravel() for x in np.meshgrid(np.arange(K), np.arange(S), np.arange(A), indexing="ij"))
    pi = mdp.pi(theta)
    mu = mdp.occupancy(theta, vartheta)[s, w] * pi[w, s, a]
    pts = Points(option=w, state=s, action=a, mu=mu, sample_point=np.arange(len(w)))
    agg = tabular_aggregation(pts, pi_at_points=pi[w, s, a], pi_omega_table=mdp.pi_omega)
    X1 = p1.policy_gradient_condition(policy.grad_log_prob(theta, w, s, a).to_csr(), mu)
    aw, as_ = (x.ravel() for x in np.meshgrid(np.arange(K), np.arange(S), indexing="ij"))
    mu1 = mdp.arrival_occupancy(theta, vartheta)[aw, as_]
    B, ok = agg.advantage_rows(aw, as_)
    assert ok.all()
    X2 = p1.termination_gradient_condition(term.grad_beta(vartheta, aw, as_).to_csr(), mu1, B)
    return X1, X2, agg, (w, s, a)


def exact_phase1(mdp, theta, vartheta, rank_tol=1e-10):
    """Run the Phase-1 kernels on every (w, s, a) with exact occupancy weights."""
    X1, X2, agg, (w, s, a) = exact_constraints(mdp, theta, vartheta)
    ns = p1.compatible_q_features(X1, X2, rank_tol=rank_tol)
    beta_at = mdp.beta(vartheta)[w, s]
    return ns, agg, beta_at, (w, s, a)


def gradients(mdp, reward, theta, vartheta):
    gt = finite_difference_gradient(lambda x: mdp.expected_return(reward, x, vartheta), theta)
    gv = finite_difference_gradient(lambda x: mdp.expected_return(reward, theta, x), vartheta)
    return gt, gv


@pytest.fixture(params=[0, 1, 2])
def setup(request):
    rng = np.random.default_rng(100 + request.param)
    mdp = random_tiny_mdp(rng, S=5, A=3, K=2, f=2)
    theta = rng.normal(size=2 * 2 * 3)
    vartheta = rng.normal(size=2 * 2)
    return rng, mdp, theta, vartheta


def as_table(vec, mdp, wsa):
    table = np.zeros((mdp.n_options, mdp.S, mdp.A))
    table[wsa] = vec
    return table


def test_reward_from_q_has_option_action_value_q(setup):
    rng, mdp, theta, vartheta = setup
    q = rng.normal(size=(mdp.n_options, mdp.S, mdp.A))
    assert_allclose(mdp.q_u(mdp.reward_from_q(q, theta, vartheta), theta, vartheta), q, atol=1e-10)


def test_phase1_features_leave_expert_stationary(setup):
    rng, mdp, theta, vartheta = setup
    ns, _, _, wsa = exact_phase1(mdp, theta, vartheta)
    n = len(wsa[0])
    assert ns.phi.shape[1] >= n - len(theta) - len(vartheta)
    assert_allclose(ns.phi.T @ ns.phi, np.eye(ns.phi.shape[1]), atol=1e-10)
    for j in range(ns.phi.shape[1]):
        reward = mdp.reward_from_q(as_table(ns.phi[:, j], mdp, wsa), theta, vartheta)
        gt, gv = gradients(mdp, reward, theta, vartheta)
        assert np.abs(gt).max() < 1e-7
        assert np.abs(gv).max() < 1e-7
    reward = mdp.reward_from_q(as_table(rng.normal(size=n), mdp, wsa), theta, vartheta)
    gt, gv = gradients(mdp, reward, theta, vartheta)
    assert np.abs(gt).max() > 1e-3
    assert np.abs(gv).max() > 1e-3


def test_policy_gradient_constraint_alone_is_not_enough_for_vartheta(setup):
    """The null space of X1 alone leaves a termination gradient: every direction q of null(X1)
    outside the Phase-1 features, as the reward whose Q_U is q, leaves the expert stationary in
    theta but not in vartheta, where its gradient (finite differences of the exact return) is
    -gamma X2 q, the X2 block's."""
    rng, mdp, theta, vartheta = setup
    X1, X2, _, wsa = exact_constraints(mdp, theta, vartheta)
    ns = p1.compatible_q_features(X1, X2, rank_tol=1e-10)
    X1, X2 = X1.toarray(), X2.toarray() if hasattr(X2, "toarray") else X2
    _, sv, Vt = np.linalg.svd(X1)
    null_x1 = Vt[int(np.sum(sv > 1e-10 * sv[0])) :].T
    assert null_x1.shape[1] == ns.nullity_x1
    outside = null_x1 - ns.phi @ (ns.phi.T @ null_x1)  # null(X1) without the features
    U, sv, _ = np.linalg.svd(outside, full_matrices=False)
    outside = U[:, sv > 1e-8]
    assert outside.shape[1] == ns.nullity_x1 - ns.phi.shape[1] > 0
    for q in outside.T:
        reward = mdp.reward_from_q(as_table(q, mdp, wsa), theta, vartheta)
        gt, gv = gradients(mdp, reward, theta, vartheta)
        assert np.abs(gt).max() < 1e-7
        assert_allclose(gv, -mdp.gamma * (X2 @ q), atol=1e-7)
        assert np.abs(gv).max() > 1e-3


def test_exact_shaping_stationary_paper_shaping_nearly(setup):
    """The exact shaping's features leave the expert stationary; the paper's leave a gradient
    that is not zero but small: under 0.15 of the median gradient of eight random unit-norm
    rewards (0.012, 0.017 and 0.088 of it on the three MDPs; the paper's features are of norm 0.6
    to 1.3, from unit-norm Q-features)."""
    rng, mdp, theta, vartheta = setup
    ns, agg, beta_at, wsa = exact_phase1(mdp, theta, vartheta)
    exact = p2.shaped_reward_features(ns.phi, pi=agg.pi, pi_omega=agg.pi_omega, beta=beta_at, shaping="exact")
    paper = p2.shaped_reward_features(ns.phi, pi=agg.pi, pi_omega=agg.pi_omega, beta=beta_at, shaping="paper")

    def largest_gradient(reward: np.ndarray) -> float:
        gt, gv = gradients(mdp, as_table(reward, mdp, wsa), theta, vartheta)
        return max(np.abs(gt).max(), np.abs(gv).max())

    worst_paper = 0.0
    for j in range(ns.phi.shape[1]):
        assert largest_gradient(exact[:, j]) < 1e-7
        worst_paper = max(worst_paper, largest_gradient(paper[:, j]))
    random = rng.normal(size=(8, len(wsa[0])))
    scale = np.median([largest_gradient(r / np.linalg.norm(r)) for r in random])
    # the paper's beta * A_Omega term is not potential-based shaping: a small, non-zero gradient
    print(
        f"largest expert gradient left by the paper's shaping: {worst_paper:.3g} "
        f"({worst_paper / scale:.2g} of a random unit-norm reward's)"
    )
    assert 1e-5 < worst_paper < 0.15 * scale
