"""What a domain implements so that every stage can run on it (the `Domain` base class).

A domain is one object in the registry of `stages.domains`; the command line and the schemas
dispatch through it and never compare a domain's name. It says how its Phase 1 runs (the expert's
policy class and feature map, the aggregation: tabular or k-NN), how its reward is extended and
read back as a callable R(s, a), which figures show it, and how it is evaluated. A method a domain
does not support raises `UserError` with the reason, which the command line prints in one line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from stages.common.arrays import Arrays, Progress
from stages.common.errors import UserError

RewardFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Figure:
    """A figure to draw: `kind` names a function of `ocrirl_cli.plots.FIGURES`, `data` its
    keyword arguments (arrays and labels; nothing here imports matplotlib)."""

    kind: str
    data: dict[str, Any]


@dataclass(frozen=True)
class ExtendDefaults:
    fill: str
    k: int
    sigma_s: float
    sigma_a: float


@dataclass(frozen=True)
class EvaluateOptions:
    """Every option of `ocrirl evaluate`; each domain reads the ones of its learner."""

    runs: int | None = None
    episodes: int = 200
    alpha: float = 0.5
    temperature: float = 0.1
    gamma: float = 0.99
    max_steps: int = 1000
    iterations: int = 20
    samples: int = 10_000
    grid: int = 5
    jobs: int = 1
    cluster: str | None = None  # a Dask scheduler: its workers get the runs (stages.common.parallel)
    compare: list[str] = field(default_factory=list)
    others: list[Any] = field(default_factory=list)  # the --compare artifacts, read by the CLI
    transfer: bool = False
    mix: list[float] = field(default_factory=list)
    env: str | None = None  # a gymnasium environment id (imported demonstrations)
    rollouts: int = 10  # greedy episodes per FQI iteration on a gymnasium environment
    fqi: str = "regrow"  # how FQI grows its trees (stages.learners.fqi.LEARNERS)
    learner: str = "default"  # the domain's own (SARSA, FQI), or dqn: stable-baselines3 (the sb3 extra)
    steps: int = 60_000  # --learner dqn: environment steps a condition trains for


class Domain:
    """The base: a domain overrides what it supports. `tabular`: states are indices (the
    reward is an (S, A) table) rather than float vectors (a kernel k-NN model)."""

    name: str = ""
    title: str = ""
    tabular: bool = True
    extend_defaults = ExtendDefaults("min", 4, 1.0, 1.0)
    fills: tuple[str, ...] = ("min", "zero")
    completions: tuple[str, ...] = ("none",)
    support_test = False  # --support-radius and --support-share apply
    learners: tuple[str, ...] = ("default",)  # what `evaluate --learner` may name
    kernel_settings = True  # extend's --k, --sigma-s and --sigma-a mean something here
    has_baselines = False
    has_figures = False  # reward_figure and evaluation_figure draw something

    # --- demos ---------------------------------------------------------------------------------

    def demos_summary(self, info: dict) -> tuple[str, list[tuple[str, Any]]]:
        """The title and rows of `ocrirl demos`'s summary."""
        rows = [
            ("trajectories", info["n_trajectories"]),
            ("steps", info["n_steps"]),
            ("mean length", info["mean_length"]),
        ]
        return f"demos {self.name}", rows

    # --- phase 1 -------------------------------------------------------------------------------

    def phase1_choices(
        self, fit_expert: bool | None, policy_features: str | None, demos: Any
    ) -> tuple[bool, str]:
        """(fit_expert, policy_features) with the domain's defaults; ValueError for a feature
        class that does not apply."""
        raise NotImplementedError

    def phase1(self, demos: Any, *, features: str, fit_expert: bool, **options: Any) -> tuple[Arrays, dict]:
        raise NotImplementedError

    def no_feature_hint(self, info: dict) -> str:
        """What to try when Phase 1 finds no Q-feature (`info`: /phase1's info): a smaller policy
        class (fewer parameters than points), or a larger --rank-tol."""
        return (
            "With the expert's own tabular Boltzmann policy every action has positive probability; try "
            "--fit-expert --policy-features rooms-xy (a smaller policy class) or a larger --rank-tol."
        )

    # --- extend --------------------------------------------------------------------------------

    def check_extend(
        self, *, fill: str, completion: str, support_radius: float | None, support_share: float | None
    ) -> None:
        """ValueError naming an option of `extend` that does not apply to the domain."""
        if fill not in self.fills:
            raise ValueError(f"--fill {fill} does not apply to {self.name}: choose {', '.join(self.fills)}")
        if completion not in self.completions:
            raise ValueError(
                f"--complete {completion}: {self.name} has no known model to complete the reward with"
            )
        for name, value in (("--support-radius", support_radius), ("--support-share", support_share)):
            if value is not None and fill != "min":
                raise ValueError(f"{name} is the support test of --fill min")
            if value is not None and not self.support_test:
                raise ValueError(f"{name}: {self.name} is tabular, its support is the visited set")

    def check_completion_env(self, completion: str, env: str | None) -> None:
        """ValueError where `extend --env` is given and does not apply: only imported tabular data
        completes its reward on an environment's model."""
        if env is not None:
            raise ValueError(f"--env: {self.name} needs no environment to extend its reward")

    def extend(self, art: Any, **options: Any) -> tuple[Arrays, dict]:
        raise NotImplementedError

    def reward_models(self, extend: Any) -> dict[str, RewardFunction]:
        """The extended reward of an `/extend` group as callables R(states, actions) -> (m,): the
        recovered one under "ocr-irl" (or the baseline's name) and each stored control."""
        raise NotImplementedError

    def check_reward_figure(self, art: Any) -> None:
        """UserError, before any work, when `extend --plot` has nothing to draw."""
        if not self.has_figures:
            raise UserError(f"--plot: there is no figure of a {self.name} reward")

    def reward_figure(self, art: Any) -> Figure:
        raise NotImplementedError

    # --- evaluate ------------------------------------------------------------------------------

    def evaluate_params(self, options: EvaluateOptions) -> dict[str, Any]:
        """The parameters `evaluate` records (validated by the domain's EvaluateParams)."""
        raise UserError(
            f"evaluate: {self.name} has no built-in environment to learn in; export the reward "
            "(`ocrirl export`) and train on your own environment"
        )

    def check_evaluation(self, art: Any, options: EvaluateOptions) -> None:
        """UserError, before any work, for an evaluation that cannot run on this input."""

    def evaluate(
        self, art: Any, options: EvaluateOptions, *, seed: int, progress: Progress
    ) -> tuple[Arrays, dict]:
        raise NotImplementedError

    def evaluation_figure(self, art: Any, options: EvaluateOptions) -> Figure:
        raise NotImplementedError


