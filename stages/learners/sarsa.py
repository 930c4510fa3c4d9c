"""SARSA with a Boltzmann policy on four rooms, vectorised across independent runs (SPEC section 7).

All runs advance together, one numpy operation per time step: each run plays its own episodes
(reset on reaching the goal or the step cap) until it has completed `episodes`. Q starts at zero.
The agent learns from `reward_table[s, a]` (the transition's own (s, a), SPEC section 10) or, with
`reward_table=None`, from the default reward; performance is always the undiscounted return under
the default reward (-1 a step, 0 for the step reaching the goal).

The same learner runs on any `TabularTask` (a model with vectorised steps): four rooms, or a
gymnasium toy-text environment's transition table (`stages.domains.envs.ToyTextTable`), whose own
reward is then the "default" one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from stages.learners.rollouts import TabularTask, sample_rows


@dataclass(frozen=True)
class SarsaConfig:
    runs: int = 20
    episodes: int = 200
    alpha: float = 0.5
    temperature: float = 0.1
    gamma: float = 0.99
    max_steps: int = 1000


def softmax_rows(x: np.ndarray) -> np.ndarray:
    """softmax along the rows of x (B, A), shifted by the row maximum: the operations of
    scipy.special.softmax(x, axis=1), without its array-API dispatch (a third of SARSA's time)."""
    shifted = np.exp(x - x.max(axis=1, keepdims=True))
    return shifted / shifted.sum(axis=1, keepdims=True)


def boltzmann_actions(q: np.ndarray, temperature, rng) -> np.ndarray:
    """One action per row of q (B, A) from softmax(q / T); T a number or (B, 1) per row."""
    return sample_rows(np.cumsum(softmax_rows(q / temperature), axis=1), rng)


@dataclass(frozen=True)
class Condition:
    """One SARSA condition: its training reward, settings and seed stream.

    reward_table: (S, A) for every run, (runs, S, A) one per run, or None for the default reward;
    goals (runs,): each run's goal state (transfer), default the domain's; q0 (S, A): initial
    values (with step size 0 and q0 = T log pi, the runs follow pi without learning);
    terminal (S,): with a reward table, the value of arriving in each state when the step
    terminates there, gamma times it added to that step's reward (`TabularReward.transition_reward`;
    None: every ending worth 0)."""

    reward_table: np.ndarray | None
    config: SarsaConfig
    rng: np.random.Generator
    goals: np.ndarray | None = None
    q0: np.ndarray | None = None
    terminal: np.ndarray | None = None


class ConditionStreams:
    """The generators of several conditions drawn as one: `at(runs).random(size)` draws, in
    condition order, as many numbers from each condition's own generator as `runs` (sorted,
    grouped by condition) holds runs of that condition, and concatenates them. So every
    condition sees the draws it would see alone."""

    def __init__(self, rngs: list[np.random.Generator], condition_of_run: np.ndarray) -> None:
        self.rngs, self.condition_of_run = rngs, condition_of_run
        self.counts = [0] * len(rngs)

    def at(self, runs: np.ndarray) -> ConditionStreams:
        self.counts = np.bincount(self.condition_of_run[runs], minlength=len(self.rngs)).tolist()
        return self

    def _draw(self, draw) -> np.ndarray:
        parts = [draw(g, n) for g, n in zip(self.rngs, self.counts, strict=True) if n]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def _check_size(self, size: int) -> None:
        """A draw must be one number per run of `at` (else the conditions' streams would shift);
        a ValueError, not an assert, so that `python -O` does not skip it."""
        if size != sum(self.counts):
            raise ValueError(f"draw of {size} numbers for {sum(self.counts)} runs")

    def random(self, size) -> np.ndarray:
        self._check_size(size if isinstance(size, int | np.integer) else math.prod(size))
        return self._draw(lambda g, n: g.random(n))

    def choice(self, a: np.ndarray, size: int) -> np.ndarray:
        self._check_size(size)
        return self._draw(lambda g, n: g.choice(a, size=n))


def sarsa_learning_curves(
    env: TabularTask,
    reward_table: np.ndarray | None,
    config: SarsaConfig,
    rng: np.random.Generator,
    *,
    goals: np.ndarray | None = None,
    q0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Returns (runs, episodes) default-reward returns and (runs, episodes) episode lengths of one
    condition (`Condition` explains the arguments)."""
    return sarsa_conditions(env, [Condition(reward_table, config, rng, goals, q0)])[0]


def sarsa_conditions(
    env: TabularTask,
    conditions: list[Condition],
    *,
    progress: Callable[..., None] | None = None,
    terminations: bool = False,
) -> list[tuple[np.ndarray, ...]]:
    """SARSA for several conditions at once: all their runs advance together, one numpy
    operation per time step for all of them, each condition drawing from its own generator
    (`ConditionStreams`), so each returns exactly what it returns alone. Per condition:
    (runs, episodes) default-reward returns and episode lengths, and with `terminations` also
    (runs, episodes) bool: the episode ended by termination (not by the step cap). The conditions
    must share the number of episodes. `progress(fraction, done)` each time another 5% of the
    episodes ended.
    `env`: four rooms or any `TabularTask`; goals are passed to its step only when a condition
    sets them. A task of one environment per run (`per_run`, stages.domains.envs.SteppedEnvs) is
    told which runs it steps or restarts (`rows`), and its step may end an episode without
    termination (a fourth array, truncated: the episode ends and SARSA bootstraps through it)."""
    episodes = {c.config.episodes for c in conditions}
    if len(episodes) != 1:
        raise ValueError("conditions run together must have the same number of episodes")
    E, S, A = episodes.pop(), env.n_states, env.n_actions
    sizes = [c.config.runs for c in conditions]
    R = sum(sizes)
    cond = np.repeat(np.arange(len(conditions)), sizes)
    per = lambda f, dtype=float: np.repeat(np.array([f(c) for c in conditions], dtype=dtype), sizes)  # noqa: E731
    alpha, temperature = per(lambda c: c.config.alpha), per(lambda c: c.config.temperature)
    gamma, max_steps = per(lambda c: c.config.gamma), per(lambda c: c.config.max_steps, np.int64)
    default = per(lambda c: c.reward_table is None, bool)
    table = np.zeros((R, S, A))
    ending = np.zeros((R, S))  # gamma times the value of ending in s, per run
    q = np.zeros((R, S, A))
    goal = np.full(R, env.goal_state) if any(c.goals is not None for c in conditions) else None
    for c, start in zip(conditions, np.cumsum([0, *sizes[:-1]]), strict=True):
        rows = slice(start, start + c.config.runs)
        if c.reward_table is not None:
            table[rows] = c.reward_table  # (S, A) broadcast, or (runs, S, A)
            if c.terminal is not None:
                ending[rows] = c.config.gamma * np.asarray(c.terminal, float)
        if c.q0 is not None:
            q[rows] = c.q0
        if c.goals is not None:
            goal[rows] = c.goals
    learning = bool(np.any(alpha > 0))
    streams = ConditionStreams([c.rng for c in conditions], cond)
    returns = np.zeros((R, E))
    steps = np.zeros((R, E), dtype=np.int64)
    terminated = np.zeros((R, E), dtype=bool)
    episode = np.zeros(R, dtype=np.int64)
    ep_return = np.zeros(R)
    ep_steps = np.zeros(R, dtype=np.int64)
    runs = np.arange(R)
    q_flat, q_rows, table_flat = q.reshape(-1), q.reshape(R * S, A), table.reshape(-1)
    ending_flat = ending.reshape(-1) if ending.any() else None

    def of_active(active: np.ndarray) -> tuple:
        """What a time step reads of the active runs' settings (they change only when runs end)."""
        goals = None if goal is None else goal[active]
        return (
            active * S,
            active * (S * A),
            temperature[active, None],
            alpha[active],
            gamma[active],
            max_steps[active],
            default[active],
            goals,
        )

    per_run = getattr(env, "per_run", False)

    def start(rows: np.ndarray) -> np.ndarray:
        return env.sample_start(len(rows), streams.at(rows), **({"rows": rows} if per_run else {}))

    s = start(runs)
    a = boltzmann_actions(q[runs, s], temperature[:, None], streams.at(runs))
    active = runs
    row, sa_row, temperature_a, alpha_a, gamma_a, max_steps_a, default_a, goals = of_active(active)
    total, tick = R * E, 0
    while len(active):
        rng = streams.at(active)
        s_act, a_act = s[active], a[active]
        stepped = env.step(s_act, a_act, rng, goals=goals, **({"rows": active} if per_run else {}))
        s2, r_default, done = stepped[:3]
        sa = sa_row + s_act * A + a_act  # q[active, s_act, a_act] is q_flat[sa]
        r = np.where(default_a, r_default, table_flat[sa])
        if ending_flat is not None:
            r = r + np.where(done & ~default_a, ending_flat[row + s2], 0.0)
        a2 = boltzmann_actions(q_rows[row + s2], temperature_a, rng)
        if learning:  # step size 0 (following a policy): Q never changes
            q_sa = q_flat[sa]
            target = r + gamma_a * np.where(done, 0.0, q_flat[sa_row + s2 * A + a2])
            q_flat[sa] = q_sa + alpha_a * (target - q_sa)
        ep_return[active] += r_default
        ep_steps[active] += 1
        end = done | (ep_steps[active] >= max_steps_a)
        if len(stepped) == 4:
            end |= stepped[3]
        s[active], a[active] = s2, a2
        if end.any():
            ended = active[end]
            returns[ended, episode[ended]] = ep_return[ended]
            steps[ended, episode[ended]] = ep_steps[ended]
            terminated[ended, episode[ended]] = done[end]
            episode[ended] += 1
            ep_return[ended] = 0.0
            ep_steps[ended] = 0
            s[ended] = start(ended)
            a[ended] = boltzmann_actions(q[ended, s[ended]], temperature[ended, None], streams.at(ended))
            if (episode[ended] >= E).any():
                active = active[episode[active] < E]
                row, sa_row, temperature_a, alpha_a, gamma_a, max_steps_a, default_a, goals = of_active(
                    active
                )
            if progress is not None and (done_now := int(episode.sum())) * 20 >= (tick + 1) * total:
                tick = done_now * 20 // total
                progress(done_now / total, f"{done_now}/{total} episodes")
    bounds = np.cumsum([0, *sizes])
    if terminations:
        return [
            (returns[i:j], steps[i:j], terminated[i:j]) for i, j in zip(bounds[:-1], bounds[1:], strict=True)
        ]
    return [(returns[i:j], steps[i:j]) for i, j in zip(bounds[:-1], bounds[1:], strict=True)]


def rescale_to_default(reward: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Affine map of a recovered reward onto the default reward's range [-1, 0] (SPEC section 7):
    returns the rescaled table and the (min, max) it mapped from; a constant reward maps to -1."""
    lo, hi = float(reward.min()), float(reward.max())
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        return np.full_like(reward, -1.0), lo, hi
    return -1.0 + (reward - lo) / (hi - lo), lo, hi
