"""Record demonstrations of gymnasium's MountainCar-v0 into a local Minari dataset.

    python3 docs/examples/mountain_car.py --episodes 20 --noise 0.1 --out mountain-car

The expert is the classic energy-pumping controller (push right while moving right, left while
moving left: action 2 if the velocity is >= 0, else 0), which reaches the flag from any start;
with probability `--noise` it takes a uniformly random action. One option (no labels: the CR-IRL
case). Writes OUT/datasets/mountaincar/pump-v0 (through MINARI_DATASETS_PATH); the observation
space's bounds become the state box of `ocrirl demos import`.
A rerun replaces the dataset (and a partial one left by a failed run).
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

import numpy as np

ENV_ID = "MountainCar-v0"
DATASET_ID = "mountaincar/pump-v0"


def pump(observation: np.ndarray) -> int:
    """The energy-pumping action: accelerate in the direction of the velocity."""
    return 2 if observation[1] >= 0 else 0


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--noise", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="mountain-car")
    args = parser.parse_args()
    out = Path(args.out)
    os.environ["MINARI_DATASETS_PATH"] = str((out / "datasets").resolve())
    import gymnasium as gym
    from minari import DataCollector

    # a rerun replaces this script's own dataset: Minari refuses an existing id, and a failed
    # create_dataset leaves a partial folder behind
    shutil.rmtree(out / "datasets" / DATASET_ID, ignore_errors=True)
    env = DataCollector(gym.make(ENV_ID), data_format="hdf5")
    rng = np.random.default_rng(args.seed)
    returns = []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=args.seed * 100_000 + episode)
        done, total = False, 0.0
        while not done:
            a = pump(obs) if rng.random() >= args.noise else int(rng.integers(3))
            obs, r, terminated, truncated, _ = env.step(a)
            done, total = terminated or truncated, total + r
        returns.append(total)
    dataset = env.create_dataset(
        DATASET_ID, eval_env=ENV_ID, algorithm_name=f"energy pumping, noise {args.noise:g}"
    )
    print(
        f"{dataset.total_episodes} episodes, {dataset.total_steps} steps, mean return "
        f"{np.mean(returns):.1f}: {out / 'datasets' / DATASET_ID}"
    )


if __name__ == "__main__":
    main()
