"""Imported continuous demonstrations on a gymnasium environment (`evaluate --env`, Box observations,
Discrete actions): FQI on the demonstrations' transitions and random ones with the environment's
reward, the recovered one and its controls, each greedy policy scored by the environment's return."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from stages.common.errors import UserError
from stages.domains.base import (
    REFERENCE_STREAM,
    Arrays,
    Progress,
    contrasts_with_env,
    demonstrator_reference,
    env_spaces,
    reference_scores,
    rollout_reference,
)
from stages.learners.rollouts import Demonstrations


def env_maker(env_id: str) -> Callable[[], Any]:
    """A function making a fresh `gym.make(env_id)` each call (gymnasium imported on the first)."""

    def make_env():
        import gymnasium as gym

        return gym.make(env_id)

    return make_env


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


def continuous_references(
    make_env,
    demos: Demonstrations,
    *,
    seeds: list[int],
    max_steps: int,
    has_rewards: bool,
    rng: np.random.Generator,
) -> dict:
    """The references of a continuous evaluation (`stages.domains.base`): the demonstrator's
    mean return (from the import's rewards), and a uniformly random policy and BC (an
    extra-trees classifier of the demonstrated (state, action) pairs, greedy:
    `stages.learners.bc.ClassifierPolicy`, seeded from rng) rolled out from the reset seeds
    `seeds`, the greedy FQI policies' own."""
    from stages.domains.envs import policy_episodes
    from stages.learners.bc import BC_TREES, ClassifierPolicy

    env = make_env()
    n_actions = int(env.action_space.n)
    env.close()
    bc = ClassifierPolicy(demos.state, demos.action, seed=int(rng.integers(2**31 - 1)))
    random_ret, random_end = policy_episodes(
        make_env, lambda x, idx: rng.integers(n_actions, size=len(idx)), seeds, max_steps
    )
    bc_ret, bc_end = policy_episodes(make_env, lambda x, idx: bc.act(x), seeds, max_steps)
    return {
        "demonstrator": demonstrator_reference(demos, has_rewards),
        "random": rollout_reference(random_ret, random_end, "uniformly random actions"),
        "bc": rollout_reference(
            bc_ret, bc_end, f"greedy: an extra-trees classifier ({BC_TREES} trees) of the demonstrated (s, a)"
        ),
    }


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
    has_rewards: bool = False,
) -> tuple[Arrays, dict]:
    """FQI (its trees grown as `fqi` names: `stages.learners.fqi.LEARNERS`) on the demonstrations'
    transitions and `samples` transitions of a uniformly random policy in the gymnasium
    environment (drawn per run), with the environment's own rewards
    ("env reward") and with each reward model (label -> R(s, a), an absorbing next state worth
    its terminal value: `RewardModel.transition_reward`); after every iteration the greedy
    policy's mean return under the environment's reward over `rollouts` episodes (the same reset
    seeds for every reward). Returns (m, runs, iterations), mean and std over runs (m,
    iterations); info also holds the references (the demonstrator where `has_rewards`, a random
    policy and BC rolled out from the greedy policies' reset seeds) and the normalised returns
    and termination shares (`stages.domains.base.reference_scores`).

    The (run, condition) fits are independent (each its run's samples and FQI seed, its own
    greedy rollouts): with `n_jobs` > 1 they run in that many processes
    (`stages.common.parallel.parallel_map`), each growing its trees on one core, the same
    arrays as one process (tested); with 1 in this process, the trees on one core.

    `progress` after the random samples of each run and after every FQI iteration of every
    condition (in processes: after each fit, all its iterations at once), its fraction by time
    with each kind of unit (samples, an iteration that grows trees, one that refits leaves, the
    references) costed at its own measured mean (`stages.common.pace.PacedWork`): the time left
    counts the work left, growths included."""
    from stages.common.pace import PacedWork
    from stages.common.parallel import parallel_map
    from stages.domains.envs import random_transitions
    from stages.learners.fqi import LEARNERS, FQIConfig, grows_at

    make_env = env_maker(env_id)
    labels = ["env reward", *models]
    out = np.zeros((len(labels), runs, iterations))
    ended = np.zeros((len(labels), runs, iterations))  # the share of greedy episodes terminated
    config = FQIConfig(iterations=iterations, gamma=gamma, n_jobs=1, **LEARNERS[fqi])
    grows = sum(grows_at(config, k) for k in range(1, iterations + 1))
    fits = runs * len(labels)
    pace = PacedWork(
        {"samples": runs, "grow": fits * grows, "refit": fits * (iterations - grows), "references": 1}
    )
    total, done = fits * iterations, [0]
    progress(0.0, f"0/{total} FQI iterations")
    demo = demonstrated_transitions(demos)
    bases, tasks = [], []
    for r, stream in enumerate(np.random.SeedSequence(seed).spawn(runs)):
        sample_seed, fqi_seed, eval_seed = stream.spawn(3)
        rnd = random_transitions(make_env, samples, np.random.default_rng(sample_seed))
        s, a, r_env, s2, done_s = (np.concatenate([x, y]) for x, y in zip(demo, rnd, strict=True))
        base = int(np.random.default_rng(eval_seed).integers(2**31 - rollouts))
        bases.append(base)
        progress(pace.finished("samples"), f"{done[0]}/{total} FQI iterations, run {r + 1}/{runs}")
        for label in labels:
            reward = (
                r_env
                if label == "env reward"
                else models[label].transition_reward(s, a.astype(float), s2, done_s, gamma=gamma)
            )
            tasks.append(
                ConditionFit(env_id, (s, a, reward, s2, done_s), config, fqi_seed, base, rollouts, max_steps)
            )

    def iteration_done(k: int, r: int) -> None:
        done[0] += 1
        kind = "grow" if grows_at(config, k) else "refit"
        progress(pace.finished(kind), f"{done[0]}/{total} FQI iterations, run {r + 1}/{runs}")

    refs = References(env_id, demos, bases, rollouts, max_steps, has_rewards, seed)
    if n_jobs <= 1:
        for i, task in enumerate(tasks):
            r, m = divmod(i, len(labels))
            out[m, r], ended[m, r] = fit_condition(task, on_iteration=lambda k, r=r: iteration_done(k, r))
        references = refs.run()
    else:  # the references first, beside the first fit, so that no process waits for them at the end
        results = parallel_map(run_task, [refs, *tasks], jobs=n_jobs)
        references = next(results)
        for i, (ret, term) in enumerate(results):
            r, m = divmod(i, len(labels))
            out[m, r], ended[m, r] = ret, term
            for k in range(1, iterations + 1):
                iteration_done(k, r)
    progress(pace.finished("references"), "references: random policy, BC")
    return evaluation_outcome(env_id, labels, out, ended, references)


