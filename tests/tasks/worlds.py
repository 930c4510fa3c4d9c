"""The gridworlds of benchmarks/gridworlds.py for the tests, and what a reward's optimal policy
does on them, solved exactly: value iteration on the map's own table (no learner, no sampling).

A start "reaches the goal" when the optimal policy's probability of ending the episode at the
goal (rather than in lava, or never) is at least REACH of the task's own reward's optimal
policy's from the same start (1 where both are deterministic)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import gridworlds  # noqa: E402, F401  (the tests take the maps from here)

from stages.common import tables  # noqa: E402
from stages.common.tables import REACH, optimal_q, table_arrays  # noqa: E402
from stages.method.support import terminal_values  # noqa: E402


def greedy_policy(reward: np.ndarray, w, gamma: float = 0.99) -> np.ndarray:
    """(S,) a greedy action of Q* of `reward` (S, A) on the map's table, the absorbing states
    worth 0 (the reward's own placement decides whether ending is good); ties to the lowest."""
    _, _, going_on = table_arrays(w.P, w.n_states, w.n_actions)
    return optimal_q(reward, going_on, gamma).argmax(axis=1)


def goal_probability(policy: np.ndarray, w, horizon: int = 400) -> np.ndarray:
    """(S,) the probability that `policy` (S,) ends an episode started at each state at the goal
    within `horizon` steps (`stages.common.tables.goal_probability`)."""
    return tables.goal_probability(w.P, policy, tables.goal_reward(w.P, w.n_states, w.n_actions), horizon)


class Balance:
    """A balancing task on a line (a tabular CartPole): positions 0..n-1, falls at both ends
    (absorbing, reward 0); actions push left, hold, push right; a wind pushes one cell more either
    way with probability `wind` each step; while the pole stands a step is worth 1 at the middle,
    less towards the ends (so the planned expert's push towards the middle is its only optimal
    action). Episodes end at a time limit, but for a rare fall."""

    def __init__(self, n: int = 7, wind: float = 0.3) -> None:
        self.n_states, self.n_actions = n, 3
        self.P: dict = {}
        for s in range(n):
            self.P[s] = {}
            for a in range(3):
                if s in (0, n - 1):
                    self.P[s][a] = [(1.0, s, 0.0, True)]
                    continue
                out: dict[int, float] = {}
                for push, p in ((-1, wind / 2), (0, 1 - wind), (1, wind / 2)):
                    s2 = min(max(s + (a - 1) + push, 0), n - 1)
                    out[s2] = out.get(s2, 0.0) + p
                fell = (0, n - 1)
                worth = 1.0 - abs(s - n // 2) / n
                self.P[s][a] = [(p, s2, worth * (s2 not in fell), s2 in fell) for s2, p in out.items()]
        self.start_states = np.array([n // 2])

    def option_of(self, s) -> int:
        return 0

    def features(self) -> np.ndarray:
        return np.hstack([np.ones((self.n_states, 1)), np.eye(self.n_states)])


class ToyText:
    """A gymnasium toy-text environment as a task of `gridworlds.demonstrations`: its table, its
    start states (repeated by their probability), one option, the state features `features`."""

    def __init__(self, env_id: str, features: np.ndarray, **kwargs) -> None:
        import gymnasium as gym

        env = gym.make(env_id, **kwargs)
        u = env.unwrapped
        self.P, self.n_states, self.n_actions = u.P, int(env.observation_space.n), int(env.action_space.n)
        isd = np.asarray(u.initial_state_distrib)
        starts = np.flatnonzero(isd > 0)
        self.start_states = np.repeat(starts, np.round(isd[starts] / isd[starts].min()).astype(int))
        self._features = features
        env.close()

    def option_of(self, s) -> int:
        return 0

    def features(self) -> np.ndarray:
        return self._features


def grid_features(n_rows: int, n_cols: int) -> np.ndarray:
    """(S, 1 + rows + cols): a constant and one-hot row and column (the suite's FrozenLake's)."""
    s = np.arange(n_rows * n_cols)
    return np.hstack([np.ones((len(s), 1)), np.eye(n_rows)[s // n_cols], np.eye(n_cols)[s % n_cols]])


def alive_probability(policy: np.ndarray, w, horizon: int = 200) -> np.ndarray:
    """(S,) the probability that `policy` (S,) has not ended an episode started at each state
    within `horizon` steps (exact)."""
    S = w.n_states
    step = np.zeros((S, S))
    for s in range(S):
        for p, s2, _, done in w.P[s][int(policy[s])]:
            if not done:
                step[s, s2] += p
    alive = np.ones(S)
    for _ in range(horizon):
        alive = step @ alive
    return alive


def trapped_starts(
    reward: np.ndarray, w, starts: np.ndarray | None = None, ends: np.ndarray | None = None
) -> np.ndarray:
    """The start states (default: the map's) from which the task's own reward's optimal policy
    reaches the goal but `reward`'s does not (below REACH of it): `stages.common.tables.trapped_states`,
    with `ends` (S,) bool (/extend's demonstrated endings) an arrival in any other absorbing
    state costing what evaluate's learner pays (`stages.method.support.terminal_values`)."""
    starts = w.start_states if starts is None else starts
    terminal = None if ends is None else terminal_values(ends, 0.99)
    _, trapped = tables.trapped_states(w.P, reward, 0.99, terminal=terminal, reach=REACH)
    return starts[trapped[starts]]
