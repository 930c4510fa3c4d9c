"""The four-rooms domain of Sutton, Precup & Singh (1999) as a tabular model (SPEC section 7).

Axis order is pinned once: `P[s, a, s']`. States are the 104 open cells of the 13 x 13 map,
numbered row-major; actions are 0 up, 1 down, 2 left, 3 right. A move succeeds with probability
1 - slip (2/3); otherwise one of the other three directions is taken, each with probability slip/3.
A move into a wall leaves the agent in place. The goal cell is absorbing and ends the episode;
the default reward is -1 a step and 0 for the step that reaches the goal.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

LAYOUT = """\
wwwwwwwwwwwww
w     w     w
w     w     w
w           w
w     w     w
w     w     w
ww wwww     w
w     www www
w     w     w
w     w     w
w           w
w     w     w
wwwwwwwwwwwww"""

MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]])  # up, down, left, right
HALLWAYS = ((3, 6), (6, 2), (7, 9), (10, 6))


def wall_grid() -> np.ndarray:
    """(13, 13) bool, True at walls."""
    return np.array([[ch == "w" for ch in line] for line in LAYOUT.splitlines()])


@dataclass(frozen=True)
class FourRooms:
    goal: tuple[int, int] = (11, 11)
    slip: float = 1.0 / 3.0
    gamma: float = 0.99

    @cached_property
    def cells(self) -> np.ndarray:
        """(S, 2) int: (row, column) of each open cell, row-major."""
        return np.argwhere(~wall_grid())

    @property
    def n_states(self) -> int:
        return len(self.cells)

    n_actions = 4

    @cached_property
    def index(self) -> np.ndarray:
        """(13, 13) int: state number of each open cell, -1 at walls."""
        idx = -np.ones(wall_grid().shape, dtype=np.int64)
        idx[self.cells[:, 0], self.cells[:, 1]] = np.arange(self.n_states)
        return idx

    def state_of(self, row: int, col: int) -> int:
        s = int(self.index[row, col])
        if s < 0:
            raise ValueError(f"cell ({row}, {col}) is a wall")
        return s

    @cached_property
    def goal_state(self) -> int:
        return self.state_of(*self.goal)

    @cached_property
    def room(self) -> np.ndarray:
        """(S,) int in 0..3: upper-left, upper-right, lower-left, lower-right; hallways join the
        room above (vertical hallways) or to the left (horizontal ones)."""
        r, c = self.cells[:, 0], self.cells[:, 1]
        room = np.zeros(self.n_states, dtype=np.int64)
        right = c >= 7
        lower_left = (c <= 5) & (r >= 7)
        lower_right = (c >= 7) & (r >= 8)
        room[right] = 1
        room[lower_left] = 2
        room[lower_right] = 3
        for (hr, hc), k in zip(HALLWAYS, (0, 0, 1, 2), strict=True):
            room[self.state_of(hr, hc)] = k
        return room

    @cached_property
    def start_states(self) -> np.ndarray:
        """States of the upper-left room (rows 1-5, columns 1-5)."""
        r, c = self.cells[:, 0], self.cells[:, 1]
        return np.flatnonzero((r >= 1) & (r <= 5) & (c >= 1) & (c <= 5))

    @cached_property
    def transitions(self) -> np.ndarray:
        """P[s, a, s'] (S, A, S): the slip model; the goal is absorbing (self-loop)."""
        S, A = self.n_states, self.n_actions
        walls = wall_grid()
        nxt = np.empty((S, A), dtype=np.int64)  # deterministic successor of each direction
        for a, (dr, dc) in enumerate(MOVES):
            rr, cc = self.cells[:, 0] + dr, self.cells[:, 1] + dc
            blocked = walls[rr, cc]
            nxt[:, a] = np.where(blocked, np.arange(S), self.index[rr, cc])
        P = np.zeros((S, A, S))
        for a in range(A):
            for d in range(A):
                prob = 1.0 - self.slip if d == a else self.slip / (A - 1)
                np.add.at(P, (np.arange(S), a, nxt[:, d]), prob)
        P[self.goal_state] = 0.0
        P[self.goal_state, :, self.goal_state] = 1.0
        return P

    @cached_property
    def cumulative_transitions(self) -> np.ndarray:
        c = np.cumsum(self.transitions, axis=2)
        c[..., -1] = 1.0
        return c

    @cached_property
    def compact_transitions(self) -> tuple[np.ndarray, np.ndarray]:
        """(S, A, K) positions and cumulative probabilities of the only next states a draw can
        land on: 0, those of positive probability and the last (the row's steps), padded with
        the last. Since the cumulative row is flat between its steps, the number of its entries
        below u is the position of the first step at or above u: `step`'s draw, from K entries
        instead of S."""
        c = self.cumulative_transitions
        S, A, n = c.shape
        keep = self.transitions > 0
        keep[..., 0] = keep[..., -1] = True
        K = int(keep.sum(axis=2).max())
        positions = np.full((S, A, K), n - 1)
        values = np.ones((S, A, K))
        rank = np.cumsum(keep, axis=2) - 1  # slot of each kept position in its row
        s, a, j = np.nonzero(keep)
        positions[s, a, rank[s, a, j]] = j
        values[s, a, rank[s, a, j]] = c[s, a, j]
        return positions, values

    def default_reward_table(self) -> np.ndarray:
        """(S, A) expected default reward: -1 a step, 0 for the step that reaches the goal."""
        return -1.0 + self.transitions[:, :, self.goal_state]

    def step(
        self, s: np.ndarray, a: np.ndarray, rng: np.random.Generator, goals: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised step of many agents: states (B,), actions (B,) ->
        next states (B,), default rewards (B,), reached-goal flags (B,).

        `goals` (B,) gives each agent its own goal state (the transfer task); by default the
        domain's goal. No agent ever steps from its goal (episodes end on arrival), so the goal
        row of the model is never sampled and one model serves every goal.
        """
        u = rng.random(s.shape)
        positions, values = self.compact_transitions
        s2 = positions[s, a, np.count_nonzero(values[s, a] < u[:, None], axis=1)]
        done = s2 == (self.goal_state if goals is None else goals)
        return s2, np.where(done, 0.0, -1.0), done

    def default_reward_for(self, goal: int) -> np.ndarray:
        """(S, A) expected default reward with the goal at state `goal`."""
        return -1.0 + self.transitions[:, :, goal]

    @cached_property
    def transfer_goals(self) -> np.ndarray:
        """The cells of the lower-right room, where the transfer task's goal moves (paper 7.1)."""
        return np.flatnonzero(self.room == 3)

    def sample_start(self, size: int, rng: np.random.Generator) -> np.ndarray:
        return rng.choice(self.start_states, size=size)

    def state_features(self, kind: str) -> np.ndarray:
        """(S, f) state features for a linear policy class (`--policy-features`):
        "tabular" one-hot states; "rooms" one-hot room; "rooms-xy" one-hot room, then the row and
        column (scaled to [0, 1]) inside each room's block (room-local coordinates)."""
        S = self.n_states
        if kind == "tabular":
            return np.eye(S)
        onehot = np.eye(4)[self.room]
        if kind == "rooms":
            return onehot
        if kind == "rooms-xy":
            xy = self.cells / 12.0
            local = (onehot[:, :, None] * xy[:, None, :]).reshape(S, 8)
            return np.hstack([onehot, local])
        raise ValueError(f"unknown policy features '{kind}': choose tabular, rooms or rooms-xy")
