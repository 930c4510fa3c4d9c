"""Small gridworlds with a heading, a key, a door, lava and a goal, solved exactly: the suite's
tasks where the reward must reach past the demonstrations (other starts, a moved door).

The agent stands on a cell facing one of four headings and acts as in MiniGrid (Chevalier-Boisvert
et al. 2023): 0 turn left, 1 turn right, 2 forward, 3 pick up, 4 toggle. Forward moves into the
faced cell unless it is a wall, a closed door or the key not yet picked up; entering the goal
ends the episode with reward 1, entering lava ends it with reward 0 (a failure); every other step
is worth 0. Pick up takes the key when the agent faces it; toggle opens the faced door when the
agent carries the key and closes it when it is open. `slip` is the probability that forward
fails and the agent stays where it is.

A state is (position, heading, key carried, door open) over every interior cell of the map, walls
included (they are never occupied), so that maps that differ only in where their walls, doors
and keys are share one state numbering: a reward recovered on one map can be used on another
(`transfer`). `World.P` is a toy-text table (`P[s][a] = [(probability, next state, reward,
terminated)]`, as gymnasium's FrozenLake has), so `benchmarks/suite_tasks.py` plans its experts and
scores rewards on it exactly; the gymnasium environment (`GridEnv`, registered as
`gridworlds:NAME-v0` when this module is imported) steps that table.

Maps: "#" wall, "." floor, "K" key, "D" door (closed), "G" goal, "L" lava, "S" a start cell
(floor; every heading, no key, door closed, uniformly).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np

from stages.common.tables import optimal_q, table_arrays

HEADINGS = np.array([[0, 1], [1, 0], [0, -1], [-1, 0]])  # east, south, west, north (row, col)
LEFT, RIGHT, FORWARD, PICKUP, TOGGLE = range(5)
ACTION_NAMES = ("left", "right", "forward", "pickup", "toggle")

AHEAD = (".", "#", "L", "D", "O", "K", "G")  # floor, wall, lava, closed door, open door, key, goal

MAPS: dict[str, tuple[str, ...]] = {
    # two rooms joined by a gap: option 0 to the gap, option 1 from it to the goal
    "tworooms": (
        "#########",
        "#S..#...#",
        "#S..#...#",
        "#S......#",
        "#S..#..G#",
        "#########",
    ),
    # a key, a locked door, the goal: options get the key, open the door, reach the goal
    "keydoor": (
        "########",
        "#S.#...#",
        "#K.#...#",
        "#S.D...#",
        "#S.#..G#",
        "########",
    ),
    # the same world with the door one row up (a changed layout: the expert's route is walled)
    "keydoor-door-moved": (
        "########",
        "#S.#...#",
        "#K.D...#",
        "#S.#...#",
        "#S.#..G#",
        "########",
    ),
    # the door moved and the key on the other side of the room
    "keydoor-key-moved": (
        "########",
        "#S.#...#",
        "#S.D...#",
        "#S.#...#",
        "#SK#..G#",
        "########",
    ),
    # a corridor along a strip of lava: stepping into it ends the episode as a failure
    "lavacorridor": (
        "#########",
        "#S......#",
        "#S.LLL..#",
        "#S.....G#",
        "#########",
    ),
    # the same corridor with the gap through the lava moved to the other end
    "lavacorridor-moved": (
        "#########",
        "#S......#",
        "#S..LLL.#",
        "#S.....G#",
        "#########",
    ),
}


@dataclass(frozen=True)
class World:
    """One map's tabular model. `rows` the map (see the module docstring); `slip` the probability
    that forward leaves the agent in place; `starts` "map" (the cells marked S) or "anywhere"
    (every floor cell, every heading, no key: the start spread over the map)."""

    rows: tuple[str, ...]
    slip: float = 0.0
    starts: str = "map"

    @cached_property
    def grid(self) -> np.ndarray:
        return np.array([list(r) for r in self.rows])

    @cached_property
    def interior(self) -> np.ndarray:
        """(C, 2) the interior cells (row, column), row-major: the positions a state can name."""
        h, w = self.grid.shape
        r, c = np.meshgrid(np.arange(1, h - 1), np.arange(1, w - 1), indexing="ij")
        return np.stack([r.ravel(), c.ravel()], axis=1)

    @property
    def has_key(self) -> bool:
        return bool((self.grid == "K").any())

    @property
    def has_door(self) -> bool:
        return bool((self.grid == "D").any())

    @property
    def n_actions(self) -> int:
        return 5 if (self.has_key or self.has_door) else 3

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(positions, headings, key carried, door open): the state's mixed radix (a map without
        a key or a door has one value of that flag)."""
        return len(self.interior), 4, 1 + self.has_key, 1 + self.has_door

    @property
    def n_states(self) -> int:
        return int(np.prod(self.shape))

    def encode(self, pos: int, heading: int, key: int, door: int) -> int:
        return int(np.ravel_multi_index((pos, heading, key, door), self.shape))

    def decode(self, s) -> tuple[np.ndarray, ...]:
        """(position, heading, key carried, door open) of state(s) s."""
        return np.unravel_index(np.asarray(s), self.shape)

    def cell_of(self, pos) -> np.ndarray:
        """(..., 2) the (row, column) of interior position(s) pos."""
        return self.interior[np.asarray(pos)]

    def _position(self, row: int, col: int) -> int:
        return int((row - 1) * (self.grid.shape[1] - 2) + (col - 1))

    @cached_property
    def start_states(self) -> np.ndarray:
        """The states an episode starts in, uniformly."""
        mark = "S" if self.starts == "map" else "S."
        cells = [i for i, (r, c) in enumerate(self.interior) if self.grid[r, c] in mark]
        return np.array([self.encode(p, h, 0, 0) for p in cells for h in range(4)])

    @cached_property
    def P(self) -> dict[int, dict[int, list[tuple[float, int, float, bool]]]]:
        """The toy-text table: P[s][a] = [(probability, next state, reward, terminated), ...]."""
        return {s: {a: self._outcomes(s, a) for a in range(self.n_actions)} for s in range(self.n_states)}

    def _outcomes(self, s: int, a: int) -> list[tuple[float, int, float, bool]]:
        pos, heading, key, door = (int(x) for x in self.decode(s))
        row, col = self.cell_of(pos)
        if self.grid[row, col] in "#GL" or (self.grid[row, col] == "K" and not key):
            return [(1.0, s, 0.0, True)]  # never occupied: an absorbing dummy
        fr, fc = np.array([row, col]) + HEADINGS[heading]
        ahead = self.grid[fr, fc]
        stay = (1.0, s, 0.0, False)
        if a == LEFT:
            return [(1.0, self.encode(pos, (heading - 1) % 4, key, door), 0.0, False)]
        if a == RIGHT:
            return [(1.0, self.encode(pos, (heading + 1) % 4, key, door), 0.0, False)]
        if a == PICKUP:
            take = ahead == "K" and not key
            return [(1.0, self.encode(pos, heading, 1, door), 0.0, False)] if take else [stay]
        if a == TOGGLE:
            if ahead == "D" and (key or door):
                return [(1.0, self.encode(pos, heading, key, 1 - door), 0.0, False)]
            return [stay]
        blocked = ahead == "#" or (ahead == "D" and not door) or (ahead == "K" and not key)
        if blocked:
            return [stay]
        moved = self.encode(self._position(fr, fc), heading, key, door)
        outcome = (1.0 - self.slip, moved, 1.0 if ahead == "G" else 0.0, ahead in "GL")
        return [outcome] if self.slip == 0 else [outcome, (self.slip, s, 0.0, False)]

    @cached_property
    def initial_state_distrib(self) -> np.ndarray:
        isd = np.zeros(self.n_states)
        isd[self.start_states] = 1.0 / len(self.start_states)
        return isd

    def ahead(self, s) -> np.ndarray:
        """What the agent faces at state(s) s, as an index into AHEAD: the cell in front of it
        (a key it carries no longer lies there; a door is open or closed)."""
        pos, heading, key, door = self.decode(np.asarray(s))
        front = self.cell_of(pos) + HEADINGS[heading]
        kind = self.grid[front[..., 0], front[..., 1]]
        kind = np.where((kind == "K") & (key == 1), ".", kind)
        kind = np.where((kind == "D") & (door == 1), "O", np.where(kind == "S", ".", kind))
        return np.vectorize(AHEAD.index, otypes=[np.int64])(kind)

    def features(self) -> np.ndarray:
        """(S, f) state features for the expert's policy class: a constant, one-hot row and
        column each crossed with the heading, the heading, key carried, door open, and what the
        agent faces (one-hot of AHEAD: MiniGrid's agent sees the cells in front of it)."""
        pos, heading, key, door = self.decode(np.arange(self.n_states))
        cell = self.cell_of(pos)
        h, w = self.grid.shape
        rows = np.eye(h)[cell[:, 0]][:, 1:-1]
        cols = np.eye(w)[cell[:, 1]][:, 1:-1]
        head = np.eye(4)[heading]
        cross = lambda x: (x[:, :, None] * head[:, None, :]).reshape(len(x), -1)  # noqa: E731
        view = np.eye(len(AHEAD))[self.ahead(np.arange(self.n_states))]
        return np.hstack(
            [np.ones((self.n_states, 1)), cross(rows), cross(cols), head, key[:, None], door[:, None], view]
        )

    @cached_property
    def dividing_column(self) -> int | None:
        """The interior column that is wall but for one gap (tworooms), else None."""
        walls = (self.grid[1:-1, 1:-1] == "#").sum(axis=0)
        col = int(np.argmax(walls))
        return col + 1 if walls[col] == self.grid.shape[0] - 3 else None

    @property
    def n_options(self) -> int:
        return 3 if self.has_key else (2 if self.dividing_column is not None else 1)

    def option_of(self, s) -> int:
        """The expert's option at state s: keydoor maps 0 until the key is carried, 1 until the
        door is open, 2 after; tworooms 0 left of the dividing wall's column, 1 from it on (the
        switch at the gap, a sub-goal); one option elsewhere."""
        pos, _, key, door = (int(x) for x in self.decode(s))
        if self.has_key:
            return 0 if not key else (1 if not door else 2)
        if self.dividing_column is not None:
            return int(self.cell_of(pos)[1] >= self.dividing_column)
        return 0


