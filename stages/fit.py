"""L2-regularised maximum-likelihood fits of the expert's parametrisation (`--fit-expert`).

Each fit minimises `-(1/W) sum_i c_i log p(choice_i | w_i, s_i; x) + (l2 / 2) ||x||^2` with
L-BFGS, using the parametrisation's own vectorised gradient; `c_i` are sample counts (or weights)
and W their sum. Works for any member of `stages.policies`.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from stages.policies import LinearBoltzmann, LinearSigmoid


def fit_max_likelihood(
    model: LinearBoltzmann | LinearSigmoid,
    w: np.ndarray,
    s: np.ndarray,
    choice: np.ndarray,
    *,
    l2: float,
    counts: np.ndarray | None = None,
    x0: np.ndarray | None = None,
) -> np.ndarray:
    """Parameters (k,) maximising the penalised likelihood of the observed choices."""
    c = np.ones(len(w)) if counts is None else counts.astype(float)
    total = c.sum()
    if len(w) == 0 or total == 0:
        return np.zeros(model.n_params) if x0 is None else x0

    def objective(x: np.ndarray) -> tuple[float, np.ndarray]:
        logp = model.log_prob(x, w, s, choice)
        grad = model.grad_log_prob(x, w, s, choice).to_csr().T @ c
        return -(c @ logp) / total + 0.5 * l2 * x @ x, -grad / total + l2 * x

    start = np.zeros(model.n_params) if x0 is None else x0
    result = minimize(objective, start, jac=True, method="L-BFGS-B", options={"maxiter": 2000, "gtol": 1e-9})
    return result.x