# --- pieces several domains share ------------------------------------------------------------------


def tabular_reward_models(extend: Any) -> dict[str, Any]:
    """A tabular `/extend` group's merged tables as `TabularReward`s: the recovered one (under
    its source, "ocr-irl" or a baseline's name) and each stored control, all with the group's
    demonstrated endings ("ends", where it has them)."""
    from stages.method.extend import TabularReward

    ends = extend["ends"] if "ends" in extend.arrays else None
    models = {extend.params.get("source", "ocr-irl"): TabularReward(extend["reward"], ends=ends)}
    return models | {
        c: TabularReward(extend[f"controls/{c}"], ends=ends) for c in extend.info.get("controls", [])
    }


def training_tables(extend: Any) -> list[tuple[str, np.ndarray]]:
    """(label, (S, A) table) of the rewards a tabular evaluation trains on: the recovered one,
    then each control as "control: NAME"."""
    rewards = [(extend.params.get("source", "ocr-irl"), extend["reward"])]
    return rewards + [(f"control: {c}", extend[f"controls/{c}"]) for c in extend.info.get("controls", [])]


def episode_ends_line(source: dict) -> str:
    """One line of the import's summary on how the episodes ended and how that was told (the
    record of `schemas.imports.episode_ends_of` in /demos info's source; older files: absorbed
    as the data said)."""
    record = source.get("episode_ends")
    if record is None:
        return "as the data said"
    limit = f" at {record['time_limit']} steps" if "time_limit" in record else ""
    how = {
        "the data": "as the data say",
        "--episode-ends": "as --episode-ends says",
        "the lengths": "told by the lengths, the file has no terminated: --episode-ends to say otherwise",
    }[record["told_by"]]
    return f"{record['absorbed']} absorbed, {record['truncated']} truncated{limit} ({how})"


def control_labelled(models: dict[str, Any]) -> dict[str, Any]:
    """The reward models with each control's label as the evaluation shows it ("control: NAME")."""
    return {(lab if lab == "ocr-irl" else f"control: {lab}"): m for lab, m in models.items()}


def require_env(options: EvaluateOptions, spaces: str) -> None:
    """UserError unless an evaluation of imported demonstrations names an environment and asks
    for nothing only four rooms has."""
    if options.env is None:
        raise UserError(
            "evaluate: imported demonstrations have no built-in environment; name a gymnasium "
            f"one with --env ID ({spaces}), or export the reward"
        )
    if options.compare or options.transfer:
        raise UserError("--compare and --transfer are four-rooms experiments")