def demonstrations(
    w: World,
    *,
    episodes: int,
    noise: float,
    seed: int,
    gamma: float = 0.99,
    max_steps: int = 200,
    option_memory: bool = False,
) -> dict[str, np.ndarray]:
    """`episodes` demonstrations of the planned expert (greedy in Q* of the map's own reward, a
    uniformly random action with probability `noise`), as the arrays of `ocrirl demos import`'s
    .npz: offsets, states, actions, options (`World.option_of`; with `option_memory` an option,
    once left, is never taken up again: tworooms' option 1 from the first arrival at the gap
    on), terminated, final_states, state_features, n_states, n_actions."""
    reward, _, going_on = table_arrays(w.P, w.n_states, w.n_actions)
    policy = optimal_q(reward, going_on, gamma).argmax(axis=1)
    rng = np.random.default_rng(seed)
    states, actions, options, offsets, absorbed, finals = [], [], [], [0], [], []
    for _ in range(episodes):
        s, done, reached = int(rng.choice(w.start_states)), False, 0
        for _ in range(max_steps):
            a = int(policy[s]) if rng.random() >= noise else int(rng.integers(w.n_actions))
            reached = max(reached, w.option_of(s)) if option_memory else w.option_of(s)
            states.append(s), actions.append(a), options.append(reached)
            outcomes = w.P[s][a]
            _, s, _, done = outcomes[rng.choice(len(outcomes), p=[o[0] for o in outcomes])]
            if done:
                break
        offsets.append(len(states)), absorbed.append(bool(done)), finals.append(int(s))
    return {
        "offsets": np.array(offsets),
        "states": np.array(states),
        "actions": np.array(actions),
        "options": np.array(options),
        "terminated": np.array(absorbed),
        "final_states": np.array(finals),
        "state_features": w.features(),
        "n_states": np.array(w.n_states),
        "n_actions": np.array(w.n_actions),
    }


