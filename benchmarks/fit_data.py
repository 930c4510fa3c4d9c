"""Regression data of the expert's fit (`stages.method.fit`): demonstrations in `ocrirl demos import`'s
.npz format (schemas.imports), reproducible from a seed.

    python3 benchmarks/fit_data.py cartpole --steps 6000 --out /tmp/cartpole-6000.npz
    python3 benchmarks/fit_data.py gridworld --out /tmp/grid.npz

- `cartpole_demos`: gymnasium CartPole-v1 driven by a linear controller, push right when
  `CONTROLLER . s > 0`, with a uniformly random action at 10% of the steps; episodes of at most
  `episode_steps` steps (cut there, `terminated` False) until `steps` steps are recorded: offsets
  (N + 1,), states (T, 4) float, actions (T,) int, final_states (N, 4), terminated (N,).
- `gridworld_demos`: a 5 x 5 gridworld with two options (go right along the row, then down the
  column), each step's action the option's with probability 0.8 else uniform among the four,
  the option switching when its direction hits the wall: offsets, states (T,), actions (T,),
  options (T,), option_terminations (T,), n_states 25, n_actions 4.
"""

from __future__ import annotations

import argparse

import numpy as np

CONTROLLER = np.array([0.05, 0.5, 10.0, 1.0])  # cart position, velocity, pole angle, angular velocity


def cartpole_demos(
    steps: int, *, episode_steps: int = 200, random_share: float = 0.1, seed: int = 0
) -> dict[str, np.ndarray]:
    """`steps` steps of CartPole-v1 under the noisy linear controller (module docstring)."""
    import gymnasium as gym

    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(seed)
    states, actions, lengths, finals, terminated = [], [], [], [], []
    episode = 0
    while sum(lengths) < steps:
        s, _ = env.reset(seed=seed * 100_003 + episode)
        episode += 1
        n, done = 0, False
        while not done and n < min(episode_steps, steps - sum(lengths)):
            a = int(CONTROLLER @ s > 0) if rng.random() >= random_share else int(rng.integers(2))
            states.append(s)
            actions.append(a)
            s, _, term, trunc, _ = env.step(a)
            n, done = n + 1, term or trunc
        lengths.append(n)
        finals.append(s)
        terminated.append(bool(done and term))
    env.close()
    return {
        "offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "states": np.asarray(states, dtype=float),
        "actions": np.asarray(actions, dtype=np.int64),
        "final_states": np.asarray(finals, dtype=float),
        "terminated": np.asarray(terminated, dtype=bool),
    }


MOVES = np.array([[0, 1], [1, 0], [0, -1], [-1, 0]])  # right, down, left, up (row, column)


def gridworld_demos(
    episodes: int = 40, *, size: int = 5, success: float = 0.8, seed: int = 0
) -> dict[str, np.ndarray]:
    """Episodes from (0, 0) to the far corner with two options (module docstring)."""
    rng = np.random.default_rng(seed)
    states, actions, options, terms, lengths = [], [], [], [], []
    for _ in range(episodes):
        pos, w, n, first = np.array([0, 0]), 0, 0, True
        while tuple(pos) != (size - 1, size - 1) and n < 4 * size * size:
            switch = not first and w == 0 and pos[1] == size - 1
            if switch:
                w = 1
            a = w if rng.random() < success else int(rng.integers(4))  # option 0 goes right, 1 down
            states.append(pos[0] * size + pos[1])
            actions.append(a)
            options.append(w)
            terms.append(first or switch)
            pos = np.clip(pos + MOVES[a], 0, size - 1)
            n, first = n + 1, False
        lengths.append(n)
    return {
        "offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "states": np.asarray(states, dtype=np.int64),
        "actions": np.asarray(actions, dtype=np.int64),
        "options": np.asarray(options, dtype=np.int64),
        "option_terminations": np.asarray(terms, dtype=bool),
        "n_states": np.int64(size * size),
        "n_actions": np.int64(4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("kind", choices=("cartpole", "gridworld"))
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    data = (
        cartpole_demos(args.steps, seed=args.seed)
        if args.kind == "cartpole"
        else gridworld_demos(seed=args.seed)
    )
    np.savez(args.out, **data)
    print(f"{args.out}: {len(data['actions'])} steps, {len(data['offsets']) - 1} episodes")


if __name__ == "__main__":
    main()
