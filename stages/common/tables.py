"""Toy-text transition tables as arrays, and their optimal values by value iteration.

A toy-text model (gymnasium's FrozenLake, Taxi, CliffWalking, and the test gridworlds of
benchmarks/gridworlds.py) is `P[s][a] = [(probability, next state, reward, terminated), ...]`.
`table_arrays` reads it into the expected reward (S, A), the transitions P[s, a, s'] (S, A, S) and
the part of them that goes on (zero where the move terminates: the absorbing state is worth 0);
`optimal_q` solves Q* of a reward (S, A) on the part that goes on.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

Model = Mapping[int, Mapping[int, Sequence[tuple]]] | Sequence[Sequence[Sequence[tuple]]]


def table_arrays(model: Model, n_states: int, n_actions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(reward (S, A), moves (S, A, S), going_on (S, A, S)) of a toy-text model: the expected
    reward of each (s, a), the probability of each next state, and that of moving to it and going
    on (the outcomes that terminate removed)."""
    rows = [(s, a, *o[:4]) for s in range(n_states) for a in range(n_actions) for o in model[s][a]]
    s, a, p, s2, r, d = (np.asarray(c) for c in zip(*rows, strict=True))
    s, a, s2 = s.astype(np.int64), a.astype(np.int64), s2.astype(np.int64)
    p, r, d = p.astype(float), r.astype(float), d.astype(bool)
    reward = np.zeros((n_states, n_actions))
    np.add.at(reward, (s, a), p * r)
    moves = np.zeros((n_states, n_actions, n_states))
    np.add.at(moves, (s, a, s2), p)
    going_on = np.zeros_like(moves)
    np.add.at(going_on, (s, a, s2), np.where(d, 0.0, p))
    return reward, moves, going_on


def optimal_q(reward: np.ndarray, going_on: np.ndarray, gamma: float, tol: float = 1e-12) -> np.ndarray:
    """(S, A) Q* = reward + gamma going_on V* by value iteration (reward (S, A), going_on
    (S, A, S): a terminating move is worth its reward alone), until the sup-norm change of V is
    below `tol` times the reward's scale."""
    scale = max(1.0, float(np.abs(reward).max()))
    v = np.zeros(reward.shape[0])
    while True:
        q = reward + gamma * going_on @ v
        v_new = q.max(axis=1)
        if np.max(np.abs(v_new - v)) <= tol * scale:
            return reward + gamma * going_on @ v_new
        v = v_new


def optimal_advantage(model: Model, n_states: int, n_actions: int, gamma: float) -> np.ndarray:
    """(S, A) A*(s, a) = Q*(s, a) - max_a' Q*(s, a') of the model's own reward: 0 at an optimal
    action, negative elsewhere."""
    reward, _, going_on = table_arrays(model, n_states, n_actions)
    q = optimal_q(reward, going_on, gamma)
    return q - q.max(axis=1, keepdims=True)


def goal_reward(model: Model, n_states: int, n_actions: int) -> float:
    """The reward of the task's goal: the largest reward of a terminating outcome, over the
    states that an action can leave (FrozenLake's 1, Taxi's 20, CliffWalking's -1 step into the
    goal; absorbing dummies that only loop to themselves are not counted)."""
    best = -np.inf
    for s in range(n_states):
        outcomes = [o for a in range(n_actions) for o in model[s][a]]
        if all(o[3] and o[1] == s for o in outcomes):
            continue  # an absorbing state's dummy row
        best = max([best, *(float(o[2]) for o in outcomes if o[3])])
    return best


def live_states(model: Model, n_states: int, n_actions: int) -> np.ndarray:
    """(S,) bool: the states some action leaves (not an absorbing state's dummy row)."""
    return np.array(
        [not all(o[3] and o[1] == s for a in range(n_actions) for o in model[s][a]) for s in range(n_states)]
    )


def goal_probability(model: Model, policy: np.ndarray, goal: float, horizon: int = 400) -> np.ndarray:
    """(S,) the probability that the deterministic `policy` (S,) ends an episode started at each
    state with a terminating outcome of reward at least `goal` within `horizon` steps, exactly
    (the chain's distribution pushed forward, h_t = at_goal + P_pi h_{t-1})."""
    S = len(policy)
    step, at_goal = np.zeros((S, S)), np.zeros(S)
    for s in range(S):
        for p, s2, r, done, *_ in model[s][int(policy[s])]:
            if done:
                at_goal[s] += p * (r >= goal)
            else:
                step[s, s2] += p
    total = np.zeros(S)
    for _ in range(horizon):
        total = at_goal + step @ total
    return total


REACH = 0.9  # a state reaches the goal under a reward when it does at least this share as often


def no_trap_check(
    model: Model, n_states: int, n_actions: int, gamma: float, *, horizon: int = 400, reach: float = REACH
) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """`trapped_states` for many rewards on one model: the task's own optimal policy and its
    goal probabilities solved once; returns (reward (S, A), terminal (S,) or None) -> (reached,
    trapped) (S,) bool each (`trapped_states` says what terminal is)."""
    own, moves, going_on = table_arrays(model, n_states, n_actions)
    goal = goal_reward(model, n_states, n_actions)
    best = goal_probability(model, optimal_q(own, going_on, gamma).argmax(axis=1), goal, horizon)
    reached = live_states(model, n_states, n_actions) & (best > 0)

    def check(reward: np.ndarray, terminal: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        if terminal is not None:
            reward = with_terminal_value(reward, moves, going_on, terminal, gamma)
        mine = goal_probability(model, optimal_q(reward, going_on, gamma).argmax(axis=1), goal, horizon)
        return reached, reached & (mine < reach * best)

    return check


def with_terminal_value(
    reward: np.ndarray, moves: np.ndarray, going_on: np.ndarray, terminal: np.ndarray, gamma: float
) -> np.ndarray:
    """(S, A) the expected reward of each (s, a) when a step that terminates in s' also earns
    gamma * terminal[s'] (`stages.method.extend.TabularReward.transition_reward`): reward (S, A)
    + gamma * sum_s' (moves - going_on)[s, a, s'] terminal[s'], so that value iteration on
    `going_on` solves the learner's task exactly."""
    return reward + gamma * (moves - going_on) @ np.asarray(terminal, float)


def trapped_states(
    model: Model,
    reward: np.ndarray,
    gamma: float,
    *,
    terminal: np.ndarray | None = None,
    horizon: int = 400,
    reach: float = REACH,
) -> tuple[np.ndarray, np.ndarray]:
    """The no-trap check of a learner's reward (S, A) on a toy-text model (issue 27): from every
    state some action leaves, does the reward's optimal policy (value iteration; an absorbing
    state worth `terminal` (S,) on arrival, 0 without it; ties to the lowest action) reach the
    goal (`goal_reward`) at least `reach` as often as the task's own reward's optimal policy
    does from there? Returns (the states where the own reward's policy reaches the goal (S,)
    bool, the trapped ones among them)."""
    S, A = reward.shape
    return no_trap_check(model, S, A, gamma, horizon=horizon, reach=reach)(reward, terminal)
