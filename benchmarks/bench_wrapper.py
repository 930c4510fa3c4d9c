"""Per-step cost of the recovered reward outside ocrirl: a gymnasium environment alone, wrapped by
`RecoveredReward` (one model query a step), and as a vector environment wrapped by
`RecoveredRewardVector` (one query a step for all sub-environments), per sub-environment step.

    PYTHONPATH=. python3 benchmarks/bench_wrapper.py     # MountainCar-v0, a model like the example's
    PYTHONPATH=. python3 benchmarks/bench_wrapper.py --model mountain-car/model.h5 --steps 20000

Without --model the reward is a kernel model built here the way `extend` builds one for imported
continuous states (k = 10, sigma_S = 0.05 on the box's half-widths, the support radius and share
tests, the demonstrations' absorbing states), on `--support` states of the energy-pumping
expert's episodes (the README example's 20 episodes hold about 2,700). Actions are uniformly
random, the same for every form; each form runs `--steps` sub-environment steps after a warm-up
of 200, timed with perf_counter. Run by hand (never timed in the tests); about 30 s with the
defaults on this 2-core machine.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from stages.domains.envs import RecoveredReward, RecoveredRewardVector
from stages.method.extend import RewardModel, median_neighbour_distance


def pump_states(env_id: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n states and actions of MountainCar's energy-pumping expert with 10% random actions, and
    the states its episodes ended in."""
    env = gym.make(env_id)
    states, actions, ends = [], [], []
    while len(states) < n:
        s, _ = env.reset(seed=int(rng.integers(2**31)))
        done = False
        while not done and len(states) < n:
            a = (2 if s[1] >= 0 else 0) if rng.random() >= 0.1 else int(rng.integers(3))
            states.append(s), actions.append(a)
            s, _, terminated, truncated, _ = env.step(a)
            done = terminated or truncated
            if terminated:
                ends.append(s)
    return (
        np.array(states, float),
        np.array(actions, float),
        np.array(ends, float).reshape(-1, states[0].size),
    )


def synthetic_model(env_id: str, n: int, rng: np.random.Generator) -> RewardModel:
    """A kernel model with extend's continuous defaults on n expert states (values random)."""
    env = gym.make(env_id)
    box = np.stack([env.observation_space.low, env.observation_space.high], axis=1).astype(float)
    states, actions, ends = pump_states(env_id, n, rng)
    scale = (box[:, 1] - box[:, 0]) / 2.0
    radius = 2.0 * median_neighbour_distance(states / scale, actions)
    A = int(env.action_space.n)
    return RewardModel(
        states,
        actions,
        rng.uniform(-0.5, -0.01, size=n),
        state_scale=scale,
        action_scale=1.0,
        sigma_s=0.05,
        sigma_a=1e-3,
        k=10,
        support_radius=radius,
        support_share=1.0 / A,
        support_k=10,
        terminal_states=ends,
        terminal_radius=5 * radius,
        admissible_actions=np.arange(A, dtype=float),
        state_bounds=box,
    )


def per_step_single(make, steps: int, seed: int) -> float:
    """Seconds per step of one environment stepped with uniformly random actions."""
    env = make()
    n_actions = int(env.action_space.n)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    actions = rng.integers(n_actions, size=steps + 200)
    for i, a in enumerate(actions):
        if i == 200:
            start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    return (time.perf_counter() - start) / steps


def per_step_vector(make_vec, n_envs: int, steps: int, seed: int) -> float:
    """Seconds per sub-environment step of a vector environment of n_envs."""
    env = make_vec(n_envs)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    rounds = max(steps // n_envs, 1)
    actions = rng.integers(int(env.single_action_space.n), size=(rounds + 20, n_envs))
    for i, a in enumerate(actions):
        if i == 20:
            start = time.perf_counter()
        env.step(a)
    return (time.perf_counter() - start) / (rounds * n_envs)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="MountainCar-v0")
    parser.add_argument("--model", help="an ocrirl model.h5 (continuous states) instead of the synthetic one")
    parser.add_argument("--support", type=int, default=2700, help="support points of the synthetic model")
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--vector", default="1,8,32", help="sub-environments of the vector forms")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.model:
        from schemas import load_reward_model

        model = load_reward_model(args.model)
    else:
        model = synthetic_model(args.env, args.support, np.random.default_rng(args.seed))
        model.gamma = 0.99
    print(f"{args.env}, a kernel model of {len(model.values):,} support points, {args.steps:,} steps a form")
    env_alone = per_step_single(lambda: gym.make(args.env), args.steps, args.seed)
    print(f"environment alone:          {1e6 * env_alone:8.1f} us a step")
    wrapped = per_step_single(lambda: RecoveredReward(gym.make(args.env), model), args.steps, args.seed)
    print(f"RecoveredReward:            {1e6 * wrapped:8.1f} us a step ({wrapped / env_alone:.1f}x)")
    for n in (int(x) for x in args.vector.split(",")):
        plain = per_step_vector(
            lambda n: gym.make_vec(args.env, num_envs=n, vectorization_mode="sync"), n, args.steps, args.seed
        )
        vec = per_step_vector(
            lambda n: RecoveredRewardVector(
                gym.make_vec(args.env, num_envs=n, vectorization_mode="sync"), model
            ),
            n,
            args.steps,
            args.seed,
        )
        print(
            f"vector of {n:3d}, alone:       {1e6 * plain:8.1f} us a sub-environment step\n"
            f"RecoveredRewardVector of {n:3d}: {1e6 * vec:6.1f} us a sub-environment step "
            f"(the reward's share {1e6 * (vec - plain):.1f} us)"
        )


if __name__ == "__main__":
    main()
