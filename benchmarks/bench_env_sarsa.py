"""`ocrirl evaluate --env` on a toy-text environment: SARSA on its transition table against
stepping the environment (run by hand).

    python3 benchmarks/bench_env_sarsa.py [--env Taxi-v4] [--runs 5] [--episodes 200]
        [--path both|table|stepped] [--seed 0]

Four rewards, as a tabular evaluation trains them: the environment's own, and three (S, A)
tables rescaled onto [-1, 0] (`rescale_to_default`) — the environment's expected reward, its
negative and a standard normal table — each condition from its own seed stream
(`stages.domains.envs.sarsa_rewards_on_env`). Prints the seconds of each path (wall, and the process's
CPU time: the machine is shared) and, per reward, the mean return over all runs and episodes with
its standard error over the runs (the two paths draw differently: their means should agree within
a few standard errors, not to the digit).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from stages.domains.envs import sarsa_rewards_on_env, toy_text_table  # noqa: E402
from stages.learners.sarsa import SarsaConfig, rescale_to_default  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env", default="Taxi-v4")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--path", choices=("both", "table", "stepped"), default="both")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    table = toy_text_table(gym.make(args.env))
    if table is None:
        raise SystemExit(f"{args.env} has no transition table")
    expected = table.expected_reward()
    noise = np.random.default_rng(args.seed).normal(size=expected.shape)
    labels = ["env reward", "expected reward", "-expected reward", "normal"]
    rewards = [None, *(rescale_to_default(x)[0] for x in (expected, -expected, noise))]
    seeds = np.random.SeedSequence(args.seed).spawn(len(rewards))
    config = SarsaConfig(runs=args.runs, episodes=args.episodes)
    paths = ("table", "stepped") if args.path == "both" else (args.path,)
    print(f"{args.env}: {len(rewards)} rewards x {args.runs} runs x {args.episodes} episodes")
    for path in paths:
        t0, c0 = time.perf_counter(), time.process_time()
        returns, taken = sarsa_rewards_on_env(args.env, rewards, config, seeds, use_table=path == "table")
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"{taken}: {seconds:.1f} s wall, {cpu:.1f} s CPU")
        for label, ret in zip(labels, returns, strict=True):
            per_run = ret.mean(axis=1)
            se = per_run.std(ddof=1) / np.sqrt(len(per_run)) if len(per_run) > 1 else float("nan")
            print(f"  {label}: mean return {per_run.mean():.2f} ± {se:.2f}")


if __name__ == "__main__":
    main()
