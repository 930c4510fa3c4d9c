"""Deep Q-learning by stable-baselines3 (the `sb3` extra), a learner users know, for `evaluate --env
ID --learner dqn` on environments with Box observations and discrete actions (issue 29).

A condition trains one DQN (SB3's `DQN("MlpPolicy", ...)`, the settings of `DQN_SETTINGS`) on the
environment whose reward the condition names — its own, or one replaced by a recovered reward
(`stages.domains.envs.RecoveredReward`, with the terminal value the FQI learner adds) — and at
`checkpoints` evenly spaced points of its `steps` environment steps scores its greedy policy
(`predict(deterministic=True)`) on the environment's own reward over `rollouts` episodes, the
same reset seeds for every condition. One torch thread: the same seed gives the same numbers on
one machine.

DQN_SETTINGS are rl-baselines3-zoo's for MountainCar-v0 (a network of two 256-unit layers, a
learning rate of 4e-3, a replay buffer of 10,000, training every 16 steps with 8 gradient steps,
exploration down to 7% over the first 20% of the steps), the settings issue 29 measured SB3 with,
used for every environment the zoo's table here (`ZOO_SETTINGS`, by the environment's name without
its version) does not name; docs/choices.md says what they were chosen on.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

DQN_SETTINGS: dict[str, Any] = {
    "learning_rate": 4e-3,
    "batch_size": 128,
    "buffer_size": 10_000,
    "learning_starts": 1_000,
    "gamma": 0.98,
    "target_update_interval": 600,
    "train_freq": 16,
    "gradient_steps": 8,
    "exploration_fraction": 0.2,
    "exploration_final_eps": 0.07,
    "policy_kwargs": {"net_arch": [256, 256]},
}


# rl-baselines3-zoo's tuned DQN settings (hyperparams/dqn.yml) for the environments named, by
# name without the version: LunarLander-v2's (the zoo's commit ce95481; 100,000 steps there),
# which on the choice seeds 0-2 took DQN on LunarLander-v3's own reward to 0.69, 0.82 and 0.84 of
# a noisy heuristic lander (10% random actions) at 100,000 steps, about 6.5 min a run on one core
# (docs/choices.md).
ZOO_SETTINGS: dict[str, dict[str, Any]] = {
    "LunarLander": {
        "learning_rate": 6.3e-4,
        "batch_size": 128,
        "buffer_size": 50_000,
        "learning_starts": 0,
        "gamma": 0.99,
        "target_update_interval": 250,
        "train_freq": 4,
        "gradient_steps": -1,
        "exploration_fraction": 0.12,
        "exploration_final_eps": 0.1,
        "policy_kwargs": {"net_arch": [256, 256]},
    },
}


def settings_for(env_id: str) -> tuple[str, dict[str, Any]]:
    """(the settings' name, the settings) DQN trains with on `env_id` ("module:Name-vN" or
    "Name-vN"): the zoo's for Name where `ZOO_SETTINGS` has them, else DQN_SETTINGS."""
    name = env_id.rsplit(":", 1)[-1].rsplit("-v", 1)[0]
    if name in ZOO_SETTINGS:
        return f"rl-baselines3-zoo {name}", ZOO_SETTINGS[name]
    return "rl-baselines3-zoo MountainCar, the default", DQN_SETTINGS


def require_sb3() -> None:
    """ImportError's one-line reason when stable-baselines3 (the `sb3` extra) is missing."""
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise ImportError("--learner dqn needs stable-baselines3: pip install -e '.[sb3]'") from None


def dqn_learning_curve(
    make_train_env: Callable[[], Any],
    evaluate: Callable[[Any], tuple[np.ndarray, np.ndarray]],
    *,
    steps: int,
    checkpoints: int,
    seed: int,
    settings: dict[str, Any] | None = None,
    on_checkpoint: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(checkpoints,) the mean return and the share of terminated episodes of the greedy policy at
    each checkpoint: a DQN trained on `make_train_env()` for `steps` steps (seeded with `seed`,
    one torch thread), `evaluate(act)` called after every steps / checkpoints steps with the
    greedy policy `act(states (m, d)) -> (m,)` and returning (returns (e,), terminated (e,)).
    Nothing is logged or written (SB3's default logger leaves an SB3-<date> folder in the
    temporary directory at every learn call)."""
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger

    torch.set_num_threads(1)
    env = make_train_env()
    model = DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **(settings or DQN_SETTINGS))
    model.set_logger(Logger(folder=None, output_formats=[]))  # else learn leaves a folder in the temp dir
    marks = [round((c + 1) * steps / checkpoints) for c in range(checkpoints)]
    returns, ended = np.zeros(checkpoints), np.zeros(checkpoints)
    scored = [0]  # the checkpoints scored so far

    def act(states: np.ndarray) -> np.ndarray:
        return np.asarray(model.predict(np.asarray(states, np.float32), deterministic=True)[0])

    def score_to(n_steps: int) -> None:
        while scored[0] < checkpoints and n_steps >= marks[scored[0]]:
            ret, term = evaluate(act)
            returns[scored[0]], ended[scored[0]] = ret.mean(), term.mean()
            scored[0] += 1
            if on_checkpoint is not None:
                on_checkpoint(scored[0])

    class Checkpoints(BaseCallback):
        """Scores the greedy policy as the steps pass each mark, inside one learn call (so the
        exploration schedule runs over all the steps)."""

        def _on_step(self) -> bool:
            score_to(self.num_timesteps)
            return True

    model.learn(total_timesteps=steps, callback=Checkpoints())
    score_to(steps)
    env.close()
    return returns, ended
