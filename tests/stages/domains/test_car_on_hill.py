"""Car on the hill: the dynamics against an independent high-accuracy integration, the rules of
SPEC section 7, the shipped experts, FQI reaching the top, and the k-NN aggregation and
extension against naive loops."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from stages.domains.car_on_hill import dynamics as car
from stages.domains.car_on_hill.demos import GaussianExpertSpec, car_demonstrations, fit_gaussian_expert
from stages.domains.car_on_hill.evaluate import expert_act, greedy_act, rollout
from stages.learners.fqi import FQIConfig, fitted_q_iteration
from stages.method.extend import RewardModel
from stages.method.points import NeighbourAggregation

INTEGRATION_TOL = 1e-6  # max abs difference in p and v after one 0.1 s step


def reference_step(state, u):
    """DOP853 at rtol = atol = 1e-13 on one state, the hill written out independently."""

    def rhs(_, y):
        p, v = y
        if p < 0:
            h1, h2 = 2 * p + 1, 2.0
        else:
            h1, h2 = 1 / (1 + 5 * p**2) ** 1.5, -15 * p / (1 + 5 * p**2) ** 2.5
        return [v, u / (1 + h1**2) - 9.81 * h1 / (1 + h1**2) - v**2 * h1 * h2 / (1 + h1**2)]

    return solve_ivp(rhs, (0, 0.1), state, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]


def test_dynamics_match_an_independent_integration():
    rng = np.random.default_rng(0)
    states = np.vstack([rng.uniform([-1, -3], [1, 3], size=(60, 2)), [[-0.5, 0.0], [0.0, 1.0], [-0.02, 0.5]]])
    actions = rng.choice(car.ACTIONS, size=len(states))
    got = car.integrate(states, actions)
    for s, u, g in zip(states, actions, got, strict=True):
        assert_allclose(g, reference_step(s, u), atol=INTEGRATION_TOL)
    euler = states + 0.1 * np.stack(
        [states[:, 1], car.acceleration(states[:, 0], states[:, 1], actions)], axis=1
    )
    assert np.abs(euler - got).max() > 0.1  # one Euler step would not do (SPEC section 7)


def test_hill_derivatives_match_finite_differences():
    p = np.array([-0.7, -0.1, 0.1, 0.6])
    h = 1e-6
    assert_allclose(car.hill_d1(p), (car.hill(p + h) - car.hill(p - h)) / (2 * h), rtol=1e-6)
    assert_allclose(car.hill_d2(p), (car.hill_d1(p + h) - car.hill_d1(p - h)) / (2 * h), rtol=1e-5)


def test_reward_and_absorbing_rules_in_order():
    states = np.array([[-1.1, 0.0], [1.2, 3.5], [1.2, 1.0], [0.0, 0.0], [0.5, -3.2]])
    r, done = car.outcome(states)
    assert r.tolist() == [-1.0, -1.0, 1.0, 0.0, -1.0]  # failure is checked before success
    assert done.tolist() == [True, True, True, False, True]


def test_shipped_experts_drive_the_car_to_the_top():
    from schemas.shipped import load_car_experts

    experts, provenance = load_car_experts()
    assert "--learn-experts" in provenance["command"]
    returns, traj, length = rollout(expert_act(experts), car.START[None, :], horizon=car.HORIZON)
    assert traj[0, length[0], 0] > 1 and returns[0] > 0.3
    assert (
        experts.in_subgoal(np.array([[0.8, 2.0]]))[0] and not experts.in_subgoal(np.array([[-0.5, 0.0]]))[0]
    )


def test_fqi_on_the_original_reward_reaches_the_top():
    rng = np.random.default_rng(3)
    s = rng.uniform(car.BOUNDS[:, 0], car.BOUNDS[:, 1], size=(8000, 2))
    a = rng.integers(2, size=len(s))
    s2, r, done = car.step(s, car.ACTIONS[a])
    q = fitted_q_iteration(s, a, r, s2, done, n_actions=2, config=FQIConfig(iterations=20), rng=rng)
    returns, traj, length = rollout(greedy_act(q), car.START[None, :], horizon=car.HORIZON)
    assert traj[0, length[0], 0] > 1, "the greedy FQI policy must reach the top from (-0.5, 0)"
    assert_allclose(returns[0], car.GAMMA ** (length[0] - 1))


def test_demonstrations_record_options_and_terminations():
    from schemas.shipped import load_car_experts

    experts, _ = load_car_experts()
    d = car_demonstrations(
        experts,
        n_episodes=6,
        noise=0.2,
        spread=np.array([0.1, 0.1]),
        horizon=100,
        rng=np.random.default_rng(0),
    )
    assert d.state.shape == (len(d.action), 2) and set(np.unique(d.action)) <= {-4.0, 4.0}
    switch = (d.time >= 1) & d.termination
    assert (d.option[switch] == 1).all()  # option 0 hands over to option 1 in G1
    assert (d.option[np.flatnonzero(switch) - 1] == 0).all()
    theta, vartheta = fit_gaussian_expert(d, GaussianExpertSpec())
    assert theta.shape == vartheta.shape == (2, 26)


def test_neighbour_aggregation_against_naive_loop():
    rng = np.random.default_rng(1)
    n, K, knn = 40, 2, 5
    x, w = rng.normal(size=(n, 2)), rng.integers(K, size=n)
    pi_omega = rng.dirichlet(np.ones(K), size=n)
    agg = NeighbourAggregation(x, w, K, knn)
    Pi, PiO = (M.toarray() for M in agg.operators(pi_omega))
    assert_allclose(Pi.sum(axis=1), 1.0)
    assert_allclose(PiO.sum(axis=1), 1.0)
    q = rng.normal(size=n)

    def qhat(point, option):
        members = np.flatnonzero(w == option)
        d = np.linalg.norm(x[members] - point, axis=1)
        return q[members[np.argsort(d)[:knn]]].mean()

    for i in range(n):
        assert_allclose((Pi @ q)[i], qhat(x[i], w[i]), rtol=1e-12)
        assert_allclose((PiO @ q)[i], sum(pi_omega[i, o] * qhat(x[i], o) for o in range(K)), rtol=1e-12)


def test_neighbour_advantage_rows_against_naive_loop():
    """Qhat(x, w) - Vhat(x) at points chosen by row (`at_rows`) and at other states, with an
    option that has fewer samples than neighbours and one without samples (left out of Vhat,
    pi_Omega renormalised over the others)."""
    from stages.method.points import at_rows

    rng = np.random.default_rng(3)
    n, K, knn = 50, 3, 6
    x, w = rng.normal(size=(n, 2)), np.zeros(n, dtype=int)
    w[:4] = 1  # option 1: 4 samples, fewer than knn; option 2: none
    agg = NeighbourAggregation(x, w, K, knn)
    q = rng.normal(size=n)

    def qhat(point, option):
        members = np.flatnonzero(w == option)
        d = np.linalg.norm(x[members] - point, axis=1)
        return q[members[np.argsort(d)[: min(knn, len(members))]]].mean()

    nearest = agg.nearest(x)
    assert nearest[2] is None
    for rows, states in ((rng.integers(0, n, 30), None), (None, rng.normal(size=(7, 2)))):
        query = x[rows] if states is None else states
        near = at_rows(nearest, rows) if states is None else agg.nearest(states)
        m = len(query)
        option = rng.integers(0, 2, m)
        pi_omega = rng.dirichlet(np.ones(K), size=m)
        pi_omega[0] = [1.0, 0.0, 0.0]  # a deterministic choice: no zero entries stored
        B = agg.advantage_rows(option, pi_omega, near)
        assert B.nnz == np.count_nonzero(B.toarray())
        for j in range(m):
            v = sum(pi_omega[j, o] * qhat(query[j], o) for o in (0, 1)) / pi_omega[j, :2].sum()
            assert_allclose((B @ q)[j], qhat(query[j], option[j]) - v, rtol=1e-10, atol=1e-12)


def test_reward_model_against_naive_kernel_loop_and_bad_queries():
    rng = np.random.default_rng(2)
    S, A, V = (
        rng.uniform([-1, -3], [1, 3], size=(50, 2)),
        rng.choice([-4.0, 4.0], size=50),
        rng.normal(size=50),
    )
    model = RewardModel(
        S, A, V, state_scale=np.array([1.0, 3.0]), action_scale=4.0, sigma_s=0.2, sigma_a=0.5, k=7
    )
    Q, QA = rng.uniform([-1, -3], [1, 3], size=(9, 2)), rng.choice([-4.0, 4.0], size=9)
    expected = []
    for s, a in zip(Q, QA, strict=True):
        d2 = (((S - s) / [1.0, 3.0]) ** 2).sum(axis=1) / 0.2**2 + ((A - a) / 4.0) ** 2 / 0.5**2
        nn = np.argsort(d2)[:7]
        k = np.exp(-0.5 * d2[nn])
        expected.append(k @ V[nn] / k.sum())
    assert_allclose(model(Q, QA), expected, rtol=1e-10)
    with pytest.raises(ValueError, match=r"states of shape \(m, 2\)"):
        model(np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="actions of shape"):
        model(np.zeros((3, 2)), np.zeros(4))


def test_batched_greedy_rollouts_equal_one_policy_at_a_time():
    """Several greedy policies rolled out in one integrator batch give each policy's own
    returns (the integrator adapts its step per trajectory)."""
    from stages.domains.car_on_hill.evaluate import greedy_act, greedy_returns_batched, rollout, start_states
    from stages.learners.fqi import FQIConfig, fitted_q_iteration

    rng = np.random.default_rng(0)
    s = rng.uniform(car.BOUNDS[:, 0], car.BOUNDS[:, 1], size=(1500, 2))
    a = rng.integers(2, size=1500)
    s2, r, done = car.step(s, car.ACTIONS[a])
    starts = start_states(3)
    for config in (  # refitted trees; frozen ones, grown at iterations 1 and 3 (shared in between)
        FQIConfig(iterations=5, n_estimators=10, gamma=car.GAMMA),
        FQIConfig(
            iterations=5, n_estimators=10, gamma=car.GAMMA, structure="frozen", regrow_every=2, jitter=1e-6
        ),
    ):
        qs = []
        fitted_q_iteration(
            s, a, r, s2, done, n_actions=2, config=config, rng=rng, callback=lambda k, q, qs=qs: qs.append(q)
        )
        together = greedy_returns_batched(qs, starts, horizon=100)
        alone = np.stack([rollout(greedy_act(q), starts, horizon=100)[0] for q in qs])
        np.testing.assert_array_equal(together, alone)
        assert len(np.unique(together.round(6))) > 1  # the policies differ
    assert qs[0].trees() == qs[1].trees() != qs[2].trees()  # the frozen run shared its trees
