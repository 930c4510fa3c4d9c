"""The two hand-crafted car-on-the-hill options and their FQI experts (SPEC section 7).

- Subgoal of option 0 ("subgoal 1"): reach a state from which driving right at full throttle
  reaches the top. Its set G1 is tabulated on a grid (`full_throttle_reaches_top` at every grid
  state) and looked up at the nearest grid state.
- Option 1 ("subgoal 2"): drive to the top, i.e. the original task.
- Each option's policy is the greedy policy of FQI on its own small MDP: option 0 gets +1 for
  arriving in G1 or at the top, -1 for failing (all absorbing), 0 otherwise; option 1 gets the
  original reward. FQI learns from one-step transitions from uniformly drawn states and actions.
  The greedy actions are tabulated on the same grid.
- Terminations: option 0 terminates on arriving in G1; option 1 runs until the episode ends.
  The policy over options is deterministic: option 1 in G1, option 0 elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.domains.car_on_hill import dynamics as car
from stages.learners.fqi import FQIConfig, fitted_q_iteration

GRID = 151  # grid states per dimension, over p in [-1, 1] and v in [-3, 3]


def grid_states(size: int = GRID) -> np.ndarray:
    """(size * size, 2) grid states, p major."""
    p = np.linspace(*car.BOUNDS[0], size)
    v = np.linspace(*car.BOUNDS[1], size)
    return np.stack([g.ravel() for g in np.meshgrid(p, v, indexing="ij")], axis=1)


def grid_index(states: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest grid cell (i_p, i_v) of each state (B, 2), clipped to the grid."""
    lo, hi = car.BOUNDS[:, 0], car.BOUNDS[:, 1]
    idx = np.rint((np.asarray(states) - lo) / (hi - lo) * (size - 1)).astype(np.int64)
    idx = np.clip(idx, 0, size - 1)
    return idx[:, 0], idx[:, 1]


@dataclass(frozen=True)
class OptionExperts:
    subgoal: np.ndarray  # (G, G) bool: G1 at each grid state
    policy: np.ndarray  # (2, G, G) int8: greedy action index of each option's FQI expert

    @property
    def size(self) -> int:
        return self.subgoal.shape[0]

    def in_subgoal(self, states: np.ndarray) -> np.ndarray:
        """(B,) states of G1 (inside the bounds only)."""
        s = np.asarray(states)
        inside = (np.abs(s[:, 0]) <= 1) & (np.abs(s[:, 1]) <= 3)
        return inside & self.subgoal[grid_index(s, self.size)]

    def action_index(self, option: np.ndarray, states: np.ndarray) -> np.ndarray:
        ip, iv = grid_index(states, self.size)
        return self.policy[option, ip, iv].astype(np.int64)

    def option_choice(self, states: np.ndarray) -> np.ndarray:
        """The deterministic policy over options: 1 in G1, else 0."""
        return self.in_subgoal(states).astype(np.int64)


def learn_experts(
    rng: np.random.Generator,
    *,
    n_samples: int = 20_000,
    iterations: int = 30,
    size: int = GRID,
    n_jobs: int = 1,
) -> OptionExperts:
    """Tabulate G1 and learn both options' FQI experts (about a minute on 2 cores)."""
    grid = grid_states(size)
    subgoal = car.full_throttle_reaches_top(grid).reshape(size, size)
    tables = OptionExperts(subgoal=subgoal, policy=np.zeros((2, size, size), dtype=np.int8))
    s = rng.uniform(car.BOUNDS[:, 0], car.BOUNDS[:, 1], size=(n_samples, 2))
    a = rng.integers(2, size=n_samples)
    s2, r, done = car.step(s, car.ACTIONS[a])
    reached = (r > 0) | tables.in_subgoal(s2)
    r0 = np.where(r < 0, -1.0, np.where(reached, 1.0, 0.0))
    config = FQIConfig(iterations=iterations, n_jobs=n_jobs)
    policy = np.zeros((2, size, size), dtype=np.int8)
    for option, (rew, absorbing) in enumerate(((r0, done | reached), (r, done))):
        q = fitted_q_iteration(s, a, rew, s2, absorbing, n_actions=2, config=config, rng=rng)
        policy[option] = q.greedy(grid).reshape(size, size)
    return OptionExperts(subgoal=subgoal, policy=policy)
