"""Imported continuous demonstrations on a gymnasium environment (`evaluate --env`, Box observations,
Discrete actions): FQI on the demonstrations' transitions and random ones with the environment's
reward, the recovered one and its controls, each greedy policy scored by the environment's return."""

from __future__ import annotations

from typing import Any

import numpy as np

from stages.common.errors import UserError
from stages.domains.base import (
    Arrays,
    Progress,
    contrasts_with_env,
    env_spaces,
)
from stages.learners.rollouts import Demonstrations


def check_box_env(env_id: str, state_dim: int, n_actions: int) -> None:
    """UserError unless `env_id` makes a gymnasium environment with Box (d,) observations and
    Discrete(A) actions matching the demonstrations'."""
    obs, act = env_spaces(env_id)
    import gymnasium as gym  # present: env_spaces made the environment

    if not isinstance(obs, gym.spaces.Box) or obs.shape != (state_dim,):
        raise UserError(f"--env {env_id} observes {obs}, the demonstrations {state_dim}-d states")
    if not isinstance(act, gym.spaces.Discrete) or int(act.start) != 0 or int(act.n) != n_actions:
        raise UserError(f"--env {env_id} acts in {act}, the demonstrations with {n_actions} actions")


def demonstrated_transitions(demos: Demonstrations) -> tuple[np.ndarray, ...]:
    """The demonstrations as FQI samples: states (T, d), action indices (T,), the recorded
    rewards (T,), next states (T, d: the episode's next state, its final state after its last
    step) and absorbing (T,: the last step of an episode that ended in an absorbing state)."""
    T = len(demos.action)
    last = demos.offsets[1:] - 1
    nxt = np.empty_like(demos.state, dtype=float)
    nxt[:-1] = demos.state[1:]
    nxt[last] = demos.final_state
    absorbing = np.zeros(T, dtype=bool)
    absorbing[last] = demos.absorbed.astype(bool)
    return (
        demos.state.astype(float),
        demos.action.astype(np.int64),
        demos.reward.astype(float),
        nxt,
        absorbing,
    )


def env_fqi_evaluation(
    env_id: str,
    demos: Demonstrations,
    models: dict[str, Any],
    *,
    gamma: float,
    runs: int,
    iterations: int,
    samples: int,
    rollouts: int,
    max_steps: int,
    n_jobs: int,
    seed: int,
    progress: Progress,
    fqi: str = "regrow",
) -> tuple[Arrays, dict]:
    """FQI (its trees grown as `fqi` names: `stages.learners.fqi.LEARNERS`) on the demonstrations'
    transitions and `samples` transitions of a uniformly random policy in the gymnasium
    environment (drawn per run), with the environment's own rewards
    ("env reward") and with each reward model (label -> R(s, a), an absorbing next state worth
    its terminal value); after every iteration the greedy policy's mean return under the
    environment's reward over `rollouts` episodes (the same reset seeds for every reward).
    Returns (m, runs, iterations), mean and std over runs (m, iterations)."""
    import gymnasium as gym

    from stages.domains.envs import greedy_returns, random_transitions
    from stages.learners.fqi import LEARNERS, FQIConfig, fitted_q_iteration

    def make_env():
        return gym.make(env_id)

    labels = ["env reward", *models]
    out = np.zeros((len(labels), runs, iterations))
    config = FQIConfig(iterations=iterations, gamma=gamma, n_jobs=n_jobs, **LEARNERS[fqi])
    demo = demonstrated_transitions(demos)
    for r, stream in enumerate(np.random.SeedSequence(seed).spawn(runs)):
        sample_seed, fqi_seed, eval_seed = stream.spawn(3)
        rnd = random_transitions(make_env, samples, np.random.default_rng(sample_seed))
        s, a, r_env, s2, done = (np.concatenate([x, y]) for x, y in zip(demo, rnd, strict=True))
        base = int(np.random.default_rng(eval_seed).integers(2**31 - rollouts))
        for m, label in enumerate(labels):
            if label == "env reward":
                reward = r_env
            else:
                reward = models[label].transition_reward(s, a.astype(float), s2, done, gamma=gamma)

            def record(k, q, m=m, r=r, base=base):
                out[m, r, k - 1] = greedy_returns(make_env, q, rollouts, base, max_steps).mean()

            fitted_q_iteration(
                s,
                a,
                reward,
                s2,
                done,
                n_actions=int(a.max()) + 1 if len(a) else 1,
                config=config,
                rng=np.random.default_rng(fqi_seed),
                callback=record,
            )
        progress((r + 1) / runs, f"{r + 1}/{runs} runs")
    info = {
        "labels": labels,
        "env": env_id,
        "final_return": {lab: float(out[i, :, -1].mean()) for i, lab in enumerate(labels)},
        "mean_return_over_iterations": {lab: float(out[i].mean()) for i, lab in enumerate(labels)},
        "contrasts": contrasts_with_env(out, labels),
    }
    return {"returns": out, "mean": out.mean(axis=1), "std": out.std(axis=1)}, info