@cache
def world(name: str, *, slip: float = 0.0, starts: str = "map") -> World:
    """The World of map `name` (MAPS), one per arguments (its table is built once: environments
    made again share it, and never change it)."""
    if name not in MAPS:
        raise KeyError(f"unknown map '{name}': choose from {', '.join(MAPS)}")
    return World(MAPS[name], slip=slip, starts=starts)


try:  # the environment is the `gym` extra's; the tables above need only numpy
    import gymnasium as gym
except ImportError:  # pragma: no cover - the test extra has gymnasium
    gym = None

if gym is not None:

    class GridEnv(gym.Env):
        """A World as a gymnasium environment: Discrete observations (the state number) and
        actions; reset draws a start state, step samples the table."""

        metadata = {"render_modes": []}

        def __init__(self, name: str = "keydoor", slip: float = 0.0, starts: str = "map") -> None:
            self.world = world(name, slip=slip, starts=starts)
            self.P = self.world.P
            self.initial_state_distrib = self.world.initial_state_distrib
            self.observation_space = gym.spaces.Discrete(self.world.n_states)
            self.action_space = gym.spaces.Discrete(self.world.n_actions)
            self.s = 0

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            starts = self.world.start_states
            self.s = int(starts[self.np_random.integers(len(starts))])
            return self.s, {}

        def step(self, action):
            outcomes = self.P[self.s][int(action)]
            probs = np.array([o[0] for o in outcomes])
            k = int(np.searchsorted(np.cumsum(probs), self.np_random.random(), side="right"))
            _, s2, r, done = outcomes[min(k, len(outcomes) - 1)]
            self.s = int(s2)
            return self.s, float(r), bool(done), False, {}


