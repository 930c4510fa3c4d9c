"""The tasks of the gymnasium benchmark suite (benchmarks/suite.py): experts, recording, scoring.

Each task is a gymnasium environment with a scripted or planned expert that takes a uniformly
random action with probability `noise`, recorded with Minari's `DataCollector(record_infos=True)`
as a new user would record their own demonstrations:

- FrozenLake-v1 (4x4, slippery): value iteration on `env.unwrapped.P` with its stochastic
  transitions; one option; state features one-hot row and column and a constant.
- Taxi-v4: value iteration on the transition table and two options (to the passenger, to the
  destination), both from docs/examples/taxi.py; its state features.
- CliffWalking-v1: value iteration (deterministic table); two options, 'leave the start column'
  (option 0, in column 0) and 'go to the goal' (option 1, elsewhere); one-hot row and column and a
  constant. The environment has no time limit: episodes are cut at `MAX_STEPS`.
- TwoRooms, KeyDoor, LavaCorridor (benchmarks/gridworlds.py, MiniGrid-like: a heading, turn and
  move, pick up a key, open a door; 200-step time limit): value iteration on their tables; two
  options switching at the gap (TwoRooms), three (get the key, open the door, reach the goal),
  one (LavaCorridor, where stepping into lava ends the episode as a failure); state features
  row and column crossed with the heading, key, door and the cell ahead.
- MountainCar-v0: energy pumping (docs/examples/mountain_car.py); one option.
- Acrobot-v1: energy pumping on the second joint (torque +1 while its angular velocity is
  positive, else -1), which swings the tip above the bar in about 100 steps; one option.
- CartPole-v1: a linear controller, push right when theta + 0.5 theta_dot > 0; one option.
- LunarLander-v3 (8-d, 4 actions; the `box2d` extra): gymnasium's own `heuristic` controller;
  one option; 30 demonstrations. Evaluated with `--learner dqn` (the `sb3` extra: stable-
  baselines3's DQN with rl-baselines3-zoo's LunarLander settings, 100,000 steps, one run),
  since FQI on random transitions did not learn an 8-d lander even from its own reward (issue 29).

Option labels go into the step infos as `option` (the option acting at the step the info comes
with) and `option_terminated` (an option was chosen there; False at reset, as recorders write it
where no option ran before: `demos import` takes the first step's choice as implied). Returns of
the uniformly random policy and of behavioural cloning (`bc_policy`) are measured by
`rollout_returns` on the same reset seeds as the demonstrations.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from scipy.special import expit, softmax

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs" / "examples"))

import gridworlds  # noqa: E402  (benchmarks/gridworlds.py: registers the gridworlds:NAME-v0 ids)
import mountain_car  # noqa: E402  (docs/examples/mountain_car.py)
import taxi  # noqa: E402  (docs/examples/taxi.py)

from stages.domains.envs import batched_returns  # noqa: E402
from stages.domains.imported.continuous import state_features as rbf_state_features  # noqa: E402
from stages.learners.rollouts import sample_rows  # noqa: E402

MAX_STEPS = 1000  # step cap of every episode measured here: `ocrirl evaluate --max-steps`'s default
GAMMA = 0.99  # discount of the planned experts (`ocrirl demos import --gamma`'s default)

Policy = Callable[[object], int]
OptionOf = Callable[[object], int]


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of episode `episode` of benchmark seed `seed` (as docs/examples use)."""
    return seed * 100_000 + episode


# ---------------------------------------------------------------------------------------------
# Planned experts of the toy-text environments


def transition_arrays(env) -> tuple[np.ndarray, np.ndarray]:
    """From a toy-text environment's `unwrapped.P`: the expected reward (S, A) and the
    probability (S, A, S') of moving to s' and going on (zero where the move terminates)."""
    reward, _, going_on = gridworlds.table_arrays(
        env.unwrapped.P, env.observation_space.n, env.action_space.n
    )
    return reward, going_on


