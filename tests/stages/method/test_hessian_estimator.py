"""The Hessian estimator of select, averaged exactly over every trajectory of a tiny
finite-horizon option MDP (enumerated), equals the finite-difference Hessian of the exact return
computed by backward dynamic programming (SPEC section 5); the termination Hessian of a return is
that of its expected reward over the actions (what select weighs its termination Hessians by)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.testing import assert_allclose

from stages.learners.rollouts import Demonstrations
from stages.method.expert import termination_events
from stages.method.policies import LinearBoltzmann, LinearSigmoid
from stages.method.select import trajectory_hessians
from tests.exact import finite_difference_gradient, finite_difference_hessian, random_tiny_mdp

HORIZON = 3


def dp_return(mdp, reward, theta, vartheta, start=0):
    """sum_{t=start}^{H-1} gamma^(t-start) E[r_t] by backward recursion over the (s, w) chain."""
    pi, beta = mdp.pi(theta), mdp.beta(vartheta)
    K, S = mdp.n_options, mdp.S
    r = np.einsum("ksa,ksa->sk", pi, reward)  # (S, K)
    move = np.einsum("ksa,sat->skt", pi, mdp.P)  # (S, K, S')
    switch = (1 - beta.T)[:, :, None] * np.eye(K)[None] + beta.T[:, :, None] * mdp.pi_omega[
        :, None, :
    ]  # (S', K, K')
    V = np.zeros((S, K))
    values = []
    for _ in range(HORIZON):
        cont = np.einsum("tkj,tj->tk", switch, V)  # value on arrival at s' with previous option k
        V = r + mdp.gamma * np.einsum("skt,tk->sk", move, cont)
        values.append(V)
    V0 = values[-1]  # H steps to go
    if start == 0:
        return float(np.sum(mdp.p0[:, None] * mdp.pi_omega * V0))
    # from step 1: E over (s0, w0, a0, s1) of the (H-1)-step value on arrival
    V1 = values[-2]
    d0 = mdp.p0[:, None] * mdp.pi_omega
    arrive = np.einsum("sk,skt->tk", d0, move)
    return float(np.sum(arrive * np.einsum("tkj,tj->tk", switch, V1)))


def enumerate_trajectories(mdp, theta, vartheta):
    """Every (s_t, w_t, a_t, b_t) sequence of length HORIZON with its exact probability."""
    pi, beta = mdp.pi(theta), mdp.beta(vartheta)
    K, S, A = mdp.n_options, mdp.S, mdp.A
    trajs = []
    for s0, w0, a0 in itertools.product(range(S), range(K), range(A)):
        p = mdp.p0[s0] * mdp.pi_omega[s0, w0] * pi[w0, s0, a0]
        stack = [([(s0, w0, a0, 1)], p)]
        for _ in range(HORIZON - 1):
            nxt = []
            for steps, prob in stack:
                s, w, a, _ = steps[-1]
                for s2 in range(S):
                    ps = prob * mdp.P[s, a, s2]
                    choices = [(0, w, 1 - beta[w, s2])] + [
                        (1, w2, beta[w, s2] * mdp.pi_omega[s2, w2]) for w2 in range(K)
                    ]
                    for b, w2, pb in choices:
                        for a2 in range(A):
                            nxt.append((steps + [(s2, w2, a2, b)], ps * pb * pi[w2, s2, a2]))
            stack = nxt
        trajs.extend(stack)
    return trajs


@pytest.mark.parametrize("seed", [0, 1])
def test_enumerated_estimator_equals_finite_difference_hessian(seed):
    rng = np.random.default_rng(seed)
    mdp = random_tiny_mdp(rng, S=2, A=2, K=2, f=2, gamma=0.9)
    theta, vartheta = rng.normal(size=8), rng.normal(size=4)
    reward = rng.normal(size=(2, 2, 2))
    trajs = enumerate_trajectories(mdp, theta, vartheta)
    probs = np.array([p for _, p in trajs])
    assert_allclose(probs.sum(), 1.0, rtol=1e-12)
    steps = np.array([st for steps, _ in trajs for st in steps])
    N = len(trajs)
    demos = Demonstrations(
        offsets=np.arange(N + 1) * HORIZON,
        state=steps[:, 0],
        option=steps[:, 1],
        action=steps[:, 2],
        termination=steps[:, 3].astype(bool),
        reward=np.zeros(len(steps)),
        final_state=np.zeros(N, dtype=int),
        absorbed=np.zeros(N, dtype=bool),
    )
    t = demos.time
    r_step = reward[demos.option, demos.state, demos.action]
    R = np.bincount(demos.trajectory, weights=mdp.gamma**t * r_step)
    Rhat = np.bincount(demos.trajectory, weights=np.where(t >= 1, mdp.gamma ** (t - 1.0), 0.0) * r_step)

    policy = LinearBoltzmann(mdp.features, 2, 2, mdp.temperature)
    w, s, a = demos.option, demos.state, demos.action
    th = trajectory_hessians(
        policy.grad_log_prob(theta, w, s, a), policy.hess_log_prob(theta, w, s, a), demos.trajectory, N
    )
    assert th.n_params == len(theta)  # every parameter is active here
    est_theta = th.combination_dense(probs * R)
    fd_theta = finite_difference_hessian(lambda x: dp_return(mdp, reward, x, vartheta), theta)
    assert_allclose(est_theta, fd_theta, atol=2e-6)
    # E[g g^T + H] = 0: any constant baseline keeps the estimator unbiased
    assert_allclose(th.combination_dense(probs), 0.0, atol=1e-12)

    term = LinearSigmoid(mdp.features, 2)
    ev_traj, _, w_prev, s_ev, b_ev = termination_events(demos)
    tv = trajectory_hessians(
        term.grad_log_prob(vartheta, w_prev, s_ev, b_ev),
        term.hess_log_prob(vartheta, w_prev, s_ev, b_ev),
        ev_traj,
        N,
    )
    est_vartheta = tv.combination_dense(probs * Rhat)
    fd_vartheta = finite_difference_hessian(lambda x: dp_return(mdp, reward, theta, x, start=1), vartheta)
    assert_allclose(est_vartheta, fd_vartheta, atol=2e-6)
    assert np.abs(fd_vartheta).max() > 1e-3  # not trivially zero
    # select's termination returns: of the reward's expectation over the actions at (w, s), the
    # same Hessian in expectation (the terminations never change an action)
    mean = np.einsum("ksa,ksa->ks", mdp.pi(theta), reward)[demos.option, demos.state]
    Rhat_mean = np.bincount(demos.trajectory, weights=np.where(t >= 1, mdp.gamma ** (t - 1.0), 0.0) * mean)
    assert_allclose(tv.combination_dense(probs * Rhat_mean), fd_vartheta, atol=2e-6)


def test_dp_return_matches_enumeration():
    """The two exact computations of the finite-horizon return agree (checks the checker)."""
    rng = np.random.default_rng(5)
    mdp = random_tiny_mdp(rng, S=2, A=2, K=2, f=2, gamma=0.9)
    theta, vartheta = rng.normal(size=8), rng.normal(size=4)
    reward = rng.normal(size=(2, 2, 2))
    total = sum(
        p * sum(mdp.gamma**t * reward[w, s, a] for t, (s, w, a, _) in enumerate(steps))
        for steps, p in enumerate_trajectories(mdp, theta, vartheta)
    )
    assert_allclose(dp_return(mdp, reward, theta, vartheta), total, rtol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_termination_hessian_is_that_of_the_expected_reward_over_actions(seed):
    """Infinite horizon, exact returns by linear solves: at the expert's theta the return of any
    option-wise reward equals, at every vartheta, that of its mean over the actions at each
    (option, state); so the within-option advantage (reward minus that mean) has zero gradient
    and Hessian in vartheta, and not in theta. This is why select weighs the termination
    Hessians by the returns of Pi psi (stages.method.select_stage.expected_over_actions)."""
    rng = np.random.default_rng(20 + seed)
    mdp = random_tiny_mdp(rng, S=4, A=3, K=2, f=2, gamma=0.9)
    theta, vartheta = rng.normal(size=2 * 2 * 3), rng.normal(size=4)
    reward = rng.normal(size=(2, 4, 3))
    mean = np.einsum("ksa,ksa->ks", mdp.pi(theta), reward)[:, :, None] * np.ones(3)
    advantage = reward - mean
    for v in rng.normal(scale=2.0, size=(3, 4)):
        assert_allclose(
            mdp.expected_return(reward, theta, v), mdp.expected_return(mean, theta, v), rtol=1e-12
        )
    assert (
        np.abs(finite_difference_gradient(lambda x: mdp.expected_return(reward, theta, x), vartheta)).max()
        > 1e-3
    )

    def J(x, y):
        return mdp.expected_return(advantage, x, y)

    assert_allclose(finite_difference_gradient(lambda y: J(theta, y), vartheta), 0.0, atol=1e-9)
    assert_allclose(finite_difference_hessian(lambda y: J(theta, y), vartheta), 0.0, atol=1e-6)
    assert np.abs(finite_difference_hessian(lambda x: J(x, vartheta), theta)).max() > 1e-2
