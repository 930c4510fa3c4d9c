"""Exact quantities of a tiny option MDP with a known model, computed independently of `stages`.

The call-and-return chain over (state, running option): from (s, w) take a ~ pi_w(.|s), move to
s' ~ P(.|s, a), keep w with probability 1 - beta_w(s'), else draw w' ~ pi_Omega(.|s'). Returns
are solved as linear systems; nothing here uses the code under test except the parametrisation
classes (whose own gradients are checked by finite differences elsewhere).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit, softmax


@dataclass
class TinyOptionMDP:
    P: np.ndarray  # (S, A, S)
    p0: np.ndarray  # (S,)
    gamma: float
    features: np.ndarray  # (S, f) state features of the policy and termination classes
    temperature: float
    pi_omega: np.ndarray  # (S, K)
    n_options: int

    @property
    def S(self) -> int:
        return self.P.shape[0]

    @property
    def A(self) -> int:
        return self.P.shape[1]

    def pi(self, theta: np.ndarray) -> np.ndarray:
        """(K, S, A) linear-softmax intra-option policies."""
        th = theta.reshape(self.n_options, self.features.shape[1], self.A)
        logits = np.einsum("sf,kfa->ksa", self.features, th) / self.temperature
        return softmax(logits, axis=2)

    def beta(self, vartheta: np.ndarray) -> np.ndarray:
        """(K, S) linear-sigmoid terminations."""
        v = vartheta.reshape(self.n_options, self.features.shape[1])
        return expit(v @ self.features.T)

    def chain(self, theta: np.ndarray, vartheta: np.ndarray) -> np.ndarray:
        """(S*K, S*K) transition matrix of the (s, w) chain, index s * K + w."""
        pi, beta = self.pi(theta), self.beta(vartheta)
        K, S = self.n_options, self.S
        M = np.zeros((S, K, S, K))
        for w in range(K):
            move = np.einsum("sa,sat->st", pi[w], self.P)  # (S, S')
            for w2 in range(K):
                stay = (1 - beta[w]) * (w2 == w) + beta[w] * self.pi_omega[:, w2]  # (S',)
                M[:, w, :, w2] = move * stay[None, :]
        return M.reshape(S * K, S * K)

    def start(self) -> np.ndarray:
        return (self.p0[:, None] * self.pi_omega).ravel()

    def occupancy(self, theta: np.ndarray, vartheta: np.ndarray) -> np.ndarray:
        """(S, K) d(s, w) = sum_t gamma^t P(s_t = s, w_t = w)."""
        M = self.chain(theta, vartheta)
        d = np.linalg.solve((np.eye(len(M)) - self.gamma * M).T, self.start())
        return d.reshape(self.S, self.n_options)

    def expected_return(self, reward: np.ndarray, theta: np.ndarray, vartheta: np.ndarray) -> float:
        """J for an option-wise reward R[w, s, a] (K, S, A), by one linear solve."""
        pi = self.pi(theta)
        r = np.einsum("ksa,ksa->sk", pi, reward).ravel()
        M = self.chain(theta, vartheta)
        v = np.linalg.solve(np.eye(len(M)) - self.gamma * M, r)
        return float(self.start() @ v)

    def arrival_occupancy(self, theta: np.ndarray, vartheta: np.ndarray) -> np.ndarray:
        """(K, S') mu1(w, s') = sum_t gamma^t P(w_t = w, s_{t+1} = s')."""
        d, pi = self.occupancy(theta, vartheta), self.pi(theta)
        return np.einsum("sk,ksa,sat->kt", d, pi, self.P)

    def reward_from_q(self, q: np.ndarray, theta: np.ndarray, vartheta: np.ndarray) -> np.ndarray:
        """The option-wise reward whose option-action value Q_U is q (K, S, A):
        R = q - gamma sum_s' P(s'|s,a) U(w, s'), U = (1-beta) Q_Omega + beta V_Omega."""
        pi, beta = self.pi(theta), self.beta(vartheta)
        q_omega = np.einsum("ksa,ksa->ks", pi, q)  # (K, S)
        v_omega = np.einsum("sk,ks->s", self.pi_omega, q_omega)
        U = (1 - beta) * q_omega + beta * v_omega[None, :]  # (K, S')
        return q - self.gamma * np.einsum("sat,kt->ksa", self.P, U)

    def q_u(self, reward: np.ndarray, theta: np.ndarray, vartheta: np.ndarray) -> np.ndarray:
        """(K, S, A) Q_U of an option-wise reward, from the chain's values."""
        pi, beta = self.pi(theta), self.beta(vartheta)
        r = np.einsum("ksa,ksa->sk", pi, reward).ravel()
        M = self.chain(theta, vartheta)
        v = np.linalg.solve(np.eye(len(M)) - self.gamma * M, r).reshape(self.S, self.n_options)  # Q_Omega
        v_omega = np.einsum("sk,sk->s", self.pi_omega, v)
        U = (1 - beta) * v.T + beta * v_omega[None, :]
        return reward + self.gamma * np.einsum("sat,kt->ksa", self.P, U)


def random_tiny_mdp(
    rng: np.random.Generator,
    *,
    S: int = 5,
    A: int = 3,
    K: int = 2,
    f: int = 2,
    gamma: float = 0.9,
    temperature: float = 1.0,
) -> TinyOptionMDP:
    P = rng.dirichlet(np.ones(S), size=(S, A))
    features = rng.normal(size=(S, f))
    pi_omega = rng.dirichlet(np.ones(K), size=S)
    return TinyOptionMDP(
        P=P,
        p0=rng.dirichlet(np.ones(S)),
        gamma=gamma,
        features=features,
        temperature=temperature,
        pi_omega=pi_omega,
        n_options=K,
    )


def finite_difference_gradient(f, x: np.ndarray, h: float = 1e-5) -> np.ndarray:
    g = np.zeros_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (f(x + e) - f(x - e)) / (2 * h)
    return g


def finite_difference_hessian(f, x: np.ndarray, h: float = 1e-4) -> np.ndarray:
    n = len(x)
    H = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            ei, ej = np.zeros(n), np.zeros(n)
            ei[i], ej[j] = h, h
            H[i, j] = H[j, i] = (f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej) + f(x - ei - ej)) / (
                4 * h * h
            )
    return H