def env_spaces(env_id: str) -> tuple[Any, Any]:
    """(observation space, action space) of the gymnasium environment `env_id`; UserError when
    gymnasium is missing or cannot make it."""
    try:
        import gymnasium as gym
    except ImportError:
        raise UserError("evaluate --env needs gymnasium: pip install -e '.[gym]'") from None
    try:
        env = gym.make(env_id)
    except Exception as e:  # gymnasium raises several error types for an unknown or broken id
        raise UserError(f"--env {env_id}: gymnasium cannot make it ({type(e).__name__}: {e})") from None
    spaces = env.observation_space, env.action_space
    env.close()
    return spaces


def contrasts_with_env(returns: np.ndarray, labels: list[str]) -> list[dict]:
    """`stages.learners.contrasts.contrasts` with "env reward" (labels[0]) as the task's own
    reward: the recovered reward (labels[1]) against every other condition."""
    from stages.learners.contrasts import contrasts, first_against_rest

    return contrasts(returns, first_against_rest(labels))


# --- the references of an evaluation on a user's environment (`evaluate --env`) --------------------

REFERENCE_STREAM = 1  # the references' generator: default_rng([seed, REFERENCE_STREAM]), apart from the runs'


def import_has_rewards(demos_group: Any) -> bool:
    """Whether `demos import` was given the environment's rewards (/demos info source.rewards;
    files imported before it was recorded: any reward not 0, as a file without them stores 0s)."""
    recorded = demos_group.info.get("source", {}).get("rewards")
    if recorded is not None:
        return bool(recorded)
    return "reward" in demos_group.arrays and bool(np.any(np.asarray(demos_group["reward"]) != 0))


def demonstrator_reference(demos: Any, has_rewards: bool) -> dict:
    """The noisy demonstrator as a reference: the mean over its episodes of their undiscounted
    return under the rewards `demos import` recorded (None without them: `has_rewards` False),
    and the share of its episodes that ended in an absorbing state."""
    sums = np.add.reduceat(np.asarray(demos.reward, float), demos.offsets[:-1]) if has_rewards else None
    return {
        "mean_return": None if sums is None else float(sums.mean()),
        "episodes": int(demos.n_trajectories),
        "terminated_share": float(np.mean(demos.absorbed)),
        "from": "the demonstrations' rewards" if has_rewards else "none: the import held no rewards",
    }


def rollout_reference(returns: np.ndarray, terminated: np.ndarray, what: str) -> dict:
    """A policy rolled out on the environment as a reference: its mean return over the episodes
    (n,), the share that ended by termination (n,) bool, and what the policy is."""
    return {
        "mean_return": float(np.mean(returns)),
        "episodes": int(len(returns)),
        "terminated_share": float(np.mean(terminated)),
        "policy": what,
    }


def reference_scores(
    returns: np.ndarray, terminated: np.ndarray, labels: list[str], references: dict
) -> dict:
    """What every `evaluate --env` summary gives beside the raw returns: the references (the
    demonstrator, a uniformly random policy, BC), each condition's return normalised
    (R - R_random) / (R_demonstrator - R_random) (`stages.common.report.normalised_return`)
    over the last 10% of its episodes or iterations and over all of them, BC's alike, and each
    condition's share of episodes that ended by termination over the same two spans.

    returns (m, runs, E) mean returns; terminated (m, runs, E) the share (or 0/1) of episodes
    ended by termination; labels (m,); references: "demonstrator", "random", "bc" dicts with a
    "mean_return"."""
    from stages.common.report import last_tenth, normalised_return

    tail = last_tenth(returns.shape[2])
    lo, hi = references["random"]["mean_return"], references["demonstrator"]["mean_return"]
    normalised = {
        lab: {
            "last_10_percent": normalised_return(float(returns[i, :, -tail:].mean()), lo, hi),
            "over_training": normalised_return(float(returns[i].mean()), lo, hi),
        }
        for i, lab in enumerate(labels)
    }
    bc = normalised_return(references["bc"]["mean_return"], lo, hi)
    normalised["bc"] = {"last_10_percent": bc, "over_training": bc}  # BC does not learn: one number
    shares = {
        lab: {
            "last_10_percent": float(terminated[i, :, -tail:].mean()),
            "over_training": float(terminated[i].mean()),
        }
        for i, lab in enumerate(labels)
    }
    return {"references": references, "normalised_return": normalised, "terminated_share": shares}
