"""The expert's maximum-likelihood fit (stages.method.fit): objective (1), gradient and Hessian-vector
products against the per-sample log-probabilities of stages.method.policies and central differences, and
the optimum against the previous optimiser's (L-BFGS-B on per-sample gradients) on regression data
(tests/stages/method/fit_regression.npz, written by benchmarks/bench_fit.py --write-regression)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.optimize import minimize

from schemas.imports import imported_demonstrations
from stages.domains.imported.continuous import by_sample, imported_continuous_demos, state_features
from stages.method.expert import fit_expert, termination_events
from stages.method.fit import (
    GTOL,
    PooledLikelihood,
    contrast_basis,
    feature_table,
    maximise_likelihood,
    pooled_blocks,
)
from stages.method.policies import LinearBoltzmann, LinearSigmoid, boltzmann_over_q

REGRESSION = Path(__file__).with_name("fit_regression.npz")
L2 = 1e-3  # the regression data's
# The previous optimiser stopped on its relative reduction of F (scipy's default ftol, ~2e-9), with
# ||grad F|| ~ 6e-5 at CartPole's 2,000 steps: its parameters are 7e-3 from the optimum (bound
# ||grad F|| / l2 = 0.06). Objective (1), second order in that, agrees with it to LOGLIK_TOL, the
# mean log-likelihood on held-out steps, first order, to HELD_OUT_TOL (4e-6 measured).
LOGLIK_TOL = 1e-6
HELD_OUT_TOL = 1e-5
# L-BFGS-B run to its rounding floor (ftol 0) reaches the optimum to PARAM_TOL in the 2-norm
PARAM_TOL = 1e-6


def per_sample_objective(model, x, w, s, choice, l2, c=None):
    """Objective (1) and its gradient in theta from stages.method.policies' per-sample log p and rows."""
    c = np.ones(len(w)) if c is None else c
    logp = model.log_prob(x, w, s, choice)
    grad = model.grad_log_prob(x, w, s, choice).to_csr().T @ c
    return -(c @ logp) / c.sum() + 0.5 * l2 * x @ x, -grad / c.sum() + l2 * x


def random_problem(kind: str, rng: np.random.Generator):
    """(model, w, s, choice, counts): 3 options, 15 states, 5 features (dense or one-hot)."""
    S, K, n = 15, 3, 200
    features = rng.normal(size=(S, 5)) if kind != "one-hot" else np.eye(S)
    if kind == "sigmoid":
        model, choice = LinearSigmoid(features, K), rng.integers(0, 2, n)
    else:
        model, choice = LinearBoltzmann(features, K, 3, 0.7), rng.integers(0, 3, n)
    w, s = rng.integers(0, K, n), rng.integers(0, S, n)
    return model, w, s, choice, rng.uniform(0.5, 2.0, n)


def objective_of(model, w, s, choice, c, l2):
    n_choices = model.n_actions if isinstance(model, LinearBoltzmann) else 2
    blocks = pooled_blocks(
        feature_table(model.features), w, s, choice, c, n_options=model.n_options, n_choices=n_choices
    )
    return PooledLikelihood(model, blocks, c.sum(), l2)


def test_contrast_basis_is_orthonormal_and_orthogonal_to_ones():
    for A in (2, 3, 5):
        B = contrast_basis(A)
        assert_allclose(B.T @ B, np.eye(A - 1), atol=1e-15)
        assert_allclose(B.sum(axis=0), 0.0, atol=1e-15)