def value_iteration_policy(env, gamma: float = GAMMA, tol: float = 1e-10) -> np.ndarray:
    """(S,) greedy actions of Q* on the environment's (possibly stochastic) transition table."""
    return gridworlds.optimal_q(*transition_arrays(env), gamma, tol=tol).argmax(axis=1)


def grid_features(n_rows: int, n_cols: int) -> np.ndarray:
    """(S, 1 + rows + cols): a constant and one-hot row and column of each cell s = row * cols + col."""
    s = np.arange(n_rows * n_cols)
    return np.hstack([np.ones((len(s), 1)), np.eye(n_rows)[s // n_cols], np.eye(n_cols)[s % n_cols]])


# ---------------------------------------------------------------------------------------------
# The tasks


@dataclass(frozen=True)
class Expert:
    """An expert's action per observation and, when it acts with options, its option per observation."""

    act: Policy
    option: OptionOf | None = None


@dataclass(frozen=True)
class Task:
    """One benchmark task: its environment, expert, demonstrations per seed and import options."""

    name: str
    env_id: str
    tabular: bool
    episodes: int  # demonstrations per seed (the suite's default)
    expert: Callable[[object], Expert]  # the environment (made by `make`) -> its expert
    features: Callable[[object], np.ndarray] | None = None  # tabular: (S, f) state features
    import_options: tuple[str, ...] = ()  # what `demos import` needs beyond the defaults
    make_kwargs: dict = field(default_factory=dict)
    # continuous: `evaluate`'s learner options in place of the suite's FQI runs and iterations
    evaluate_options: tuple[str, ...] = ()

    def make(self):
        """The environment, capped at MAX_STEPS steps when gymnasium gives it no time limit."""
        import gymnasium as gym

        env = gym.make(self.env_id, **self.make_kwargs)
        if env.spec is None or env.spec.max_episode_steps is None:
            env = gym.wrappers.TimeLimit(env, max_episode_steps=MAX_STEPS)
        return env


def _planned(env) -> Expert:
    policy = value_iteration_policy(env)
    return Expert(lambda s: int(policy[s]))


def _taxi(env) -> Expert:
    policy = taxi.optimal_policy(*taxi.transition_tables(env), gamma=GAMMA)
    return Expert(lambda s: int(policy[s]), lambda s: taxi.option_of(env, s))


def _cliff(env) -> Expert:
    policy = value_iteration_policy(env)
    n_cols = env.unwrapped.shape[1]
    return Expert(lambda s: int(policy[s]), lambda s: int(int(s) % n_cols != 0))


def _gridworld(env) -> Expert:
    """The planned expert of a gridworlds map, with the map's options (`World.option_of`)."""
    policy = value_iteration_policy(env)
    w = env.world
    return Expert(lambda s: int(policy[s]), (lambda s: w.option_of(s)) if w.n_options > 1 else None)


def _lander(env) -> Expert:
    """gymnasium's heuristic LunarLander controller (PID on the angle and the hover height)."""
    from gymnasium.envs.box2d.lunar_lander import heuristic

    lander = env.unwrapped
    return Expert(lambda o: int(heuristic(lander, np.asarray(o))))


def _world_features(env) -> np.ndarray:
    return env.unwrapped.world.features()


def _grid_of(env) -> np.ndarray:
    u = env.unwrapped
    n_rows, n_cols = u.shape if hasattr(u, "shape") else (u.nrow, u.ncol)
    return grid_features(n_rows, n_cols)


TASKS: dict[str, Task] = {
    t.name: t
    for t in (
        Task("frozenlake", "FrozenLake-v1", True, 200, _planned, _grid_of,
             make_kwargs={"map_name": "4x4", "is_slippery": True}),
        Task("taxi", taxi.ENV_ID, True, 200, _taxi, taxi.state_features),
        Task("cliffwalking", "CliffWalking-v1", True, 100, _cliff, _grid_of),
        Task("tworooms", "gridworlds:TwoRooms-v0", True, 50, _gridworld, _world_features),
        Task("keydoor", "gridworlds:KeyDoor-v0", True, 50, _gridworld, _world_features),
        Task("lavacorridor", "gridworlds:LavaCorridor-v0", True, 50, _gridworld, _world_features),
        Task("mountaincar", mountain_car.ENV_ID, False, 20, lambda env: Expert(mountain_car.pump)),
        Task("acrobot", "Acrobot-v1", False, 20, lambda env: Expert(lambda o: 2 if o[5] > 0 else 0)),
        Task("cartpole", "CartPole-v1", False, 6, lambda env: Expert(lambda o: int(o[2] + 0.5 * o[3] > 0))),
        Task("lunarlander", "LunarLander-v3", False, 30, _lander,
             evaluate_options=("--learner", "dqn", "--steps", "100000", "--iterations", "10",
                               "--runs", "1", "--rollouts", "10")),
    )
}  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Recording


def record(task: Task, seed: int, folder: Path, *, episodes: int, noise: float) -> dict:
    """Record `episodes` noisy expert episodes of `task` into a Minari dataset under
    folder/datasets (and the state features into folder/features.npy when tabular). Returns the
    dataset folder, the features file (or None), the reset seeds and each episode's return."""
    import gymnasium as gym

    os.environ["MINARI_DATASETS_PATH"] = str((folder / "datasets").resolve())
    from minari import DataCollector

    dataset_id = f"{task.name}/expert-v0"
    # a rerun replaces the folder's dataset (Minari refuses an existing id, and a failed
    # create_dataset leaves a partial one behind)
    shutil.rmtree(folder / "datasets" / dataset_id, ignore_errors=True)

    base = task.make()
    expert = task.expert(base.unwrapped if task.tabular else base)

    class Options(gym.Wrapper):
        """Adds the expert's option and option_terminated to the infos of reset and step."""

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            self.option = expert.option(obs)
            return obs, info | {"option": self.option, "option_terminated": False}

        def step(self, action):
            obs, r, terminated, truncated, info = self.env.step(action)
            option = expert.option(obs)
            info = info | {"option": option, "option_terminated": option != self.option}
            self.option = option
            return obs, r, terminated, truncated, info

    env = DataCollector(Options(base) if expert.option else base, record_infos=True, data_format="hdf5")
    rng = np.random.default_rng(seed)
    n_actions = int(base.action_space.n)
    seeds = [episode_seed(seed, e) for e in range(episodes)]
    returns = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        done, total = False, 0.0
        while not done:
            a = expert.act(obs) if rng.random() >= noise else int(rng.integers(n_actions))
            obs, r, terminated, truncated, _ = env.step(a)
            done, total = terminated or truncated, total + float(r)
        returns.append(total)
    # Minari looks the id up in the registry, where a "module:" prefix (gridworlds:) is no part of it
    eval_env = task.env_id.split(":")[-1]
    env.create_dataset(dataset_id, eval_env=eval_env, algorithm_name=f"suite expert, noise {noise:g}")
    env.close()
    features = None
    if task.features is not None:
        features = folder / "features.npy"
        np.save(features, task.features(base))
    return {
        "dataset": str(folder / "datasets" / dataset_id),
        "features": None if features is None else str(features),
        "reset_seeds": seeds,
        "returns": returns,
    }


# ---------------------------------------------------------------------------------------------
# Policies rolled out without learning: uniformly random, behavioural cloning


class RandomPolicy:
    """A uniformly random action at every step."""

    def __init__(self, n_actions: int) -> None:
        self.n_actions = n_actions

    def start(self, n: int, rng: np.random.Generator) -> None:
        """Nothing to remember between steps."""

    def act(self, states: np.ndarray, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(len(idx),) actions of the episodes idx at their states."""
        return rng.integers(self.n_actions, size=len(idx))


class EmpiricalPolicy:
    """Tabular behavioural cloning: at each state the demonstrated actions' frequencies (over all
    options), uniform at states no demonstration visited."""

    def __init__(self, states: np.ndarray, actions: np.ndarray, n_states: int, n_actions: int) -> None:
        counts = np.zeros((n_states, n_actions))
        np.add.at(counts, (states, actions), 1.0)
        total = counts.sum(axis=1, keepdims=True)
        probs = np.where(total > 0, counts / np.maximum(total, 1.0), 1.0 / n_actions)
        self.cumulative = np.cumsum(probs, axis=1)

    def start(self, n: int, rng: np.random.Generator) -> None:
        """Nothing to remember between steps."""

    def act(self, states: np.ndarray, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(len(idx),) actions drawn from the empirical policy at the (integer) states."""
        return sample_rows(self.cumulative[states.astype(np.int64)], rng)


class FittedOptionPolicy:
    """Continuous behavioural cloning: the expert `demos import` fitted (/demos/expert), call and
    return: a Boltzmann policy over options (omega (f, K)), Boltzmann intra-option policies
    (theta (K, f, A)) and sigmoid terminations (vartheta (K, f)), all linear in the stored RBF
    features of the state and at temperature 1; at each step after the first the acting option
    terminates with its probability and a new one is drawn."""

    def __init__(self, theta, vartheta, omega, bounds, rbf_per_dim: int, rbf_width: float) -> None:
        self.theta, self.vartheta, self.omega = theta, vartheta, omega
        self.features = lambda s: rbf_state_features(s, bounds, rbf_per_dim, rbf_width)
        self.option: np.ndarray = np.zeros(0, np.int64)
        self.started: np.ndarray = np.zeros(0, bool)

    def start(self, n: int, rng: np.random.Generator) -> None:
        """n episodes, none with an option yet."""
        self.option, self.started = np.zeros(n, np.int64), np.zeros(n, bool)

    def act(self, states: np.ndarray, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(len(idx),) actions of the episodes idx at their (n, d) states."""
        phi = self.features(states)
        w = self.option[idx]
        stop = rng.random(len(idx)) < expit(np.einsum("nf,nf->n", phi, self.vartheta[w]))
        choose = ~self.started[idx] | stop
        if choose.any():
            p_over = softmax(phi[choose] @ self.omega, axis=1)
            w[choose] = sample_rows(np.cumsum(p_over, axis=1), rng)
        self.option[idx], self.started[idx] = w, True
        probs = softmax(np.einsum("nf,nfa->na", phi, self.theta[w]), axis=1)
        return sample_rows(np.cumsum(probs, axis=1), rng)


def bc_policy(demos_file: Path):
    """Behavioural cloning from a `demos import` artifact: the empirical policy of tabular
    demonstrations, the fitted expert of continuous ones (read with h5py)."""
    with h5py.File(demos_file, "r") as f:
        g = f["demos"]
        info = json.loads(g.attrs["meta"])["info"]
        domain = info["domain"]
        if domain["name"] == "tabular":
            return EmpiricalPolicy(g["state"][()], g["action"][()], domain["n_states"], domain["n_actions"])
        e = info["expert"]
        return FittedOptionPolicy(
            g["expert/theta"][()],
            g["expert/vartheta"][()],
            g["expert/omega"][()],
            g["state_bounds"][()],
            e["rbf_per_dim"],
            e["rbf_width"],
        )


def rollout_returns(task: Task, policy, seeds: list[int], rng: np.random.Generator) -> np.ndarray:
    """(len(seeds),) undiscounted returns of `policy` on `task`'s environment, episode i reset with
    seeds[i], the episodes stepped together (one batched decision per step), each stopped at its
    end or after MAX_STEPS steps."""
    envs = [task.make() for _ in seeds]
    first = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
    states = np.array(first, dtype=np.int64 if task.tabular else float)
    policy.start(len(seeds), rng)
    return batched_returns(envs, states, lambda x, idx: policy.act(x, idx, rng), MAX_STEPS)