@dataclass(frozen=True)
class References:
    """`rollout_references` of an evaluation as a task of its own (`run_task`)."""

    env_id: str
    demos: Demonstrations
    bases: list[int]
    rollouts: int
    max_steps: int
    has_rewards: bool
    seed: int

    def run(self) -> dict:
        return rollout_references(
            env_maker(self.env_id),
            self.demos,
            self.bases,
            self.rollouts,
            self.max_steps,
            self.has_rewards,
            self.seed,
        )


def run_task(task: References | ConditionFit | DQNCondition) -> Any:
    """What a worker process of `env_fqi_evaluation` or `env_dqn_evaluation` does with one task."""
    return fit_condition(task) if isinstance(task, ConditionFit) else task.run()


@dataclass(frozen=True)
class ConditionFit:
    """One (run, condition) of `env_fqi_evaluation`: the FQI samples (states (n, d), action
    indices (n,), the condition's rewards (n,), next states (n, d), absorbing (n,)), the FQI
    configuration and seed, and the greedy rollouts' first reset seed and count."""

    env_id: str
    samples: tuple[np.ndarray, ...]
    config: Any
    fqi_seed: np.random.SeedSequence
    base: int
    rollouts: int
    max_steps: int


def fit_condition(
    task: ConditionFit, on_iteration: Callable[[int], None] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """FQI on one (run, condition)'s samples and, after every iteration k, its greedy policy's mean
    return and terminated share over the task's rollouts (`stages.domains.envs.greedy_episodes`),
    `on_iteration(k)` after each: (iterations,) each."""
    from stages.domains import envs
    from stages.learners import fqi

    make_env = env_maker(task.env_id)
    ret, term = np.zeros(task.config.iterations), np.zeros(task.config.iterations)
    s, a, reward, s2, done = task.samples

    def record(k, q):
        returns, ends = envs.greedy_episodes(make_env, q, task.rollouts, task.base, task.max_steps)
        ret[k - 1], term[k - 1] = returns.mean(), ends.mean()
        if on_iteration is not None:
            on_iteration(k)

    fqi.fitted_q_iteration(
        s,
        a,
        reward,
        s2,
        done,
        n_actions=int(a.max()) + 1 if len(a) else 1,
        config=task.config,
        rng=np.random.default_rng(task.fqi_seed),
        callback=record,
    )
    return ret, term


def rollout_references(
    make_env,
    demos: Demonstrations,
    bases: list[int],
    rollouts: int,
    max_steps: int,
    has_rewards: bool,
    seed: int,
) -> dict:
    """The references of a continuous evaluation (`continuous_references`) rolled out from the
    greedy policies' reset seeds (each run's base and the `rollouts` after it), their generator
    the evaluation seed's reference stream."""
    return continuous_references(
        make_env,
        demos,
        seeds=[b + i for b in bases for i in range(rollouts)],
        max_steps=max_steps,
        has_rewards=has_rewards,
        rng=np.random.default_rng([seed, REFERENCE_STREAM]),
    )


def evaluation_outcome(
    env_id: str, labels: list[str], out: np.ndarray, ended: np.ndarray, references: dict, **info: Any
) -> tuple[Arrays, dict]:
    """/evaluate's arrays and info of a continuous evaluation from the greedy policies' mean
    returns and terminated shares (m, runs, points) and the references: the last 10% of the
    points and the mean over them per condition, the contrasts, the references' scores, and
    `info`'s own entries."""
    from stages.common.report import last_tenth

    tail = last_tenth(out.shape[2])
    info = {
        "labels": labels,
        "env": env_id,
        **info,
        "final_mean_return": {lab: float(out[i, :, -tail:].mean()) for i, lab in enumerate(labels)},
        "mean_return_over_iterations": {lab: float(out[i].mean()) for i, lab in enumerate(labels)},
        "contrasts": contrasts_with_env(out, labels),
    } | reference_scores(out, ended, labels, references)
    arrays = {"returns": out, "mean": out.mean(axis=1), "std": out.std(axis=1), "terminated_share": ended}
    return arrays, info


@dataclass(frozen=True)
class DQNCondition:
    """One (run, condition) of `env_dqn_evaluation`: the environment, the reward model trained on
    (None: the environment's own), the DQN's steps, checkpoints, seed and settings, and the
    greedy policy's reset seeds and episode length."""

    env_id: str
    model: Any
    gamma: float
    steps: int
    checkpoints: int
    learner_seed: int
    settings: dict[str, Any]
    seeds: list[int]
    max_steps: int

    def run(self, on_checkpoint: Callable[[int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(checkpoints,) the greedy policy's mean return and terminated share at each checkpoint
        (`stages.learners.dqn.dqn_learning_curve`), `on_checkpoint(c)` after each."""
        from stages.domains.envs import RecoveredReward, policy_episodes
        from stages.learners.dqn import dqn_learning_curve

        make_env = env_maker(self.env_id)

        def make_train_env():
            env = make_env()
            return env if self.model is None else RecoveredReward(env, self.model, gamma=self.gamma)

        def evaluate(act):
            return policy_episodes(make_env, lambda x, idx: act(x), self.seeds, self.max_steps)

        return dqn_learning_curve(
            make_train_env,
            evaluate,
            steps=self.steps,
            checkpoints=self.checkpoints,
            seed=self.learner_seed,
            settings=self.settings,
            on_checkpoint=on_checkpoint,
        )


def env_dqn_evaluation(
    env_id: str,
    demos: Demonstrations,
    models: dict[str, Any],
    *,
    gamma: float,
    runs: int,
    steps: int,
    checkpoints: int,
    rollouts: int,
    max_steps: int,
    seed: int,
    progress: Progress,
    has_rewards: bool = False,
    n_jobs: int = 1,
) -> tuple[Arrays, dict]:
    """`evaluate --env ID --learner dqn`: stable-baselines3's DQN (`stages.learners.dqn`) trained
    for `steps` steps on the environment with its own reward ("env reward") and with each reward
    model in place of it (`RecoveredReward`, the terminal value included), run r seeded from its
    own stream of `seed`; at `checkpoints` evenly spaced points the greedy policy's mean return
    under the environment's own reward over `rollouts` episodes, the same reset seeds for every
    condition. Returns and info as `env_fqi_evaluation`'s, checkpoints in place of iterations:
    (m, runs, checkpoints), the references and the contrasts.

    The (run, condition) trainings are independent (`DQNCondition`, each with its own seed and
    one torch thread): with `n_jobs` > 1 they run in that many processes, the references beside
    the first (`stages.common.parallel.parallel_map`), the same arrays as one process (tested);
    `progress` then after each training, all its checkpoints at once."""
    from stages.common.parallel import parallel_map
    from stages.learners.dqn import settings_for

    settings_name, settings = settings_for(env_id)
    labels = ["env reward", *models]
    out = np.zeros((len(labels), runs, checkpoints))
    ended = np.zeros((len(labels), runs, checkpoints))
    total, done = len(labels) * runs * checkpoints, [0]
    progress(0.0, f"0/{total} checkpoints")
    bases, tasks = [], []
    for stream in np.random.SeedSequence(seed).spawn(runs):
        train_seed, eval_seed = stream.spawn(2)
        base = int(np.random.default_rng(eval_seed).integers(2**31 - rollouts))
        bases.append(base)
        learner_seed = int(np.random.default_rng(train_seed).integers(2**31 - 1))
        seeds = [base + i for i in range(rollouts)]
        tasks += [
            DQNCondition(
                env_id=env_id,
                model=None if label == "env reward" else models[label],
                gamma=gamma,
                steps=steps,
                checkpoints=checkpoints,
                learner_seed=learner_seed,
                settings=settings,
                seeds=seeds,
                max_steps=max_steps,
            )
            for label in labels
        ]

    def tick(r: int) -> None:
        done[0] += 1
        progress(done[0] / total, f"{done[0]}/{total} checkpoints, run {r + 1}/{runs}")

    refs = References(env_id, demos, bases, rollouts, max_steps, has_rewards, seed)
    if n_jobs <= 1:
        for i, task in enumerate(tasks):
            r, m = divmod(i, len(labels))
            out[m, r], ended[m, r] = task.run(on_checkpoint=lambda c, r=r: tick(r))
        references = refs.run()
    else:
        results = parallel_map(run_task, [refs, *tasks], jobs=n_jobs)
        references = next(results)
        for i, (ret, term) in enumerate(results):
            r, m = divmod(i, len(labels))
            out[m, r], ended[m, r] = ret, term
            for _ in range(checkpoints):
                tick(r)
    learner = f"dqn (stable-baselines3; settings: {settings_name})"
    return evaluation_outcome(env_id, labels, out, ended, references, learner=learner)