@pytest.mark.parametrize("kind", ["dense", "one-hot", "sigmoid"])
def test_objective_and_gradient_are_the_per_sample_ones(kind):
    rng = np.random.default_rng(3)
    model, w, s, choice, c = random_problem(kind, rng)
    obj = objective_of(model, w, s, choice, c, 0.05)
    eta = rng.normal(size=obj.n_reduced)
    value, grad = obj.value_and_grad(eta)
    theta = obj.expand(eta)
    expected_value, expected_grad = per_sample_objective(model, theta, w, s, choice, 0.05, c)
    assert_allclose(value, expected_value, rtol=1e-12)
    # the gradient in eta is the theta-gradient's projection, theta's own lies in the subspace
    assert_allclose(grad, obj.reduce(expected_grad), rtol=1e-10, atol=1e-14)
    assert_allclose(obj.expand(grad), expected_grad, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("kind", ["dense", "one-hot", "sigmoid"])
def test_gradient_and_hessian_products_against_central_differences(kind):
    rng = np.random.default_rng(4)
    model, w, s, choice, c = random_problem(kind, rng)
    obj = objective_of(model, w, s, choice, c, 0.05)
    eta, h = rng.normal(size=obj.n_reduced), 1e-5
    _, grad = obj.value_and_grad(eta)
    steps = np.eye(obj.n_reduced) * h
    diff = np.array([obj.value_and_grad(eta + e)[0] - obj.value_and_grad(eta - e)[0] for e in steps]) / (
        2 * h
    )
    assert_allclose(grad, diff, rtol=1e-6, atol=1e-9)
    v = rng.normal(size=obj.n_reduced)
    hv = obj.hessp(eta, v)
    diff = (obj.value_and_grad(eta + h * v)[1] - obj.value_and_grad(eta - h * v)[1]) / (2 * h)
    assert_allclose(hv, diff, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("kind", ["dense", "one-hot", "sigmoid"])
def test_the_fit_reaches_the_optimum_of_the_per_sample_objective(kind):
    rng = np.random.default_rng(5)
    model, w, s, choice, c = random_problem(kind, rng)
    l2 = 0.01
    fit = maximise_likelihood(model, w, s, choice, l2=l2, counts=c)
    _, grad = per_sample_objective(model, fit.params, w, s, choice, l2, c)
    # F is l2-strongly convex: ||x - x*|| <= ||grad F(x)|| / l2
    assert fit.converged and np.linalg.norm(grad) <= 10 * GTOL
    shuffled = rng.permutation(len(w))
    again = maximise_likelihood(model, w[shuffled], s[shuffled], choice[shuffled], l2=l2, counts=c[shuffled])
    assert_allclose(again.params, fit.params, atol=2 * 10 * GTOL / l2)


def test_an_option_without_samples_keeps_zero_parameters():
    rng = np.random.default_rng(6)
    model, w, s, choice, _ = random_problem("dense", rng)
    theta = maximise_likelihood(model, np.minimum(w, 1), s, choice, l2=L2).params.reshape(3, 5, 3)
    assert_array_equal(theta[2], 0.0)
    assert np.abs(theta[:2]).max() > 0.1


def cartpole():
    data = np.load(REGRESSION)
    arrays = {k[len("cartpole_") :]: data[k] for k in data.files if k.startswith("cartpole_")}
    imported = imported_demonstrations(
        {k: arrays[k] for k in ("offsets", "states", "actions", "final_states", "terminated")},
        n_states=None,
        n_actions=None,
    )
    d = by_sample(imported.demos)
    features = state_features(imported.demos.state, arrays["bounds"], 5, 0.5)
    return LinearBoltzmann(features, 1, 2, 1.0), d, arrays


def test_cartpole_policy_matches_the_previous_optimiser():
    model, d, arrays = cartpole()
    fit = maximise_likelihood(model, d.option, d.state, d.action, l2=L2)
    old = arrays["old_theta"]
    f_new, g_new = per_sample_objective(model, fit.params, d.option, d.state, d.action, L2)
    f_old, g_old = per_sample_objective(model, old, d.option, d.state, d.action, L2)
    assert fit.converged and np.linalg.norm(g_new) <= 10 * GTOL
    assert f_new <= f_old + 1e-14 and f_old - f_new <= LOGLIK_TOL
    # both are within their gradient norms / l2 of the one optimum
    assert np.linalg.norm(fit.params - old) <= (np.linalg.norm(g_old) + np.linalg.norm(g_new)) / L2
    test = state_features(arrays["test_states"], arrays["bounds"], 5, 0.5)
    held_out = LinearBoltzmann(test, 1, 2, 1.0)
    n = len(arrays["test_actions"])
    args = (np.zeros(n, np.int64), np.arange(n), arrays["test_actions"])
    assert_allclose(
        held_out.log_prob(fit.params, *args).mean(), held_out.log_prob(old, *args).mean(), atol=HELD_OUT_TOL
    )


def gridworld():
    data = np.load(REGRESSION)
    grid = {k[len("grid_") :]: data[k] for k in data.files if k.startswith("grid_") and "old" not in k}
    return imported_demonstrations(grid, n_states=None, n_actions=None).demos, data


def tight_problems():
    """(name, model, w, s, choice): the policy on CartPole's first 1,000 steps in 3^4 + 1 features
    and the gridworld's policy, terminations and policy over options."""
    _, d, arrays = cartpole()
    states = imported_demonstrations(
        {
            "offsets": np.array([0, 1000]),
            "states": arrays["states"][:1000],
            "actions": arrays["actions"][:1000],
            "terminated": np.zeros(1, bool),
        },
        n_states=None,
        n_actions=None,
    ).demos.state
    small = LinearBoltzmann(state_features(states, arrays["bounds"], 3, 0.5), 1, 2, 1.0)
    demos, _ = gridworld()
    eye, K = np.eye(25), 2
    _, _, w_prev, s_ev, b_ev = termination_events(demos)
    chosen = demos.termination.astype(bool)
    return [
        ("cartpole-81", small, d.option[:1000], np.arange(1000), d.action[:1000]),
        ("grid-policy", LinearBoltzmann(eye, K, 4, 1.0), demos.option, demos.state, demos.action),
        ("grid-termination", LinearSigmoid(eye, K), w_prev, s_ev, b_ev),
        (
            "grid-over-options",
            boltzmann_over_q(25, K, 1.0),
            np.zeros(int(chosen.sum()), np.int64),
            demos.state[chosen],
            demos.option[chosen],
        ),
    ]


@pytest.mark.parametrize("index", range(4))
def test_lbfgsb_at_its_rounding_floor_finds_the_same_optimum(index):
    name, model, w, s, choice = tight_problems()[index]
    fit = maximise_likelihood(model, w, s, choice, l2=L2)
    obj = objective_of(model, w, s, choice, np.ones(len(w)), L2)
    result = minimize(
        obj.value_and_grad,
        np.zeros(obj.n_reduced),
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": 20000, "gtol": 1e-12, "ftol": 0.0, "maxcor": 20},
    )
    assert fit.converged, name
    assert np.linalg.norm(obj.expand(result.x) - fit.params) <= PARAM_TOL, name


def test_cartpole_fit_is_reproducible():
    model, d, _ = cartpole()
    first = maximise_likelihood(model, d.option, d.state, d.action, l2=L2)
    second = maximise_likelihood(model, d.option, d.state, d.action, l2=L2)
    assert_array_equal(first.params, second.params)


def test_gridworld_expert_matches_the_previous_optimiser():
    demos, data = gridworld()
    S, K, A, eye = 25, 2, 4, np.eye(25)
    model = fit_expert(demos, eye, n_options=K, n_actions=A, temperature_omega=1.0, l2=L2)
    _, _, w_prev, s_ev, b_ev = termination_events(demos)
    chosen = demos.termination.astype(bool)
    parts = [
        (
            LinearBoltzmann(eye, K, A, 1.0),
            model.theta,
            data["grid_old_theta"],
            demos.option,
            demos.state,
            demos.action,
        ),
        (LinearSigmoid(eye, K), model.vartheta, data["grid_old_vartheta"], w_prev, s_ev, b_ev),
        (
            boltzmann_over_q(S, K, 1.0),
            model.q_omega,
            data["grid_old_q"],
            np.zeros(int(chosen.sum()), np.int64),
            demos.state[chosen],
            demos.option[chosen],
        ),
    ]
    for m, new, old, w, s, choice in parts:
        f_new, g_new = per_sample_objective(m, new, w, s, choice, L2)
        f_old, g_old = per_sample_objective(m, old, w, s, choice, L2)
        assert np.linalg.norm(g_new) <= 10 * GTOL
        assert f_new <= f_old + 1e-14 and f_old - f_new <= LOGLIK_TOL
        assert np.linalg.norm(new - old) <= (np.linalg.norm(g_old) + np.linalg.norm(g_new)) / L2


def test_the_import_records_the_optimiser_and_its_tolerance():
    _, _, arrays = cartpole()
    first = {
        "offsets": np.array([0, 300]),
        "states": arrays["states"][:300],
        "actions": arrays["actions"][:300],
        "terminated": np.zeros(1, bool),
    }
    imported = imported_demonstrations(first, n_states=None, n_actions=None)
    out, info = imported_continuous_demos(
        imported.demos,
        n_actions=2,
        bounds=imported.bounds,
        gamma=0.99,
        l2=L2,
        rbf_per_dim=3,
        rbf_width=0.5,
        source={"format": "npz"},
    )
    fit = info["expert"]["fit"]
    assert fit["gtol"] == GTOL and "newton-cg" in fit["optimiser"]
    assert all(part["converged"] for part in fit["fits"].values())
    assert_allclose(out["expert/pi_omega"], 1.0)