ENVS: dict[str, dict] = {
    "TwoRooms-v0": {"name": "tworooms"},
    "TwoRoomsAnywhere-v0": {"name": "tworooms", "starts": "anywhere"},
    "KeyDoor-v0": {"name": "keydoor"},
    "KeyDoorDoorMoved-v0": {"name": "keydoor-door-moved"},
    "KeyDoorKeyMoved-v0": {"name": "keydoor-key-moved"},
    "KeyDoorAnywhere-v0": {"name": "keydoor", "starts": "anywhere"},
    "KeyDoorSlippery-v0": {"name": "keydoor", "slip": 0.2},
    "LavaCorridor-v0": {"name": "lavacorridor"},
    "LavaCorridorMoved-v0": {"name": "lavacorridor-moved"},
    "LavaCorridorAnywhere-v0": {"name": "lavacorridor", "starts": "anywhere"},
}
MAX_EPISODE_STEPS = 200


def register() -> None:
    """Register every ENVS entry with gymnasium (idempotent), capped at MAX_EPISODE_STEPS steps;
    the entry point names this module, so `--env gridworlds:KeyDoor-v0` works wherever
    benchmarks/ is on the path (PYTHONPATH)."""
    for env_id, kwargs in ENVS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="gridworlds:GridEnv",
                kwargs=kwargs,
                max_episode_steps=MAX_EPISODE_STEPS,
            )


if gym is not None:  # `--env gridworlds:KeyDoor-v0` imports this module, which registers its ids
    register()
