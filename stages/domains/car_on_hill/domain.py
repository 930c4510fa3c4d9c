"""Car on the hill (Ernst, Geurts & Wehenkel 2005) with two hand-made options: continuous states,
k-NN aggregation in Phase 1, a kernel k-NN reward model with a support test, learnt by FQI."""

from __future__ import annotations

from typing import Any

from stages.common.errors import UserError
from stages.domains.base import (
    Arrays,
    Domain,
    EvaluateOptions,
    ExtendDefaults,
    Figure,
    Progress,
    control_labelled,
)
from stages.domains.car_on_hill.demos import state_rbf_features
from stages.domains.car_on_hill.dynamics import ACTIONS, BOUNDS
from stages.domains.car_on_hill.evaluate import evaluate_car
from stages.domains.car_on_hill.stages import extend_car, phase1_continuous
from stages.learners.rollouts import demos_from
from stages.method.extend import RewardModel
from stages.method.extend_stage import kernel_reward_models, reward_on_grid
from stages.method.select_stage import FEATURE_RECIPES


class CarOnHillDomain(Domain):
    name = "car-on-hill"
    title = "car on the hill"
    tabular = False
    extend_defaults = ExtendDefaults("min", 10, 0.05, 0.25)
    fills = ("min", "knn")
    support_test = True
    has_figures = True

    def demos_summary(self, info: dict) -> tuple[str, list[tuple[str, Any]]]:
        return f"demos car-on-hill (noise {info['noise']:g})", [
            ("trajectories", info["n_trajectories"]),
            ("steps", info["n_steps"]),
            ("steps per option", info["steps_per_option"]),
            ("mean length", info["mean_length"]),
            ("reached the top", info["reached_top"]),
            ("experts", info["experts"]["source"]),
        ]

    def phase1_choices(
        self, fit_expert: bool | None, policy_features: str | None, demos: Any
    ) -> tuple[bool, str]:
        if fit_expert is None:
            fit_expert = policy_features is not None
        features = policy_features or "rbf"
        if features != "rbf":
            raise ValueError(f"--policy-features {features} does not apply to {self.name}")
        return fit_expert, features

    def no_feature_hint(self, info: dict) -> str:
        return (
            f"The policy class has {info['n_theta']:,} parameters for {info['n_points']:,} points; try fewer "
            "RBF centres per dimension (demos car-on-hill --rbf-per-dim), more demonstrations or a "
            "larger --rank-tol."
        )

    def phase1(self, demos: Any, *, features: str, fit_expert: bool, **options: Any) -> tuple[Arrays, dict]:
        return phase1_continuous(
            demos_from(demos.arrays),
            demos.arrays,
            demos.info,
            rank_tol=options["rank_tol"],
            fit_expert=fit_expert,
            knn=options["knn"],
            max_bytes=options["max_bytes"],
            path=options["path"],
        )

    def check_extend(
        self, *, fill: str, completion: str, support_radius: float | None, support_share: float | None
    ) -> None:
        if fill not in self.fills:
            raise ValueError(
                "--fill: car on the hill extends by kernel k-NN, with off-support pairs below every "
                "demonstrated value (min) or without a support test (knn)"
            )
        if completion != "none":
            raise ValueError("--complete: optimal-value needs a known tabular model (four rooms)")
        super().check_extend(
            fill=fill, completion=completion, support_radius=support_radius, support_share=support_share
        )

    def extend(self, art: Any, **options: Any) -> tuple[Arrays, dict]:
        return extend_car(
            demos_from(art["demos"].arrays),
            art["select"]["reward"],
            k=options["k"],
            sigma_s=options["sigma_s"],
            sigma_a=options["sigma_a"],
            fill=options["fill"],
            support_radius=options["support_radius"],
            support_share=options["support_share"],
        )

    def reward_models(self, extend: Any) -> dict[str, RewardModel]:
        return kernel_reward_models(extend.arrays, extend.info, actions=ACTIONS, bounds=BOUNDS)

    def reward_figure(self, art: Any) -> Figure:
        g = art["extend"]
        p, v, values = reward_on_grid(self.reward_models(g)["ocr-irl"], bounds=BOUNDS, actions=ACTIONS)
        return Figure(
            "car_reward",
            {
                "grid_p": p,
                "grid_v": v,
                "values": values,
                "actions": ACTIONS,
                "demos": (g["support_states"], g["support_actions"]),
            },
        )

    def evaluate_params(self, options: EvaluateOptions) -> dict[str, Any]:
        if options.env is not None:
            raise UserError("--env trains on a gymnasium environment: it applies to imported demonstrations")
        if options.compare or options.transfer:
            raise UserError(
                "--compare and --transfer are four-rooms experiments; car on the hill compares the "
                "original reward, the recovered one, its controls, the expert and BC"
            )
        return {
            "runs": options.runs or 10,
            "iterations": options.iterations,
            "samples": options.samples,
            "grid": options.grid,
            "n_jobs": options.jobs,
            "fqi": options.fqi,
        }

    def evaluate(
        self, art: Any, options: EvaluateOptions, *, seed: int, progress: Progress
    ) -> tuple[Arrays, dict]:
        p = self.evaluate_params(options)
        return evaluate_car(
            art["demos"].arrays,
            art["demos"].info,
            control_labelled(self.reward_models(art["extend"])),
            runs=p["runs"],
            iterations=p["iterations"],
            samples=p["samples"],
            grid=p["grid"],
            n_jobs=p["n_jobs"],
            cluster=options.cluster,
            seed=seed,
            progress=progress,
            fqi=p["fqi"],
        )

    def evaluation_figure(self, art: Any, options: EvaluateOptions) -> Figure:
        return Figure(
            "car_returns", {"groups": [art["evaluate"]], "titles": [f"noise {art['demos'].info['noise']:g}"]}
        )


CAR_ON_HILL = CarOnHillDomain()


# Phase 1 records car's feature table as its RBF recipe (the table, one row per sample, is large):
# select rebuilds it at the demonstrations' states
FEATURE_RECIPES["rbf"] = lambda states, recipe: state_rbf_features(
    states, recipe["rbf_per_dim"], recipe["rbf_width"]
)
