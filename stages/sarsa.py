"""SARSA with a Boltzmann policy on four rooms, vectorised across independent runs (SPEC section 7).

All runs advance together, one numpy operation per time step: each run plays its own episodes
(reset on reaching the goal or the step cap) until it has completed `episodes`. Q starts at zero.
The agent learns from `reward_table[s, a]` (the transition's own (s, a), SPEC section 10) or, with
`reward_table=None`, from the default reward; performance is always the undiscounted return under
the default reward (-1 a step, 0 for the step reaching the goal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import softmax

from stages.four_rooms import FourRooms
from stages.rollouts import sample_rows


@dataclass(frozen=True)
class SarsaConfig:
    runs: int = 20
    episodes: int = 200
    alpha: float = 0.5
    temperature: float = 0.1
    gamma: float = 0.99
    max_steps: int = 1000


def boltzmann_actions(q: np.ndarray, temperature: float, rng: np.random.Generator) -> np.ndarray:
    """One action per row of q (B, A) from softmax(q / T)."""
    return sample_rows(np.cumsum(softmax(q / temperature, axis=1), axis=1), rng)


def sarsa_learning_curves(
    env: FourRooms,
    reward_table: np.ndarray | None,
    config: SarsaConfig,
    rng: np.random.Generator,
    *,
    goals: np.ndarray | None = None,
    q0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Returns (runs, episodes) default-reward returns and (runs, episodes) episode lengths.

    reward_table: (S, A) for every run, (runs, S, A) one per run, or None for the default reward;
    goals (runs,): each run's goal state (transfer), default the domain's; q0 (S, A): initial
    values (with step size 0 and q0 = T log pi, the runs follow pi without learning).
    """
    R, S, A = config.runs, env.n_states, env.n_actions
    q = np.zeros((R, S, A)) if q0 is None else np.broadcast_to(q0, (R, S, A)).copy()
    per_run = reward_table is not None and reward_table.ndim == 3
    goal = np.full(R, env.goal_state) if goals is None else np.asarray(goals)
    returns = np.zeros((R, config.episodes))
    steps = np.zeros((R, config.episodes), dtype=np.int64)
    episode = np.zeros(R, dtype=np.int64)
    ep_return = np.zeros(R)
    ep_steps = np.zeros(R, dtype=np.int64)
    runs = np.arange(R)
    s = env.sample_start(R, rng)
    a = boltzmann_actions(q[runs, s], config.temperature, rng)
    active = runs
    while len(active):
        s_act, a_act = s[active], a[active]
        s2, r_default, done = env.step(s_act, a_act, rng, goals=goal[active])
        if reward_table is None:
            r = r_default
        else:
            r = reward_table[active, s_act, a_act] if per_run else reward_table[s_act, a_act]
        a2 = boltzmann_actions(q[active, s2], config.temperature, rng)
        target = r + config.gamma * np.where(done, 0.0, q[active, s2, a2])
        q[active, s_act, a_act] += config.alpha * (target - q[active, s_act, a_act])
        ep_return[active] += r_default
        ep_steps[active] += 1
        end = done | (ep_steps[active] >= config.max_steps)
        s[active], a[active] = s2, a2
        if end.any():
            ended = active[end]
            returns[ended, episode[ended]] = ep_return[ended]
            steps[ended, episode[ended]] = ep_steps[ended]
            episode[ended] += 1
            ep_return[ended] = 0.0
            ep_steps[ended] = 0
            s[ended] = env.sample_start(len(ended), rng)
            a[ended] = boltzmann_actions(q[ended, s[ended]], config.temperature, rng)
            active = active[episode[active] < config.episodes]
    return returns, steps


def rescale_to_default(reward: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Affine map of a recovered reward onto the default reward's range [-1, 0] (SPEC section 7):
    returns the rescaled table and the (min, max) it mapped from; a constant reward maps to -1."""
    lo, hi = float(reward.min()), float(reward.max())
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        return np.full_like(reward, -1.0), lo, hi
    return -1.0 + (reward - lo) / (hi - lo), lo, hi
