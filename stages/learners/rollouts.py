"""Call-and-return execution of options (Sutton et al. 1999; Bacon et al. 2017), vectorised
across episodes, and the ragged demonstration layout (SPEC section 2).

A demonstration set of N trajectories is stored as concatenated steps with `offsets` (N+1,):
step t of trajectory tau is `(w_t, s_t, a_t, b_t, r_t)`. `b_0 = 1`; for t >= 1, `b_t = 1` when
option `w_{t-1}` terminated at `s_t` and an option was chosen again (possibly the same one).
Each trajectory ends in `final_state` (N,), `absorbed` (N,) telling whether it reached an absorbing
state or was truncated by the step cap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Demonstrations:
    offsets: np.ndarray  # (N+1,) int64
    option: np.ndarray  # (T,) int64
    state: np.ndarray  # (T,) int64
    action: np.ndarray  # (T,) int64
    termination: np.ndarray  # (T,) bool
    reward: np.ndarray  # (T,) float64
    final_state: np.ndarray  # (N,) int64
    absorbed: np.ndarray  # (N,) bool

    @property
    def n_trajectories(self) -> int:
        return len(self.offsets) - 1

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    @property
    def trajectory(self) -> np.ndarray:
        """(T,) trajectory index of each step."""
        return np.repeat(np.arange(self.n_trajectories), self.lengths)

    @property
    def time(self) -> np.ndarray:
        """(T,) step index t inside its trajectory."""
        return np.arange(len(self.state)) - np.repeat(self.offsets[:-1], self.lengths)

    def as_arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


def demos_from(arrays: dict[str, np.ndarray]) -> Demonstrations:
    """The demonstrations of a /demos group's datasets."""
    return Demonstrations(**{name: arrays[name] for name in Demonstrations.__dataclass_fields__})


class TabularTask(Protocol):
    """What `sarsa_conditions` needs of a domain: its sizes, a vectorised step of states (B,) and
    actions (B,) to next states (B,), the task's own ("default") rewards (B,) and terminations
    (B,), drawing from `rng`, and `sample_start(size, rng)` (size,) start states. Only a task
    with goals (four rooms) is passed `goals` (B,), and only when a condition sets them; it then
    has a `goal_state`."""

    @property
    def n_states(self) -> int: ...

    @property
    def n_actions(self) -> int: ...

    def step(
        self, s: np.ndarray, a: np.ndarray, rng, goals: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def sample_start(self, size: int, rng) -> np.ndarray: ...


def sample_rows(cumulative: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One categorical draw per row of a (B, C) cumulative-probability array."""
    u = rng.random(cumulative.shape[0])
    return np.minimum(np.count_nonzero(cumulative < u[:, None], axis=1), cumulative.shape[1] - 1)


def call_and_return(
    env: TabularTask,
    *,
    pi: np.ndarray,
    beta: np.ndarray,
    pi_omega: np.ndarray,
    n_episodes: int,
    max_steps: int,
    rng: np.random.Generator,
    noise: float = 0.0,
) -> Demonstrations:
    """Roll out N episodes of the option policy in lock-step.

    pi (K, S, A) intra-option policies; beta (K, S) terminations; pi_omega (S, K) policy over
    options. With probability `noise` a step's action is uniformly random instead (a noisy
    expert). One Python iteration per time step; every episode advances in one numpy operation.
    """
    cpi, cpo = np.cumsum(pi, axis=2), np.cumsum(pi_omega, axis=1)
    ids = np.arange(n_episodes)
    s = env.sample_start(n_episodes, rng)
    w = sample_rows(cpo[s], rng)
    b = np.ones(n_episodes, dtype=bool)
    final_state = np.zeros(n_episodes, dtype=np.int64)
    absorbed = np.zeros(n_episodes, dtype=bool)
    records = []
    for t in range(max_steps):
        a = sample_rows(cpi[w, s], rng)
        if noise > 0:
            a = np.where(rng.random(len(a)) < noise, rng.integers(pi.shape[2], size=len(a)), a)
        s2, r, done = env.step(s, a, rng)
        records.append((ids, np.full(len(ids), t), w, s, a, b, r))
        last = done | (t == max_steps - 1)
        final_state[ids[last]] = s2[last]
        absorbed[ids[done]] = True
        keep = ~last
        ids, s2, w = ids[keep], s2[keep], w[keep]
        if len(ids) == 0:
            break
        b = rng.random(len(ids)) < beta[w, s2]
        if b.any():
            w = w.copy()
            w[b] = sample_rows(cpo[s2[b]], rng)
        s = s2
    cols = [np.concatenate(c) for c in zip(*records, strict=True)]
    order = np.lexsort((cols[1], cols[0]))
    ep, _, w_, s_, a_, b_, r_ = (c[order] for c in cols)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(ep, minlength=n_episodes))])
    return Demonstrations(
        offsets=offsets.astype(np.int64),
        option=w_.astype(np.int64),
        state=s_.astype(np.int64),
        action=a_.astype(np.int64),
        termination=b_.astype(bool),
        reward=r_.astype(np.float64),
        final_state=final_state,
        absorbed=absorbed,
    )
