"""Noisy call-and-return demonstrations of the car-on-the-hill options and the fitted expert.

The expert follows option 0's FQI policy until it arrives in G1, then option 1's (SPEC section 7);
with probability `noise` it takes a uniformly random action instead. Episodes start near the
start state, `(p, v)` uniform in `START +- spread` (with no noise and one start state all
trajectories would be the same), and run at most `horizon` steps. The stored actions are the
applied accelerations (-4 or +4).

The expert's parametrisation, fitted to the demonstrations: intra-option Gaussian policies
`N(theta[w] . phi(s), sigma^2 = 0.01)` with Gaussian RBF features on a uniform grid of centres
over the per-dimension-scaled state (ridge regression), and sigmoid terminations linear in the
same features (L2-regularised logistic regression on the termination indicators).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.domains.car_on_hill import dynamics as car
from stages.domains.car_on_hill.experts import OptionExperts
from stages.learners.rollouts import Demonstrations
from stages.method.fit import fit_max_likelihood
from stages.method.policies import LinearSigmoid, grid_rbf_features


def car_demonstrations(
    experts: OptionExperts,
    *,
    n_episodes: int,
    noise: float,
    spread: np.ndarray,
    horizon: int,
    rng: np.random.Generator,
) -> Demonstrations:
    """N episodes in lock-step; states (T, 2), actions (T,), final states (N, 2)."""
    ids = np.arange(n_episodes)
    s = car.START + rng.uniform(-1, 1, size=(n_episodes, 2)) * spread
    w = experts.option_choice(s)
    b = np.ones(n_episodes, dtype=bool)
    final = np.zeros((n_episodes, 2))
    absorbed = np.zeros(n_episodes, dtype=bool)
    records = []
    for t in range(horizon):
        a = experts.action_index(w, s)
        random = rng.random(len(ids)) < noise
        a = np.where(random, rng.integers(2, size=len(ids)), a)
        u = car.ACTIONS[a]
        s2, r, done = car.step(s, u)
        records.append((ids, np.full(len(ids), t), w, s, u, b, r))
        last = done | (t == horizon - 1)
        final[ids[last]] = s2[last]
        absorbed[ids[done]] = True
        keep = ~last
        ids, s2, w = ids[keep], s2[keep], w[keep]
        if len(ids) == 0:
            break
        b = (w == 0) & experts.in_subgoal(s2)  # option 0 terminates on arriving in G1
        w = np.where(b, experts.option_choice(s2), w)
        s = s2
    ep, tt = np.concatenate([x[0] for x in records]), np.concatenate([x[1] for x in records])
    order = np.lexsort((tt, ep))
    cat = [np.concatenate([x[i] for x in records])[order] for i in range(2, 7)]
    offsets = np.concatenate([[0], np.cumsum(np.bincount(ep, minlength=n_episodes))])
    return Demonstrations(
        offsets=offsets.astype(np.int64),
        option=cat[0].astype(np.int64),
        state=cat[1],
        action=cat[2].astype(float),
        termination=cat[3].astype(bool),
        reward=cat[4],
        final_state=final,
        absorbed=absorbed,
    )


@dataclass(frozen=True)
class GaussianExpertSpec:
    rbf_per_dim: int = 5
    rbf_width: float = 0.5
    sigma2: float = 0.01
    ridge: float = 1e-2
    l2: float = 1e-3


def state_rbf_features(states: np.ndarray, rbf_per_dim: int, rbf_width: float) -> np.ndarray:
    """(n, rbf_per_dim^2 + 1) Gaussian RBF features (and a constant) of states (n, 2), scaled per
    dimension first, on a uniform grid of centres (`uniform_grid`)."""
    return grid_rbf_features(car.normalise(states), rbf_per_dim, rbf_width)


def expert_features(states: np.ndarray, spec: GaussianExpertSpec) -> np.ndarray:
    """The expert's feature table at states (n, 2): `state_rbf_features` with the spec's grid."""
    return state_rbf_features(states, spec.rbf_per_dim, spec.rbf_width)


def fit_gaussian_expert(
    demos: Demonstrations, spec: GaussianExpertSpec, *, n_options: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """theta (K, f) by ridge regression of the actions on the features, option by option;
    vartheta (K, f) by L2-regularised logistic regression of the termination indicators."""
    phi = expert_features(demos.state, spec)
    f = phi.shape[1]
    theta = np.zeros((n_options, f))
    for w in range(n_options):
        mine = demos.option == w
        if mine.any():
            X = phi[mine]
            theta[w] = np.linalg.solve(X.T @ X + spec.ridge * np.eye(f), X.T @ demos.action[mine])
    later = np.flatnonzero(demos.time >= 1)
    term = LinearSigmoid(phi, n_options)
    vartheta = fit_max_likelihood(term, demos.option[later - 1], later, demos.termination[later], l2=spec.l2)
    return theta, vartheta.reshape(n_options, f)
