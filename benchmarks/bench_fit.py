"""The expert's maximum-likelihood fit of `ocrirl demos import` (stages.method.fit): the previous
optimiser against the current one on CartPole demonstrations (benchmarks/fit_data.py).

    python3 benchmarks/bench_fit.py [--steps 6000,10000] [--rbf-per-dim 5] [--l2 1e-3] [--old]
    python3 benchmarks/bench_fit.py --write-regression tests/stages/method/fit_regression.npz

For each size: the intra-option policy's fit (4-d states, 2 actions, one option, linear in
rbf_per_dim^4 Gaussian RBF features and a constant), wall and CPU seconds of the current
`maximise_likelihood` and, with `--old`, of the previous one (`old_fit`: L-BFGS-B, maxiter 2000,
gtol 1e-9, scipy's default ftol, on the per-sample log-probabilities and gradients of
stages.method.policies, as stages/method/fit.py was before); then objective (1) of both, ||grad||_2, the
parameters' distance and the mean log-likelihood of both on held-out demonstrations (another seed).
Then the whole import's expert (`fitted_continuous_expert`: policy, terminations, policy over
options and pi_omega), wall and CPU seconds.

`--write-regression PATH` writes the tests' regression data: CartPole (2,000 steps, 5^4 + 1
features; 1,000 held-out steps of seed 1 as cartpole_test_states, cartpole_test_actions) and the
gridworld with two options (fit_data.py), each with the previous optimiser's parameters (policy;
terminations and policy over options for the gridworld) at l2 = 1e-3.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fit_data import cartpole_demos, gridworld_demos  # noqa: E402

from schemas.imports import imported_demonstrations  # noqa: E402
from stages.domains.imported.continuous import by_sample, fitted_continuous_expert, state_features  # noqa: E402
from stages.method.expert import termination_events  # noqa: E402
from stages.method.fit import maximise_likelihood  # noqa: E402
from stages.method.policies import LinearBoltzmann, LinearSigmoid, boltzmann_over_q  # noqa: E402


def old_fit(model, w, s, choice, *, l2: float) -> np.ndarray:
    """The previous `fit_max_likelihood` (stages/method/fit.py before the pooled Newton fit)."""
    c = np.ones(len(w))
    total = c.sum()

    def objective(x: np.ndarray) -> tuple[float, np.ndarray]:
        logp = model.log_prob(x, w, s, choice)
        grad = model.grad_log_prob(x, w, s, choice).to_csr().T @ c
        return -(c @ logp) / total + 0.5 * l2 * x @ x, -grad / total + l2 * x

    result = minimize(
        objective,
        np.zeros(model.n_params),
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": 2000, "gtol": 1e-9},
    )
    return result.x


def per_sample_objective(model, x, w, s, choice, l2: float) -> tuple[float, np.ndarray]:
    """Objective (1) and its gradient from the per-sample log-probabilities of stages.method.policies."""
    n = len(w)
    logp = model.log_prob(x, w, s, choice)
    grad = model.grad_log_prob(x, w, s, choice).to_csr().T @ np.ones(n)
    return -logp.sum() / n + 0.5 * l2 * x @ x, -grad / n + l2 * x


def cartpole_policy_problem(steps: int, rbf_per_dim: int, seed: int):
    """(policy model, w, s, a, demos, features) of the intra-option policy's fit."""
    imported = imported_demonstrations(cartpole_demos(steps, seed=seed), n_states=None, n_actions=None)
    demos = imported.demos
    features = state_features(demos.state, imported.bounds, rbf_per_dim, 0.5)
    d = by_sample(demos)
    return LinearBoltzmann(features, 1, 2, 1.0), d.option, d.state, d.action, demos, features, imported.bounds


def timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def held_out_loglik(theta: np.ndarray, bounds: np.ndarray, rbf_per_dim: int, steps: int) -> float:
    """Mean log pi(a|s) at theta on CartPole demonstrations of another seed (states scaled in the
    training box)."""
    data = cartpole_demos(steps, seed=1)
    features = state_features(data["states"], bounds, rbf_per_dim, 0.5)
    model = LinearBoltzmann(features, 1, 2, 1.0)
    n = len(data["actions"])
    return float(model.log_prob(theta, np.zeros(n, np.int64), np.arange(n), data["actions"]).mean())


