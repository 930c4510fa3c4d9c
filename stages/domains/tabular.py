"""Your own tabular demonstrations (`ocrirl demos import`): states and actions are indices.

No model is known: the expert's parametrisation is fitted to the demonstrations when they are
imported (tabular Boltzmann intra-option policies, tabular sigmoid terminations and a Boltzmann
policy over options, all at temperature 1, by L2-regularised maximum likelihood: `fit_expert`),
Phase 1 aggregates per (option, state, action) as in four rooms, and `extend` fills the pairs no
demonstration visited (min or zero: there are no state coordinates for a kernel, no model for a
completion). Without option labels every step belongs to one option (the CR-IRL case).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from stages.domains.base import (
    Arrays,
    Domain,
    EvaluateOptions,
    ExtendDefaults,
    Figure,
    Progress,
    contrasts_with_env,
    env_spaces,
    require_env,
    tabular_reward_models,
    training_tables,
)
from stages.errors import UserError
from stages.expert import fit_expert, tabular_expert
from stages.extend import TabularReward
from stages.pipeline import demos_from, extend_four_rooms, phase1_tabular
from stages.rollouts import Demonstrations
from stages.sarsa import SarsaConfig, rescale_to_default

TEMPERATURE = 1.0  # the fitted expert's temperatures (the fit's scale is the parameters')


class TabularSpace:
    """What the tabular extension needs of a domain without a model: sizes, no coordinates."""

    def __init__(self, n_states: int, n_actions: int) -> None:
        self.n_states, self.n_actions = n_states, n_actions
        self.cells = np.zeros((n_states, 2))  # unused: the kernel fill is refused


def fit_tabular_expert(
    demos: Demonstrations,
    features: np.ndarray,
    *,
    n_options: int,
    n_actions: int,
    l2: float,
) -> Arrays:
    """The expert fitted to the demonstrations, linear in the state features (S, f) (the identity:
    tabular), written as tables: expert/theta (K, S, A) logits, expert/vartheta (K, S) logits
    of the terminations, expert/q_omega (S, K) (the same policies at temperature 1)."""
    S = features.shape[0]
    model = fit_expert(
        demos, features, n_options=n_options, n_actions=n_actions, temperature_omega=TEMPERATURE, l2=l2
    )
    w, s = np.repeat(np.arange(n_options), S), np.tile(np.arange(S), n_options)
    return {
        "expert/theta": model.policy.logits(model.theta, w, s).reshape(n_options, S, n_actions),
        "expert/vartheta": model.termination.logit(model.vartheta, w, s).reshape(n_options, S),
        "expert/q_omega": model.q_omega.reshape(S, n_options),
    }


def imported_tabular_demos(
    demos: Demonstrations,
    *,
    n_states: int,
    n_actions: int,
    gamma: float,
    l2: float,
    source: dict,
    state_features: np.ndarray | None = None,
) -> tuple[Arrays, dict]:
    """The /demos group of imported tabular demonstrations: the steps, the expert fitted in
    `state_features` (S, f) (stored as /demos/state_features) or tabular, and info."""
    n_options = int(demos.option.max()) + 1
    features = np.eye(n_states) if state_features is None else state_features
    arrays = demos.as_arrays() | fit_tabular_expert(
        demos, features, n_options=n_options, n_actions=n_actions, l2=l2
    )
    if state_features is not None:
        arrays["state_features"] = np.asarray(state_features, float)
    info = {
        "domain": {"name": "tabular", "gamma": gamma, "n_states": n_states, "n_actions": n_actions},
        "expert": {
            "policy": "tabular-boltzmann",
            "temperature": TEMPERATURE,
            "termination": "tabular-sigmoid",
            "policy_over_options": "boltzmann-over-q-omega",
            "temperature_omega": TEMPERATURE,
            "n_options": n_options,
            "fitted": {"l2": l2, "features": "tabular" if state_features is None else "given"},
        },
        "terminations_recorded": bool(source.get("option_labels")),
        "noise": 0.0,
        "source": source,
        "n_trajectories": demos.n_trajectories,
        "n_steps": int(len(demos.state)),
        "mean_length": float(demos.lengths.mean()),
        "absorbed": int(demos.absorbed.sum()),
        "steps_per_option": np.bincount(demos.option, minlength=n_options).tolist(),
    }
    return arrays, info


def env_evaluation(
    env_id: str,
    rewards: list[tuple[str, np.ndarray]],
    config: SarsaConfig,
    *,
    seed: int,
    progress: Progress,
) -> tuple[Arrays, dict]:
    """SARSA on the gymnasium environment `env_id` with its own reward ("env reward") and with
    each (label, (S, A) table) reward, rescaled onto [-1, 0]; every episode scored by the
    environment's own return (`stages.envs.sarsa_rewards_on_env`: on a toy-text environment's
    transition table, all conditions in one vectorised SARSA; otherwise stepping the environment
    with the table put in by `RecoveredReward`; info["dynamics"] says which). Conditions draw
    from their own seed streams: returns (m, runs, episodes), mean and std over runs
    (m, episodes)."""
    from stages.envs import sarsa_rewards_on_env

    streams = np.random.SeedSequence(seed).spawn(1 + len(rewards))
    labels = ["env reward", *[label for label, _ in rewards]]
    tables: list[np.ndarray | None] = [None]
    rescale = {}
    for label, table in rewards:
        rescaled, lo, hi = rescale_to_default(table)
        rescale[label] = {"from_min": lo, "from_max": hi, "to_min": -1.0, "to_max": 0.0}
        tables.append(rescaled)
    returns, dynamics = sarsa_rewards_on_env(env_id, tables, config, streams, progress=progress)
    ret = np.stack(returns)
    tail = max(1, config.episodes // 10)
    info = {
        "labels": labels,
        "env": env_id,
        "dynamics": dynamics,
        "rescale": rescale,
        "final_mean_return": {lab: float(ret[i, :, -tail:].mean()) for i, lab in enumerate(labels)},
        "area_under_curve": {lab: float(ret[i].mean()) for i, lab in enumerate(labels)},
        "contrasts": contrasts_with_env(ret, labels),
    }
    return {"returns": ret, "mean": ret.mean(axis=1), "std": ret.std(axis=1)}, info


def check_env(env_id: str, n_states: int, n_actions: int) -> None:
    """UserError unless `env_id` makes a gymnasium environment with Discrete(S) observations and
    Discrete(A) actions matching the demonstrations' sizes."""
    from stages.envs import discrete_sizes

    try:
        S, A = discrete_sizes(*env_spaces(env_id))
    except ValueError as e:
        raise UserError(f"--env {env_id}: {e}") from None
    if (S, A) != (n_states, n_actions):
        raise UserError(
            f"--env {env_id} has {S} states and {A} actions, the demonstrations {n_states} and {n_actions}"
        )


