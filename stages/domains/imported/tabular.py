"""Your own tabular demonstrations (`ocrirl demos import`): states and actions are indices.

No model is known: the expert's parametrisation is fitted to the demonstrations when they are
imported (tabular Boltzmann intra-option policies, tabular sigmoid terminations and a Boltzmann
policy over options, all at temperature 1, by L2-regularised maximum likelihood: `fit_expert`),
Phase 1 aggregates per (option, state, action) as in four rooms, and `extend` fills the pairs no
demonstration visited (min or zero) and makes the reward support-aware (`extend_imported_tabular`,
stages.method.support: the share test, the fitted expert's log-probability at undemonstrated states in the
expert's state features, the placement against the absorbing value, the expert's log-probability
as a third control, and a completion on the model of a toy-text `--env`). Without option labels
every step belongs to one option (the CR-IRL case). `evaluate --env` (`tabular_env`) trains SARSA on the
environment (on its transition table where it is a toy-text one) and reports EPIC distances.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from stages.common.errors import UserError
from stages.domains.base import (
    REFERENCE_STREAM,
    Arrays,
    Domain,
    EvaluateOptions,
    ExtendDefaults,
    Figure,
    Progress,
    episode_ends_line,
    import_has_rewards,
    reference_scores,
    require_env,
    tabular_reward_models,
    training_tables,
)
from stages.domains.imported.tabular_env import (
    check_env,
    env_diagnostics,
    env_epic,
    env_evaluation,
    env_model,
    fitted_expert_tables,
    tabular_references,
)
from stages.learners.rollouts import Demonstrations, demos_from
from stages.learners.sarsa import SarsaConfig
from stages.method.expert import fit_expert, tabular_expert
from stages.method.extend import TabularReward, demonstrated_ranking, optimal_value_completion
from stages.method.extend_stage import extend_tables
from stages.method.fit import METHOD, method_summary
from stages.method.phase1_stage import phase1_tabular
from stages.method.support import (
    UNDEMONSTRATED_END,
    demonstrated_counts,
    demonstrated_ends,
    expert_rows,
    expert_termination,
    nearest_distance,
    share_support,
    terminal_values,
    termination_info,
    termination_scaled,
)

TEMPERATURE = 1.0  # the fitted expert's temperatures (the fit's scale is the parameters')
REFERENCE_EPISODES = 100  # evaluate --env: episodes of the random policy and of BC, the same reset seeds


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
            "fit": METHOD,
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


def ranking_info(arrays: Arrays, labels: list[str], demonstrated: np.ndarray) -> dict:
    """Per reward ("ocr-irl" and each control), the share of demonstrated states at which a
    demonstrated action (demonstrated (S, A) bool) ranks strictly first, and the ties."""
    return {
        label: dict(zip(("strict", "tie"), demonstrated_ranking(arrays[name], demonstrated), strict=True))
        for label, name in (("ocr-irl", "reward"), *((c, f"controls/{c}") for c in labels))
    }


def coverage_info(features: np.ndarray | None, demonstrated_states: np.ndarray) -> dict:
    """How much of the state space the demonstrations visited and, with state features, how far
    (in feature units) the others lie from the nearest demonstrated state (the median)."""
    far = (
        float(np.median(nearest_distance(features, demonstrated_states)[~demonstrated_states]))
        if features is not None and (~demonstrated_states).any()
        else None
    )
    return {
        "demonstrated_states": int(demonstrated_states.sum()),
        "states": len(demonstrated_states),
        "median_distance_undemonstrated": far,
    }


def extend_imported_tabular(
    art: Any,
    *,
    fill: str,
    share: float | None,
    completion: str = "none",
    env_id: str | None = None,
) -> tuple[Arrays, dict]:
    """The recovered reward and its controls over every (s, a) of imported tabular data, support-
    aware (stages.method.support): the share test drops the noisy expert's rare actions from the
    points (`share`, default 1/|A|; 0 keeps every visited pair; --fill min only), the option
    tables are filled and merged as in four rooms (`extend_tables`: the support indicator and
    -R alike), every merged table is placed against the absorbing value as the demonstrations
    show termination (`termination_scaled`), the rows of undemonstrated states are the fitted
    expert's log-probability placed below the support (`expert_rows`, the same for every
    reward), and the expert's own log-probability joins the controls. With `completion`
    "optimal-value" each merged table R becomes Q*_R - V*_R on the model of the toy-text
    environment `env_id` (`optimal_value_completion`: the same optimal policies, dense
    guidance). "reward_option" keeps the filled option tables before all of this; "support" (S, A)
    the merged pairs the placement put in the support's band; "ends" (S,) the absorbing states
    the demonstrations ended in (`demonstrated_ends`: none for an expert that avoids
    termination), whose complement costs a learner an undemonstrated ending
    (`TabularReward.terminal_value`); a completed table holds that cost already (folded in
    before the completion, on the model) and keeps no "ends"."""
    d = art["demos"].info["domain"]
    S, A = d["n_states"], d["n_actions"]
    phase1 = art["phase1"].arrays
    K = art["phase1"].info["policy"]["n_options"]
    demos = demos_from(art["demos"].arrays)
    share = (1.0 / A if share is None else share) if fill == "min" else 0.0
    counts = demonstrated_counts(
        demos.option, demos.state, demos.action, n_options=K, n_states=S, n_actions=A
    )
    support = share_support(counts, share)
    keep = support[phase1["points/option"], phase1["points/state"], phase1["points/action"]]
    kept = {name: phase1[name][keep] for name in ("points/option", "points/state", "points/action")}
    arrays, info = extend_tables(
        TabularSpace(S, A),
        kept | {"pi_omega_table": phase1["pi_omega_table"]},
        art["select"]["reward"][keep],
        n_options=K,
        fill=fill,
        k=1,  # the kernel fill's settings: unused, imported tabular data have no kernel fill
        sigma_s=1.0,
        sigma_a=1.0,
    )
    on_support, demonstrated_states = support.any(axis=0), counts.sum(axis=(0, 2)) > 0
    pi_hat, log_pi = fitted_expert_tables(art["demos"])
    relation = expert_termination(demos.absorbed)
    unseen = expert_rows(log_pi, demonstrated_states)  # nan at the demonstrated states
    for name in ("reward", *(f"controls/{c}" for c in info["controls"])):
        placed = termination_scaled(arrays[name], on_support, relation)
        arrays[name] = np.where(demonstrated_states[:, None], placed, unseen)
    arrays["controls/log-likelihood"] = termination_scaled(log_pi, pi_hat >= 1.0 / A - 1e-12, relation)
    arrays["support"] = on_support & demonstrated_states[:, None]  # the merged pairs in the band
    ends = demonstrated_ends(demos.final_state, demos.absorbed, relation, S)
    arrays["ends"] = ends
    info["controls"] = [*info["controls"], "log-likelihood"]
    if completion == "optimal-value":
        # the undemonstrated endings' cost folded in first (the expected value of a step's
        # ending, exact on the model), so the completed table holds it and no ends are kept
        del arrays["ends"]
        P, terminal = env_model(env_id, S, A)
        ending = d["gamma"] * P[:, :, terminal] @ terminal_values(ends, d["gamma"])[terminal]
        for name in ("reward", *(f"controls/{c}" for c in info["controls"])):
            arrays[name] = optimal_value_completion(
                arrays[name] + ending, P, gamma=d["gamma"], terminal=terminal
            )
    demonstrated = np.zeros((S, A), dtype=bool)
    demonstrated[kept["points/state"], kept["points/action"]] = True
    features = art["demos"]["state_features"] if "state_features" in art["demos"].arrays else None
    info |= {
        "completion": completion,
        "ranking": ranking_info(arrays, info["controls"], demonstrated),
        "support_share": float(share),
        "support_pairs": {"visited": int((counts > 0).sum()), "kept": int(support.sum())},
        "generalised": "the fitted expert's log-probability (state features) at undemonstrated states"
        if features is not None
        else "none: the tabular fit is uniform at undemonstrated states, their rows the fill",
        "coverage": coverage_info(features, demonstrated_states),
        "termination": termination_info(demos.absorbed)
        | {
            "undemonstrated_end": UNDEMONSTRATED_END,
            "ends": int(ends.sum()),
        },
        "training": AS_PLACED,
    }
    return arrays, info


AS_PLACED = "as placed"  # /extend info "training": evaluate trains on the tables as they are


def trained_as_placed(extend_info: dict) -> bool:
    """Whether evaluate trains on an /extend group's tables as they are (placed against the
    absorbing value, `termination_scaled`) rather than rescaled onto [-1, 0]: said by its
    "training" (files of 0.2.0: by the termination record they carry)."""
    return extend_info.get("training", AS_PLACED if "termination" in extend_info else None) == AS_PLACED


def placed_support(table: np.ndarray, relation: str, margin: float) -> np.ndarray:
    """(S, A) bool: the entries of a table placed against the absorbing value
    (`stages.method.support.termination_scaled`: the support in [-2m, -m] for a seeker, [m, 2m]
    for an avoider, everything else in [-1, -3m]) that lie in the support's band: above the
    midpoint between the band's lower end and -3m, the rest's upper end. margin: m."""
    low = margin if relation == "avoids" else -2.0 * margin
    return table > 0.5 * (low - 3.0 * margin)


class TabularDomain(Domain):
    name = "tabular"
    title = "imported tabular demonstrations"
    tabular = True
    extend_defaults = ExtendDefaults("min", 4, 1.0, 1.0)  # k, sigma: recorded, unused (no kernel fill)
    kernel_settings = False
    fills = ("min", "zero")
    completions = ("none", "optimal-value")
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
            ("episode ends", episode_ends_line(info["source"])),
            (
                "expert",
                f"Boltzmann, fitted by maximum likelihood ({info['expert']['fitted']['features']} features)",
            ),
            *([("expert fit", method_summary(info["expert"]["fit"]))] if "fit" in info["expert"] else []),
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

    def no_feature_hint(self, info: dict) -> str:
        return (
            "A tabular policy class pins every point of a near-deterministic expert; try state features "
            "(demos import --state-features, then --policy-features given) or a larger --rank-tol."
        )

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

    def check_completion_env(self, completion: str, env: str | None) -> None:
        if completion == "optimal-value" and env is None:
            raise ValueError(
                "--complete optimal-value needs the model: name the toy-text environment with --env ID"
            )
        if env is not None and completion == "none":
            raise ValueError("--env is the model of --complete optimal-value; add it, or drop --env")

    def check_extend(
        self, *, fill: str, completion: str, support_radius: float | None, support_share: float | None
    ) -> None:
        super().check_extend(fill=fill, completion=completion, support_radius=None, support_share=None)
        if support_radius is not None:
            raise ValueError("--support-radius: tabular states have no distance; the share test applies")
        if support_share is not None and fill != "min":
            raise ValueError("--support-share is the support test of --fill min")

    def extend(self, art: Any, **options: Any) -> tuple[Arrays, dict]:
        return extend_imported_tabular(
            art,
            fill=options["fill"],
            share=options.get("support_share"),
            completion=options.get("completion", "none"),
            env_id=options.get("env"),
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
        tables = training_tables(art["extend"])
        ends = art["extend"]["ends"] if "ends" in art["extend"].arrays else None
        arrays, info = env_evaluation(
            p["env"],
            tables,
            config,
            seed=seed,
            progress=progress,
            rescale=not trained_as_placed(art["extend"].info),
            ends=None if ends is None else {label: ends for label, _ in tables},
        )
        demos, d = demos_from(art["demos"].arrays), art["demos"].info
        epic = env_epic(p["env"], tables, demos, gamma=d["domain"]["gamma"])
        diagnostics = env_diagnostics(p["env"], art, tables, gamma=d["domain"]["gamma"], ends=ends)
        references = tabular_references(
            p["env"],
            demos,
            fitted_expert_tables(art["demos"])[0],
            episodes=REFERENCE_EPISODES,
            max_steps=p["max_steps"],
            has_rewards=import_has_rewards(art["demos"]),
            rng=np.random.default_rng([seed, REFERENCE_STREAM]),
        )
        info |= reference_scores(arrays["returns"], arrays["terminated"], info["labels"], references)
        return arrays, info | ({"epic": epic} if epic is not None else {}) | diagnostics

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
