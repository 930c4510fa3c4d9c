"""Record expert demonstrations of gymnasium's Taxi-v4 into a local Minari dataset.

    python3 docs/examples/taxi.py --episodes 200 --noise 0.1 --out taxi

The expert is optimal, from value iteration on Taxi's own transition table (deterministic), and
takes a uniformly random action with probability `--noise` (a compatible reward needs several
demonstrated actions at some states: with a deterministic expert and options that never overlap,
every reward feature of phase 2 vanishes). It acts with two options, labelled in the step infos
that Minari's DataCollector records (`record_infos=True`): option 0 drives to the passenger and
picks them up, option 1 drives to the destination and drops them off; `option_terminated` marks
the step where an option was (re)chosen. Writes OUT/datasets/taxi/expert-v0 (the dataset,
through MINARI_DATASETS_PATH) and OUT/features.npy: per state one-hot taxi row, column,
passenger location and destination and a constant (20 features), the expert's policy class for
`ocrirl demos import --state-features`.
A rerun replaces the dataset (and a partial one left by a failed run).
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

import numpy as np

ENV_ID = "Taxi-v4"
DATASET_ID = "taxi/expert-v0"


def transition_tables(env) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """next state (S, A), reward (S, A) and termination (S, A) of a deterministic toy-text env."""
    P = env.unwrapped.P
    S, A = env.observation_space.n, env.action_space.n
    nxt, rew, done = np.zeros((S, A), int), np.zeros((S, A)), np.zeros((S, A), bool)
    for s in range(S):
        for a in range(A):
            ((_, s2, r, d),) = P[s][a]
            nxt[s, a], rew[s, a], done[s, a] = s2, r, d
    return nxt, rew, done


def optimal_policy(nxt: np.ndarray, rew: np.ndarray, done: np.ndarray, gamma: float = 0.99) -> np.ndarray:
    """(S,) greedy actions of Q* by value iteration to convergence."""
    v = np.zeros(len(nxt))
    while True:
        q = rew + gamma * np.where(done, 0.0, v[nxt])
        if np.max(np.abs(q.max(axis=1) - v)) < 1e-10:
            return q.argmax(axis=1)
        v = q.max(axis=1)


def option_of(env, state: int) -> int:
    """1 when the passenger is in the taxi (drive to the destination), else 0."""
    return int(env.unwrapped.decode(state)[2] == 4)


def state_features(env) -> np.ndarray:
    """(S, 20): a constant and one-hot row (5), column (5), passenger location (5), destination (4)."""
    rows = []
    for s in range(env.observation_space.n):
        row, col, passenger, destination = env.unwrapped.decode(s)
        rows.append(
            np.concatenate(
                [[1.0], np.eye(5)[row], np.eye(5)[col], np.eye(5)[passenger], np.eye(4)[destination]]
            )
        )
    return np.array(rows)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--noise", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="taxi")
    args = parser.parse_args()
    out = Path(args.out)
    os.environ["MINARI_DATASETS_PATH"] = str((out / "datasets").resolve())
    import gymnasium as gym
    from minari import DataCollector

    # a rerun replaces this script's own dataset: Minari refuses an existing id, and a failed
    # create_dataset leaves a partial folder behind
    shutil.rmtree(out / "datasets" / DATASET_ID, ignore_errors=True)
    base = gym.make(ENV_ID)
    policy = optimal_policy(*transition_tables(base))

    class Options(gym.Wrapper):
        """Adds the expert's option and option_terminated to the infos of reset and step."""

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            self.option = option_of(base, obs)
            return obs, info | {"option": self.option, "option_terminated": True}

        def step(self, action):
            obs, r, terminated, truncated, info = self.env.step(action)
            option = option_of(base, obs)
            info = info | {"option": option, "option_terminated": option != self.option}
            self.option = option
            return obs, r, terminated, truncated, info

    env = DataCollector(Options(base), record_infos=True, data_format="hdf5")
    rng = np.random.default_rng(args.seed)
    returns = []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=args.seed * 100_000 + episode)
        done, total = False, 0.0
        while not done:
            a = int(policy[obs]) if rng.random() >= args.noise else int(rng.integers(base.action_space.n))
            obs, r, terminated, truncated, _ = env.step(a)
            done, total = terminated or truncated, total + r
        returns.append(total)
    dataset = env.create_dataset(
        DATASET_ID, eval_env=ENV_ID, algorithm_name=f"value iteration, noise {args.noise:g}"
    )
    np.save(out / "features.npy", state_features(base))
    print(
        f"{dataset.total_episodes} episodes, {dataset.total_steps} steps, mean return "
        f"{np.mean(returns):.2f}: {out / 'datasets' / DATASET_ID}, {out / 'features.npy'}"
    )


if __name__ == "__main__":
    main()
