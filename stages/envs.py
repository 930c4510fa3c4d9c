"""Gymnasium environments with the recovered reward, and SARSA on them (the `gym` extra).

`RecoveredReward` wraps an environment so that each step's reward is R(s, a) of the recovered
model at the state the action was taken in (the environment's own reward goes to
`info["env_reward"]`). `sarsa_on_env` trains tabular SARSA with a Boltzmann policy — the
learner of four rooms (`stages.sarsa`), here stepping a gymnasium environment with discrete
observations — and scores every episode by the environment's own undiscounted return.
Environments are stepped one at a time: their `step` is Python, there is nothing to vectorise.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from scipy.special import softmax

from stages.sarsa import SarsaConfig

RewardFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


def discrete_sizes(obs: gym.Space, act: gym.Space) -> tuple[int, int]:
    """(S, A) of an environment's observation and action spaces, Discrete and starting at 0;
    ValueError otherwise."""
    for space, what in ((obs, "observation"), (act, "action")):
        if not isinstance(space, gym.spaces.Discrete) or int(space.start) != 0:
            raise ValueError(f"the environment's {what} space is {space}: tabular SARSA needs Discrete(n)")
    return int(obs.n), int(act.n)


class RecoveredReward(gym.Wrapper):
    """`env` with its reward replaced by `reward(states (1, ...), actions (1,))` at the state
    each action was taken in. A tabular model (with a `table` (S, A)) must match the
    environment's Discrete(S) observations and Discrete(A) actions (ValueError otherwise); the
    model itself refuses states or actions outside its domain (ValueError)."""

    def __init__(self, env: gym.Env, reward: RewardFunction) -> None:
        super().__init__(env)
        table = getattr(reward, "table", None)
        if table is not None:
            S, A = discrete_sizes(env.observation_space, env.action_space)
            if table.shape != (S, A):
                raise ValueError(
                    f"the reward table is {table.shape} but the environment has {S} states and {A} actions"
                )
        self.reward_function = reward
        self._state: Any = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._state = obs
        return obs, info

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        r = self.reward_function(np.asarray([self._state]), np.asarray([action]))
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        info = dict(info) | {"env_reward": env_reward}
        self._state = obs
        return obs, float(r[0]), terminated, truncated, info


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


def greedy_returns(
    make_env: Callable[[], gym.Env], q, episodes: int, seed: int, max_steps: int
) -> np.ndarray:
    """(episodes,) the environment's undiscounted return of the greedy policy of `q` (a
    `stages.fqi.QFunction`), the episodes stepped together (one batched Q prediction per step),
    episode i's first reset seeded with seed + i, each stopped at its end or after max_steps."""
    envs = [make_env() for _ in range(episodes)]
    states = np.array([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)], float)
    alive = np.ones(episodes, dtype=bool)
    returns = np.zeros(episodes)
    for _ in range(max_steps):
        idx = np.flatnonzero(alive)
        if len(idx) == 0:
            break
        actions = q.greedy(states[idx])
        for i, a in zip(idx, actions, strict=True):
            s2, r, terminated, truncated, _ = envs[i].step(int(a))
            returns[i] += float(r)
            states[i] = s2
            alive[i] = not (terminated or truncated)
    for env in envs:
        env.close()
    return returns
