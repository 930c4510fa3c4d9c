"""Tabular option-critic (Bacon, Harb & Precup 2017) for the four-rooms expert options.

As in the authors' released four-rooms code (SPEC section 7): intra-option Q-learning of
`Q_Omega[s, w]` and `Q_U[s, w, a]` with the arrival value
`U(w, s') = (1 - beta_w(s')) Q_Omega[s', w] + beta_w(s') max_w' Q_Omega[s', w']`;
Boltzmann intra-option policies `softmax(theta[w, s] / T)`; sigmoid terminations
`sigmoid(vartheta[w, s])`; a Boltzmann policy over options on `Q_Omega`; the intra-option update
`theta[w, s] += lr * (Q_U - Q_Omega) * (onehot(a) - pi)` (the baseline `Q_Omega`; like the released
code, the 1/T factor of the exact gradient is left in the step size) and the termination update
`vartheta[w, s'] -= lr * beta (1 - beta) * (Q_Omega[s', w] - max_w' Q_Omega[s', w'])`; zero initial
weights; the learning signal is the released code's (1 for the step that reaches the goal, 0
otherwise), whose zero initial values are pessimistic. One deviation, for clarity: each update
is made at the step it belongs to, where the released code updates the actor at the next
state-option-action.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit, softmax

from stages.domains.four_rooms.world import FourRooms


@dataclass(frozen=True)
class OptionCriticConfig:
    n_options: int = 4
    episodes: int = 1000
    max_steps: int = 1000
    gamma: float = 0.99
    lr_critic: float = 0.5
    lr_intra: float = 0.25
    lr_termination: float = 0.25
    temperature: float = 0.01
    temperature_omega: float = 0.01


@dataclass(frozen=True)
class LearnedOptions:
    theta: np.ndarray  # (K, S, A) intra-option Boltzmann parameters
    vartheta: np.ndarray  # (K, S) sigmoid termination parameters
    q_omega: np.ndarray  # (S, K) option values, the parameters of the policy over options
    episode_lengths: np.ndarray  # (episodes,) steps of each learning episode


def _draw(p: np.ndarray, rng: np.random.Generator) -> int:
    return int(min(np.searchsorted(np.cumsum(p), rng.random() * p.sum()), len(p) - 1))


def learn_options(env: FourRooms, config: OptionCriticConfig, rng: np.random.Generator) -> LearnedOptions:
    """Run option-critic for `config.episodes` episodes; returns the learned parameters."""
    S, A, K = env.n_states, env.n_actions, config.n_options
    theta = np.zeros((K, S, A))
    vartheta = np.zeros((K, S))
    q_omega = np.zeros((S, K))
    q_u = np.zeros((S, K, A))
    T, To = config.temperature, config.temperature_omega
    lengths = np.zeros(config.episodes, dtype=np.int64)
    P = env.cumulative_transitions
    goal = env.goal_state
    for episode in range(config.episodes):
        s = int(rng.choice(env.start_states))
        w = _draw(softmax(q_omega[s] / To), rng)
        for t in range(config.max_steps):
            pi = softmax(theta[w, s] / T)
            a = _draw(pi, rng)
            s2 = int(min(np.searchsorted(P[s, a], rng.random()), S - 1))
            done = s2 == goal
            r = 1.0 if done else 0.0
            beta2 = expit(vartheta[w, s2])
            if done:
                target = r
            else:
                u = (1 - beta2) * q_omega[s2, w] + beta2 * q_omega[s2].max()
                target = r + config.gamma * u
            q_u[s, w, a] += config.lr_critic * (target - q_u[s, w, a])
            q_omega[s, w] += config.lr_critic * (target - q_omega[s, w])
            advantage = q_u[s, w, a] - q_omega[s, w]
            grad = -pi
            grad[a] += 1.0
            theta[w, s] += config.lr_intra * advantage * grad
            if done:
                lengths[episode] = t + 1
                break
            a_omega = q_omega[s2, w] - q_omega[s2].max()
            vartheta[w, s2] -= config.lr_termination * beta2 * (1 - beta2) * a_omega
            if rng.random() < beta2:
                w = _draw(softmax(q_omega[s2] / To), rng)
            s = s2
        else:
            lengths[episode] = config.max_steps
    return LearnedOptions(theta=theta, vartheta=vartheta, q_omega=q_omega, episode_lengths=lengths)
