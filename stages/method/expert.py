"""The expert's option model: intra-option policies, terminations and the policy over options.

`OptionModel` bundles the three parametrisations of `stages.method.policies` with their parameters
(`theta` (k,), `vartheta` (k',), `q_omega` (S*K,)) and gives the tables the rollouts and the
aggregation need: `pi` (K, S, A), `beta` (K, S), `pi_omega` (S, K).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.learners.rollouts import Demonstrations
from stages.method.fit import fit_max_likelihood
from stages.method.policies import (
    LinearBoltzmann,
    LinearSigmoid,
    boltzmann_over_q,
    tabular_boltzmann,
    tabular_sigmoid,
)


@dataclass(frozen=True)
class OptionModel:
    policy: LinearBoltzmann
    termination: LinearSigmoid
    over_options: LinearBoltzmann
    theta: np.ndarray
    vartheta: np.ndarray
    q_omega: np.ndarray

    @property
    def pi(self) -> np.ndarray:
        return self.policy.table(self.theta)

    @property
    def beta(self) -> np.ndarray:
        return self.termination.table(self.vartheta)

    @property
    def pi_omega(self) -> np.ndarray:
        return self.over_options.table(self.q_omega)[0]


def tabular_expert(
    theta: np.ndarray,
    vartheta: np.ndarray,
    q_omega: np.ndarray,
    *,
    temperature: float,
    temperature_omega: float,
) -> OptionModel:
    """The option-critic expert: theta (K, S, A), vartheta (K, S), q_omega (S, K)."""
    K, S, A = theta.shape
    return OptionModel(
        policy=tabular_boltzmann(S, K, A, temperature),
        termination=tabular_sigmoid(S, K),
        over_options=boltzmann_over_q(S, K, temperature_omega),
        theta=theta.ravel(),
        vartheta=vartheta.ravel(),
        q_omega=q_omega.ravel(),
    )


def termination_events(
    demos: Demonstrations,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Steps t >= 1: (trajectory, t, previous option w_{t-1}, state s_t, indicator b_t), each (T',)."""
    later = demos.time >= 1
    idx = np.flatnonzero(later)
    return (
        demos.trajectory[idx],
        demos.time[idx],
        demos.option[idx - 1],
        demos.state[idx],
        demos.termination[idx],
    )


def fit_expert(
    demos: Demonstrations,
    features: np.ndarray,
    *,
    n_options: int,
    n_actions: int,
    temperature_omega: float,
    l2: float,
) -> OptionModel:
    """Fit intra-option Boltzmann policies and sigmoid terminations, linear in `features` (S, f),
    and a Boltzmann policy over options (temperature `temperature_omega`), by L2-regularised
    maximum likelihood of the demonstrated actions, termination indicators and option choices."""
    S = features.shape[0]
    policy = LinearBoltzmann(features, n_options, n_actions, 1.0)
    termination = LinearSigmoid(features, n_options)
    over = boltzmann_over_q(S, n_options, temperature_omega)
    theta = fit_max_likelihood(policy, demos.option, demos.state, demos.action, l2=l2)
    _, _, w_prev, s_ev, b_ev = termination_events(demos)
    vartheta = fit_max_likelihood(termination, w_prev, s_ev, b_ev, l2=l2)
    chosen = demos.termination
    # the policy over options is fitted at temperature 1 on Q/T, then expressed at T
    over_unit = boltzmann_over_q(S, n_options, 1.0)
    q = fit_max_likelihood(
        over_unit,
        np.zeros(int(chosen.sum()), dtype=np.int64),
        demos.state[chosen],
        demos.option[chosen],
        l2=l2,
    )
    return OptionModel(policy, termination, over, theta, vartheta, q * temperature_omega)