def bench(steps: int, rbf_per_dim: int, l2: float, old: bool) -> None:
    model, w, s, a, demos, features, bounds = cartpole_policy_problem(steps, rbf_per_dim, seed=0)
    print(f"{steps:,} steps, {features.shape[1]} features, {model.n_params} parameters, l2 = {l2:g}")
    new, wall, cpu = timed(lambda: maximise_likelihood(model, w, s, a, l2=l2))
    print(f"  new policy fit: {wall:.2f} s wall, {cpu:.2f} s CPU, {new.iterations} Newton steps")
    f_new, g_new = per_sample_objective(model, new.params, w, s, a, l2)
    print(f"    objective {f_new:.15f}, ||grad||_2 {np.linalg.norm(g_new):.2e}")
    print(f"    held-out mean log-likelihood {held_out_loglik(new.params, bounds, rbf_per_dim, 2000):.12f}")
    if old:
        prev, wall, cpu = timed(lambda: old_fit(model, w, s, a, l2=l2))
        print(f"  old policy fit: {wall:.2f} s wall, {cpu:.2f} s CPU")
        f_old, g_old = per_sample_objective(model, prev, w, s, a, l2)
        print(
            f"    objective {f_old:.15f} (old - new {f_old - f_new:.2e}), "
            f"||grad||_2 {np.linalg.norm(g_old):.2e}"
        )
        print(
            f"    ||old - new||_2 {np.linalg.norm(prev - new.params):.2e} (bound ||grad_old|| / l2 = "
            f"{np.linalg.norm(g_old) / l2:.2e}), max {np.abs(prev - new.params).max():.2e}"
        )
        print(f"    held-out mean log-likelihood {held_out_loglik(prev, bounds, rbf_per_dim, 2000):.12f}")
    (_, fit), wall, cpu = timed(
        lambda: fitted_continuous_expert(demos, features, n_options=1, n_actions=2, l2=l2)
    )
    print(
        f"  whole expert (policy, terminations, over options, pi_omega): {wall:.2f} s wall, {cpu:.2f} s CPU"
    )
    print(f"    fits: {fit['fits']}")


def write_regression(path: str) -> None:
    """The tests' regression data (module docstring)."""
    l2 = 1e-3
    model, w, s, a, demos, features, bounds = cartpole_policy_problem(2000, 5, seed=0)
    out = {f"cartpole_{k}": v for k, v in cartpole_demos(2000, seed=0).items()}
    out["cartpole_bounds"] = bounds
    held_out = cartpole_demos(1000, seed=1)
    out["cartpole_test_states"], out["cartpole_test_actions"] = held_out["states"], held_out["actions"]
    out["cartpole_old_theta"] = old_fit(model, w, s, a, l2=l2)
    grid = gridworld_demos()
    out |= {f"grid_{k}": np.asarray(v) for k, v in grid.items()}
    g = imported_demonstrations(grid, n_states=None, n_actions=None).demos
    S, K, A = 25, 2, 4
    eye = np.eye(S)
    out["grid_old_theta"] = old_fit(LinearBoltzmann(eye, K, A, 1.0), g.option, g.state, g.action, l2=l2)
    _, _, w_prev, s_ev, b_ev = termination_events(g)
    out["grid_old_vartheta"] = old_fit(LinearSigmoid(eye, K), w_prev, s_ev, b_ev, l2=l2)
    chosen = g.termination.astype(bool)
    out["grid_old_q"] = old_fit(
        boltzmann_over_q(S, K, 1.0),
        np.zeros(int(chosen.sum()), np.int64),
        g.state[chosen],
        g.option[chosen],
        l2=l2,
    )
    np.savez_compressed(path, **out)
    print(f"{path}: {', '.join(out)}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--steps", default="6000,10000")
    parser.add_argument("--rbf-per-dim", type=int, default=5)
    parser.add_argument("--l2", type=float, default=1e-3)
    parser.add_argument(
        "--old", action="store_true", help="also time the previous optimiser (85-100 s at 6,000)"
    )
    parser.add_argument("--write-regression", metavar="PATH")
    args = parser.parse_args()
    if args.write_regression:
        write_regression(args.write_regression)
        return
    for steps in (int(x) for x in args.steps.split(",")):
        bench(steps, args.rbf_per_dim, args.l2, args.old)


if __name__ == "__main__":
    main()
