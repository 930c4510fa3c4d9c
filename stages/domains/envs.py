"""Gymnasium environments with the recovered reward, and SARSA on them (the `gym` extra).

`RecoveredReward` wraps an environment so that each step's reward is R(s, a) of the recovered
model at the state the action was taken in, plus, for a kernel model at a step into an absorbing
state, gamma times the model's terminal value (what `evaluate --env`'s FQI trains on; the
environment's own reward goes to `info["env_reward"]`); `RecoveredRewardVector` does the same for
a gymnasium vector environment, every sub-environment in one call of the model. `sarsa_on_env`
trains tabular SARSA with a Boltzmann policy — the learner of four rooms
(`stages.learners.sarsa`), here stepping a gymnasium environment with discrete observations —
and scores every episode by the environment's own undiscounted return; it steps the
environment one at a time (its `step` is Python).

Gymnasium's toy-text environments (FrozenLake, CliffWalking, Taxi without the fickle passenger)
step by sampling their transition table `P[s][a]` = [(probability, next state, reward,
terminated), ...] and reset by sampling `initial_state_distrib`. `toy_text_table` reads both into
a `ToyTextTable`, a model on which four rooms' vectorised SARSA (`stages.learners.sarsa.sarsa_conditions`)
runs every run of every reward condition in one numpy step; `sarsa_rewards_on_env` takes that
path where it can and steps the environment otherwise.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import gymnasium as gym
import numpy as np
from scipy.special import softmax

from stages.learners.sarsa import Condition, SarsaConfig, sarsa_conditions

RewardFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


def discrete_sizes(obs: gym.Space, act: gym.Space) -> tuple[int, int]:
    """(S, A) of an environment's observation and action spaces, Discrete and starting at 0;
    ValueError otherwise."""
    for space, what in ((obs, "observation"), (act, "action")):
        if not isinstance(space, gym.spaces.Discrete) or int(space.start) != 0:
            raise ValueError(f"the environment's {what} space is {space}: tabular SARSA needs Discrete(n)")
    return int(obs.n), int(act.n)


def check_table_fits(reward: RewardFunction, obs: gym.Space, act: gym.Space) -> None:
    """ValueError unless a tabular model (one with a `table` (S, A)) matches Discrete(S)
    observations and Discrete(A) actions; nothing to check for other models."""
    table = getattr(reward, "table", None)
    if table is not None:
        S, A = discrete_sizes(obs, act)
        if table.shape != (S, A):
            raise ValueError(
                f"the reward table is {table.shape} but the environment has {S} states and {A} actions"
            )


def discount_of(reward: RewardFunction, gamma: float | None) -> float | None:
    """The discount of a model's terminal value: `gamma` if given, else the model's own (set by
    `schemas.load_reward_models`: the demonstrations' discount). ValueError when a model with a
    terminal value (`transition_reward`) has neither; None for a model without one (a tabular
    model without demonstrated endings values every ending at 0 whatever the discount)."""
    if not hasattr(reward, "transition_reward") or getattr(reward, "ends", True) is None:
        return gamma
    gamma = getattr(reward, "gamma", None) if gamma is None else gamma
    if gamma is None:
        raise ValueError(
            "the reward model values the episode's end (terminal_value) with the demonstrations' "
            "discount: pass gamma=, or load it with schemas.load_reward_model, which records it"
        )
    return float(gamma)


def step_rewards(
    reward: RewardFunction,
    states: np.ndarray,
    actions: np.ndarray,
    next_states: np.ndarray,
    terminated: np.ndarray,
    gamma: float | None,
) -> np.ndarray:
    """(m,) the recovered reward of m steps (s, a, s'), what FQI trains on: `reward(states,
    actions)`, and for a kernel model also gamma times its terminal value where s' is absorbing
    (`terminated`, (m,) bool; a truncation is no end of the task: `RewardModel.transition_reward`)."""
    if hasattr(reward, "transition_reward"):
        return reward.transition_reward(states, actions, next_states, terminated, gamma=gamma)
    return np.asarray(reward(states, actions), float)


class RecoveredReward(gym.Wrapper):
    """`env` with its reward replaced by the recovered one (the environment's own goes to
    `info["env_reward"]`): R(s, a) at the state each action was taken in, `reward(states (1, ...),
    actions (1,))`, and at a step that terminates the episode, for a kernel model (continuous
    states, `stages.method.extend.RewardModel`), plus gamma times its terminal value of the
    state reached — exactly what `evaluate --env`'s FQI trains on (`step_rewards`). gamma: the
    demonstrations' discount, recorded by `schemas.load_reward_model` (or given here).

    A tabular model (with a `table` (S, A)) must match the environment's Discrete(S)
    observations and Discrete(A) actions (ValueError otherwise); the model itself refuses states
    or actions outside its domain (ValueError). Episode statistics: gymnasium's
    RecordEpisodeStatistics (or stable-baselines3's Monitor) applied to `env` before this wrapper
    records the task's own return; applied to this wrapper, the recovered reward's. One step
    costs one call of the model (a few k-d tree queries for a kernel model, ~0.3 ms):
    `RecoveredRewardVector` scores all sub-environments of a vector environment in one."""

    def __init__(self, env: gym.Env, reward: RewardFunction, *, gamma: float | None = None) -> None:
        super().__init__(env)
        check_table_fits(reward, env.observation_space, env.action_space)
        self.reward_function = reward
        self.gamma = discount_of(reward, gamma)
        self._state: Any = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._state = obs
        return obs, info

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        r = step_rewards(
            self.reward_function,
            np.asarray([self._state]),
            np.asarray([action]),
            np.asarray([obs]),
            np.asarray([terminated]),
            self.gamma,
        )
        info = dict(info) | {"env_reward": env_reward}
        self._state = obs
        return obs, float(r[0]), terminated, truncated, info


class RecoveredRewardVector(gym.vector.VectorWrapper):
    """A gymnasium vector environment with the recovered reward, every sub-environment's step
    scored in one query of the model: the same rewards, step for step, as `RecoveredReward`
    on each sub-environment (`step_rewards`; the environment's own rewards in
    `infos["env_reward"]`). Its autoreset mode is respected: NEXT_STEP (gymnasium's default),
    where the step after an episode's end only resets that sub-environment, ignores its action
    and gives reward 0 (as the environment does); SAME_STEP, where the state reached at an
    episode's end is `infos["final_obs"]`; DISABLED, where `reset(options={"reset_mask": m})`
    restarts the ended ones. Episode statistics: gymnasium's
    `gymnasium.wrappers.vector.RecordEpisodeStatistics` applied to `env` before this wrapper
    records the task's own returns; applied to this wrapper, the recovered reward's."""

    def __init__(
        self, env: gym.vector.VectorEnv, reward: RewardFunction, *, gamma: float | None = None
    ) -> None:
        super().__init__(env)
        check_table_fits(reward, env.single_observation_space, env.single_action_space)
        self.reward_function = reward
        self.gamma = discount_of(reward, gamma)
        self.autoreset_mode = env.metadata.get("autoreset_mode", gym.vector.AutoresetMode.NEXT_STEP)
        self._state: np.ndarray | None = None
        self._ended = np.zeros(env.num_envs, dtype=bool)  # NEXT_STEP: their next step is a reset

    def reset(self, *, seed=None, options=None):
        mask = None if options is None else options.get("reset_mask")  # the env pops it
        obs, info = self.env.reset(seed=seed, options=options)
        self._state = np.array(obs)
        if mask is None:
            self._ended[:] = False
        else:
            self._ended[np.asarray(mask, dtype=bool)] = False
        return obs, info

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        obs, env_reward, terminated, truncated, infos = self.env.step(actions)
        reached = np.array(obs)
        if self.autoreset_mode == gym.vector.AutoresetMode.SAME_STEP and "final_obs" in infos:
            for i in np.flatnonzero(infos["_final_obs"]):
                reached[i] = infos["final_obs"][i]
        stepped = ~self._ended  # NEXT_STEP: the others were only reset
        reward = np.zeros(self.num_envs)
        if stepped.any():
            reward[stepped] = step_rewards(
                self.reward_function,
                self._state[stepped],
                np.asarray(actions)[stepped],
                reached[stepped],
                np.asarray(terminated)[stepped],
                self.gamma,
            )
        if self.autoreset_mode == gym.vector.AutoresetMode.NEXT_STEP:
            self._ended = np.asarray(terminated) | np.asarray(truncated)
        self._state = np.array(obs)
        return obs, reward, terminated, truncated, dict(infos) | {"env_reward": env_reward}


def sarsa_on_env(
    make_env: Callable[[], gym.Env], config: SarsaConfig, seed: np.random.SeedSequence
) -> np.ndarray:
    """(runs, episodes) the environment's own undiscounted return of each SARSA episode.

    The agent learns from the reward each step returns — the environment's, or the recovered
    one when `make_env` gives a `RecoveredReward` (the episode is then scored by
    `info["env_reward"]`); Q starts at zero; an episode ends when the environment terminates or
    truncates it, or after `config.max_steps` steps. Run r draws actions from its own stream of
    `seed` and seeds the environment's first reset from it: the same seed gives the same returns.
    """
    returns = np.zeros((config.runs, config.episodes))
    for r, stream in enumerate(seed.spawn(config.runs)):
        rng = np.random.default_rng(stream)
        env = make_env()
        S, A = discrete_sizes(env.observation_space, env.action_space)
        q = np.zeros((S, A))

        def act(s: int, q=q, rng=rng, A=A) -> int:
            return int(rng.choice(A, p=softmax(q[s] / config.temperature)))

        s, _ = env.reset(seed=int(rng.integers(2**31)))
        for e in range(config.episodes):
            if e:
                s, _ = env.reset()
            a, total = act(s), 0.0
            for _ in range(config.max_steps):
                s2, r_learn, terminated, truncated, info = env.step(a)
                total += float(info.get("env_reward", r_learn))
                a2 = act(s2)
                target = r_learn + (0.0 if terminated else config.gamma * q[s2, a2])
                q[s, a] += config.alpha * (target - q[s, a])
                s, a = s2, a2
                if terminated or truncated:
                    break
            returns[r, e] = total
        env.close()
    return returns


class SteppedEnvs:
    """One gymnasium environment per SARSA run, stepped one after the other: the per-run task
    `sarsa_conditions` runs every condition's runs on together (an environment with no
    transition table that `toy_text_table` trusts). Run i is envs[i]; its first reset is seeded
    with seeds[i], later ones continue the environment's own generator. Each restart and step
    draws one uniform per run from `rng` and leaves it unused, so the conditions' streams advance
    as on the table path (`ToyTextTable.step`, `sample_start`): on a deterministic environment
    with one start state both paths give the same numbers. step returns the environment's
    truncations as a fourth array (the episode ends there)."""

    per_run = True

    def __init__(self, make_env: Callable[[], gym.Env], seeds: list[int]) -> None:
        self.envs = [make_env() for _ in seeds]
        self.seeds = [int(x) for x in seeds]
        self.started = np.zeros(len(seeds), dtype=bool)
        self.n_states, self.n_actions = discrete_sizes(
            self.envs[0].observation_space, self.envs[0].action_space
        )

    def sample_start(self, size: int, rng, rows: np.ndarray) -> np.ndarray:
        """(len(rows),) the first observations of the runs `rows`, restarted."""
        rng.random(size)
        out = np.empty(len(rows), dtype=np.int64)
        for k, i in enumerate(rows):
            out[k] = self.envs[i].reset(seed=None if self.started[i] else self.seeds[i])[0]
            self.started[i] = True
        return out

    def step(
        self,
        s: np.ndarray,
        a: np.ndarray,
        rng,
        goals: np.ndarray | None = None,
        rows: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The runs `rows` take actions a (B,): next observations, the environment's rewards,
        terminations and truncations (B,) each."""
        if goals is not None:
            raise ValueError("a gymnasium environment has no goal to move")
        rng.random(len(a))
        out = [self.envs[i].step(int(x)) for i, x in zip(rows, a, strict=True)]
        s2, r, terminated, truncated = (np.array(c) for c in list(zip(*out, strict=True))[:4])
        return s2.astype(np.int64), r.astype(float), terminated.astype(bool), truncated.astype(bool)

    def close(self) -> None:
        for env in self.envs:
            env.close()


def run_seeds(seed: np.random.SeedSequence, runs: int) -> list[int]:
    """The first-reset seeds of a condition's `runs` environments, from its seed sequence."""
    return [int(np.random.default_rng(child).integers(2**31)) for child in seed.spawn(runs)]


def random_transitions(
    make_env: Callable[[], gym.Env], samples: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`samples` transitions of a uniformly random policy: states (n, d), action indices (n,),
    the environment's rewards (n,), next states (n, d) and terminations (n,); an episode is
    reset when it terminates or is truncated, the first reset seeded from `rng`."""
    env = make_env()
    n_actions = int(env.action_space.n)
    s, _ = env.reset(seed=int(rng.integers(2**31)))
    out = [], [], [], [], []
    for _ in range(samples):
        a = int(rng.integers(n_actions))
        s2, r, terminated, truncated, _ = env.step(a)
        for col, x in zip(out, (s, a, r, s2, terminated), strict=True):
            col.append(x)
        s = env.reset()[0] if terminated or truncated else s2
    env.close()
    states, actions, rewards, nxt, done = (np.asarray(c) for c in out)
    return states.astype(float), actions.astype(np.int64), rewards.astype(float), nxt.astype(float), done


def batched_returns(
    envs: list[gym.Env],
    states: np.ndarray,
    act: Callable[[np.ndarray, np.ndarray], np.ndarray],
    max_steps: int,
) -> np.ndarray:
    """(n,) the undiscounted returns of n episodes of `envs` (`batched_episodes`)."""
    return batched_episodes(envs, states, act, max_steps)[0]


def batched_episodes(
    envs: list[gym.Env],
    states: np.ndarray,
    act: Callable[[np.ndarray, np.ndarray], np.ndarray],
    max_steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(n,) the undiscounted returns of n episodes of `envs` (already reset, at `states` (n, ...))
    stepped together, and (n,) bool: the episode ended by the environment's termination (not a
    truncation, not the step cap): `act(states of the live episodes, their indices)` gives one
    action each per step; an episode stops at its end or after max_steps. The environments are
    closed."""
    alive = np.ones(len(envs), dtype=bool)
    returns = np.zeros(len(envs))
    ended_by_termination = np.zeros(len(envs), dtype=bool)
    for _ in range(max_steps):
        idx = np.flatnonzero(alive)
        if len(idx) == 0:
            break
        actions = act(states[idx], idx)
        for i, a in zip(idx, actions, strict=True):
            s2, r, terminated, truncated, _ = envs[i].step(int(a))
            returns[i] += float(r)
            states[i] = s2
            alive[i] = not (terminated or truncated)
            ended_by_termination[i] = terminated
    for env in envs:
        env.close()
    return returns, ended_by_termination


def policy_episodes(
    make_env: Callable[[], gym.Env],
    act: Callable[[np.ndarray, np.ndarray], np.ndarray],
    seeds: list[int],
    max_steps: int,
    *,
    dtype: type = float,
) -> tuple[np.ndarray, np.ndarray]:
    """(n,) undiscounted returns and (n,) terminations (`batched_episodes`) of n episodes of a
    policy, episode i reset with seeds[i]; `act(states (m, ...), episode indices (m,))` -> (m,)
    actions, states as `dtype` (int for discrete observations)."""
    envs = [make_env() for _ in seeds]
    states = np.array([env.reset(seed=int(s))[0] for env, s in zip(envs, seeds, strict=True)], dtype)
    return batched_episodes(envs, states, act, max_steps)


def greedy_returns(
    make_env: Callable[[], gym.Env], q, episodes: int, seed: int, max_steps: int
) -> np.ndarray:
    """(episodes,) the environment's undiscounted return of the greedy policy of `q`
    (`greedy_episodes`)."""
    return greedy_episodes(make_env, q, episodes, seed, max_steps)[0]


def greedy_episodes(
    make_env: Callable[[], gym.Env], q, episodes: int, seed: int, max_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """(episodes,) the environment's undiscounted return of the greedy policy of `q` (a
    `stages.learners.fqi.QFunction`) and (episodes,) its terminations, the episodes stepped
    together (one batched Q prediction per step), episode i's first reset seeded with seed + i,
    each stopped at its end or after max_steps."""
    seeds = [seed + i for i in range(episodes)]
    return policy_episodes(make_env, lambda x, idx: q.greedy(x), seeds, max_steps)


@dataclass(frozen=True)
class ToyTextTable:
    """A toy-text environment's dynamics as arrays, outcome by outcome: from (s, a) the k-th
    outcome of positive probability has probability[s, a, k] and leads to next_state[s, a, k]
    with the environment's reward reward[s, a, k] and termination terminated[s, a, k] (all
    (S, A, K), in the order of P[s][a]; a row with fewer outcomes is padded with its last outcome
    at probability 0). Episodes start in start_states (n,) with probabilities start_probability
    (n,) (the positive entries of `initial_state_distrib`); `max_episode_steps` is the
    TimeLimit's cap (None without one).

    A draw u ~ U[0, 1) picks the first outcome whose cumulative probability (np.cumsum, as
    gymnasium sums) exceeds u: gymnasium's `categorical_sample`, so with the same uniforms `step`
    and `sample_start` land where the environment's `step` and `reset` land (but when a row's sum
    rounds below 1 and u falls above it: gymnasium then takes the first outcome, this the last)."""

    next_state: np.ndarray
    probability: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    start_states: np.ndarray
    start_probability: np.ndarray
    max_episode_steps: int | None = None

    @property
    def n_states(self) -> int:
        return int(self.next_state.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.next_state.shape[1])

    @cached_property
    def cumulative(self) -> np.ndarray:
        """(S, A, K) cumulative probabilities, +inf on the padding (never drawn)."""
        return np.where(self.probability > 0, np.cumsum(self.probability, axis=2), np.inf)

    def step(
        self, s: np.ndarray, a: np.ndarray, rng, goals: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """states (B,), actions (B,) -> next states (B,), the environment's rewards (B,) and
        terminations (B,), one uniform of `rng` per row. There are no goals to move (ValueError)."""
        if goals is not None:
            raise ValueError("a toy-text table has no goal to move")
        u = rng.random(s.shape)
        k = np.count_nonzero(self.cumulative[s, a] <= u[:, None], axis=1)
        k = np.minimum(k, self.next_state.shape[2] - 1)
        return self.next_state[s, a, k], self.reward[s, a, k], self.terminated[s, a, k]

    @cached_property
    def start_cumulative(self) -> np.ndarray:
        return np.cumsum(self.start_probability)

    def sample_start(self, size: int, rng) -> np.ndarray:
        """(size,) start states, one uniform of `rng` each (the environment's reset)."""
        k = np.searchsorted(self.start_cumulative, rng.random(size), side="right")
        return self.start_states[np.minimum(k, len(self.start_states) - 1)]

    def transitions(self) -> np.ndarray:
        """P[s, a, s'] (S, A, S), summed over the outcomes that lead to s'."""
        S, A, _ = self.next_state.shape
        P = np.zeros((S, A, S))
        s, a = np.meshgrid(np.arange(S), np.arange(A), indexing="ij")
        np.add.at(P, (s[..., None], a[..., None], self.next_state), self.probability)
        return P

    def expected_reward(self) -> np.ndarray:
        """(S, A) the environment's expected reward of each (s, a)."""
        return (self.probability * self.reward).sum(axis=2)


def _toy_text_classes() -> tuple[type, ...]:
    from gymnasium.envs.toy_text import CliffWalkingEnv, FrozenLakeEnv, TaxiEnv

    return CliffWalkingEnv, FrozenLakeEnv, TaxiEnv


# Wrappers `gym.make` adds that leave a toy-text environment's dynamics and rewards as they are.
_NEUTRAL_WRAPPERS = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker")


def toy_text_table(env: gym.Env) -> ToyTextTable | None:
    """The `ToyTextTable` of `env` (as `gym.make` returns it) when its dynamics are its table's:
    an instance of gymnasium's FrozenLake, CliffWalking or Taxi (without the fickle passenger,
    whose change of destination is not in P) using their own `step` and `reset`, under no wrapper
    but TimeLimit (its cap kept), OrderEnforcing and PassiveEnvChecker; None otherwise. A table
    with a negative probability, a row not summing to 1 (to 1e-9) or a next state that is not a
    state is refused (ValueError)."""
    base, max_steps = env, None
    while isinstance(base, gym.Wrapper):
        if type(base).__name__ not in _NEUTRAL_WRAPPERS:
            return None
        if type(base).__name__ == "TimeLimit":
            max_steps = int(base._max_episode_steps)
        base = base.env
    cls = next((c for c in _toy_text_classes() if type(base) is c), None)
    if cls is None or getattr(base, "fickle_passenger", False):
        return None
    S, A = discrete_sizes(base.observation_space, base.action_space)
    rows = [base.P[s][a] for s in range(S) for a in range(A)]
    K = max(len(r) for r in rows)
    prob, nxt, rew = np.zeros((S * A, K)), np.zeros((S * A, K), np.int64), np.zeros((S * A, K))
    term = np.zeros((S * A, K), bool)
    for i, row in enumerate(rows):  # the table is Python lists: read once, S x A rows
        for k, (p, s2, r, t) in enumerate(row):
            prob[i, k], nxt[i, k], rew[i, k], term[i, k] = p, s2, r, t
    if prob.min() < 0 or np.abs(prob.sum(axis=1) - 1.0).max() > 1e-9 or nxt.min() < 0 or nxt.max() >= S:
        raise ValueError(f"{type(base).__name__}.P is not a transition table of {S} states")
    keep = prob > 0
    n_kept = keep.sum(axis=1)
    K = int(n_kept.max())
    order = np.argsort(~keep, axis=1, kind="stable")  # the outcomes of positive probability first
    pick = np.take_along_axis(order, np.minimum(np.arange(K), n_kept[:, None] - 1), axis=1)
    kept = np.arange(K) < n_kept[:, None]  # beyond a row's last outcome: the last, at probability 0

    def outcomes(x: np.ndarray) -> np.ndarray:
        return np.take_along_axis(x, pick, axis=1).reshape(S, A, K)

    isd = np.asarray(base.initial_state_distrib, float)
    starts = np.flatnonzero(isd > 0)
    return ToyTextTable(
        next_state=outcomes(nxt),
        probability=np.where(kept, np.take_along_axis(prob, pick, axis=1), 0.0).reshape(S, A, K),
        reward=outcomes(rew),
        terminated=outcomes(term),
        start_states=starts,
        start_probability=isd[starts],
        max_episode_steps=max_steps,
    )


def sarsa_rewards_on_env(
    env_id: str,
    rewards: list[np.ndarray | None],
    config: SarsaConfig,
    seeds: list[np.random.SeedSequence],
    *,
    progress: Callable[..., None] | None = None,
    use_table: bool = True,
) -> tuple[list[np.ndarray], str]:
    """(runs, episodes) returns per reward and the path taken (`sarsa_episodes_with_rewards`)."""
    returns, _, taken = sarsa_episodes_with_rewards(
        env_id, rewards, config, seeds, progress=progress, use_table=use_table
    )
    return returns, taken


def sarsa_episodes_with_rewards(
    env_id: str,
    rewards: list[np.ndarray | None],
    config: SarsaConfig,
    seeds: list[np.random.SeedSequence],
    *,
    progress: Callable[..., None] | None = None,
    use_table: bool = True,
    terminal: list[np.ndarray | None] | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray], str]:
    """SARSA on the gymnasium environment `env_id` trained with each reward — None for the
    environment's own, or an (S, A) table — condition i from seeds[i]; every episode scored by the
    environment's own undiscounted return. Returns (runs, episodes) returns per reward, (runs,
    episodes) bool per reward (the episode ended by termination) and the path taken:

    - "transition table" (toy-text environments, `toy_text_table`, unless `use_table` is False):
      `sarsa_conditions` on the table, all runs of all rewards in one numpy step, condition i
      drawing from default_rng(seeds[i]); an episode ends on termination or after the smaller of
      `config.max_steps` and the TimeLimit's steps (SARSA bootstraps through the cut, as on the
      environment);
    - "stepped" (any other): `sarsa_conditions` on `SteppedEnvs`, one environment per run of
      every reward, the time step's decisions and updates in one numpy step for all of them;
      an episode ends on termination, truncation or after `config.max_steps` steps.

    The two paths draw the agent's actions alike; the environment samples its transitions and
    starts from its own generator, so on a stochastic environment they give other numbers for the
    same seed, from the same distribution (given the same uniforms, the table lands where
    gymnasium's `step` and `reset` land), and on a deterministic one with one start the same.
    `progress(fraction, what)` as the episodes complete. `terminal`: per reward, None or (S,)
    the value of ending in each state, added (times gamma) at a terminating step of that table's
    condition (`stages.learners.sarsa.Condition`; the environment's own reward keeps its own)."""
    terminals = [None] * len(rewards) if terminal is None else terminal

    def conditions_with(config: SarsaConfig) -> list[Condition]:
        return [
            Condition(r, config, np.random.default_rng(s), terminal=None if r is None else t)
            for r, s, t in zip(rewards, seeds, terminals, strict=True)
        ]

    table = None
    if use_table:
        env = gym.make(env_id)
        table = toy_text_table(env)
        env.close()
    if table is not None:
        cap = min(config.max_steps, table.max_episode_steps or config.max_steps)
        capped = dataclasses.replace(config, max_steps=cap)
        runs = sarsa_conditions(table, conditions_with(capped), progress=progress, terminations=True)
        return [ret for ret, _, _ in runs], [ends for _, _, ends in runs], "transition table"
    envs = SteppedEnvs(lambda: gym.make(env_id), [x for seed in seeds for x in run_seeds(seed, config.runs)])
    try:
        runs = sarsa_conditions(envs, conditions_with(config), progress=progress, terminations=True)
    finally:
        envs.close()
    return [ret for ret, _, _ in runs], [ends for _, _, ends in runs], "stepped"