class TabularDomain(Domain):
    name = "tabular"
    title = "imported tabular demonstrations"
    tabular = True
    extend_defaults = ExtendDefaults("min", 4, 1.0, 1.0)
    fills = ("min", "zero")
    has_figures = True

    def demos_summary(self, info: dict) -> tuple[str, list[tuple[str, Any]]]:
        d, src = info["domain"], info["source"]
        labels = "from the data" if src.get("option_labels") else "none: one option (the CR-IRL case)"
        return f"demos import ({src['format']})", [
            ("trajectories", info["n_trajectories"]),
            ("steps", info["n_steps"]),
            ("states / actions", f"{d['n_states']} / {d['n_actions']}"),
            ("options", f"{info['expert']['n_options']} ({labels})"),
            ("steps per option", info["steps_per_option"]),
            ("ended in an absorbing state", info["absorbed"]),
            (
                "expert",
                f"Boltzmann, fitted by maximum likelihood ({info['expert']['fitted']['features']} features)",
            ),
        ]

    def phase1_choices(
        self, fit_expert: bool | None, policy_features: str | None, demos: Any
    ) -> tuple[bool, str]:
        """Default: with the file's state features, fitted linear in them (given); without, the
        expert as imported (tabular). --policy-features tabular or given."""
        given = "state_features" in demos.arrays
        if fit_expert is None:
            fit_expert = given or policy_features is not None
        features = policy_features or ("given" if given and fit_expert else "tabular")
        if features not in ("tabular", "given"):
            raise ValueError(f"--policy-features {features}: choose tabular or given (the imported features)")
        if features == "given" and not given:
            raise ValueError("--policy-features given: the imported file held no state_features")
        return fit_expert, features

    def phase1(self, demos: Any, *, features: str, fit_expert: bool, **options: Any) -> tuple[Arrays, dict]:
        e, S = demos.info["expert"], demos.info["domain"]["n_states"]
        expert = tabular_expert(
            demos.arrays["expert/theta"],
            demos.arrays["expert/vartheta"],
            demos.arrays["expert/q_omega"],
            temperature=e["temperature"],
            temperature_omega=e["temperature_omega"],
        )
        return phase1_tabular(
            demos_from(demos.arrays),
            expert,
            gamma=demos.info["domain"]["gamma"],
            policy_features=self._features(demos, features, S) if fit_expert else None,
            rank_tol=options["rank_tol"],
            l2=options["l2"],
            max_bytes=options["max_bytes"],
            path=options["path"],
        )

    @staticmethod
    def _features(demos: Any, features: str, n_states: int) -> np.ndarray:
        if features == "tabular":
            return np.eye(n_states)
        if "state_features" not in demos.arrays:
            raise UserError("--policy-features given: the imported file held no state_features")
        return demos["state_features"]

    def extend(self, art: Any, **options: Any) -> tuple[Arrays, dict]:
        d = art["demos"].info["domain"]
        return extend_four_rooms(
            TabularSpace(d["n_states"], d["n_actions"]),
            art["phase1"].arrays,
            art["select"]["reward"],
            n_options=art["phase1"].info["policy"]["n_options"],
            fill=options["fill"],
            k=options["k"],
            sigma_s=options["sigma_s"],
            sigma_a=options["sigma_a"],
            completion=options["completion"],
        )

    def reward_models(self, extend: Any) -> dict[str, TabularReward]:
        return tabular_reward_models(extend)

    def reward_figure(self, art: Any) -> Figure:
        g = art["extend"]
        return Figure("reward_table", {"reward": g["reward"], "visited": g["visited"].any(axis=0)})

    def evaluate_params(self, options: EvaluateOptions) -> dict[str, Any]:
        require_env(options, "discrete observations and actions")
        return {
            "env": options.env,
            "runs": options.runs or 10,
            "episodes": options.episodes,
            "alpha": options.alpha,
            "temperature": options.temperature,
            "gamma": options.gamma,
            "max_steps": options.max_steps,
        }

    def check_evaluation(self, art: Any, options: EvaluateOptions) -> None:
        d = art["demos"].info["domain"]
        check_env(options.env, d["n_states"], d["n_actions"])

    def evaluate(
        self, art: Any, options: EvaluateOptions, *, seed: int, progress: Progress
    ) -> tuple[Arrays, dict]:
        p = self.evaluate_params(options)
        config = SarsaConfig(
            runs=p["runs"],
            episodes=p["episodes"],
            alpha=p["alpha"],
            temperature=p["temperature"],
            gamma=p["gamma"],
            max_steps=p["max_steps"],
        )
        return env_evaluation(p["env"], training_tables(art["extend"]), config, seed=seed, progress=progress)

    def evaluation_figure(self, art: Any, options: EvaluateOptions) -> Figure:
        g = art["evaluate"]
        return Figure(
            "learning_curves",
            {
                "mean": g["mean"],
                "std": g["std"],
                "labels": g.info["labels"],
                "runs": g.params["runs"],
                "title": f"{g.params['env']}: SARSA, {g.params['runs']} runs",
                "ylabel": "return under the environment's reward",
            },
        )


TABULAR = TabularDomain()
