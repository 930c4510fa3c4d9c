"""Four rooms (Sutton, Precup & Singh 1999) with option-critic options: a tabular domain whose
model is known, so its reward can be completed by its optimal value and learnt by SARSA."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from stages.common.errors import UserError
from stages.domains.base import (
    Arrays,
    Domain,
    EvaluateOptions,
    ExtendDefaults,
    Figure,
    Progress,
    tabular_reward_models,
    training_tables,
)
from stages.domains.four_rooms.baselines import bc_policy
from stages.domains.four_rooms.stages import env_from_demos, evaluate_four_rooms, expert_from_demos
from stages.domains.four_rooms.world import MOVES, wall_grid
from stages.learners.rollouts import demos_from
from stages.learners.sarsa import SarsaConfig
from stages.method.extend_stage import extend_tables
from stages.method.phase1_stage import phase1_tabular


class FourRoomsDomain(Domain):
    name = "four-rooms"
    title = "four rooms"
    tabular = True
    extend_defaults = ExtendDefaults("min", 4, 1.0, 1.0)
    fills = ("min", "zero", "knn")
    completions = ("none", "optimal-value")
    has_baselines = True
    has_figures = True

    def demos_summary(self, info: dict) -> tuple[str, list[tuple[str, Any]]]:
        return "demos four-rooms", [
            ("trajectories", info["n_trajectories"]),
            ("steps", info["n_steps"]),
            ("mean length", info["mean_length"]),
            ("reached goal", info["absorbed"]),
            ("options", info["options"]["source"]),
        ]

    def phase1_choices(
        self, fit_expert: bool | None, policy_features: str | None, demos: Any
    ) -> tuple[bool, str]:
        if fit_expert is None:  # the defaults of `ocrirl run` (docs/choices.md, Phase 1)
            fit_expert = True
        features = policy_features or ("rooms-xy" if fit_expert else "tabular")
        if features not in ("tabular", "rooms", "rooms-xy"):
            raise ValueError(f"--policy-features {features} does not apply to {self.name}")
        return fit_expert, features

    def phase1(self, demos: Any, *, features: str, fit_expert: bool, **options: Any) -> tuple[Arrays, dict]:
        env = env_from_demos(demos.info)
        return phase1_tabular(
            demos_from(demos.arrays),
            expert_from_demos(demos.arrays, demos.info),
            gamma=env.gamma,
            policy_features=env.state_features(features) if fit_expert else None,
            rank_tol=options["rank_tol"],
            l2=options["l2"],
            max_bytes=options["max_bytes"],
            path=options["path"],
        )

    def extend(self, art: Any, **options: Any) -> tuple[Arrays, dict]:
        return extend_tables(
            env_from_demos(art["demos"].info),
            art["phase1"].arrays,
            art["select"]["reward"],
            n_options=art["phase1"].info["policy"]["n_options"],
            fill=options["fill"],
            k=options["k"],
            sigma_s=options["sigma_s"],
            sigma_a=options["sigma_a"],
            completion=options["completion"],
        )

    def reward_models(self, extend: Any) -> dict[str, Any]:
        return tabular_reward_models(extend)

    def reward_figure(self, art: Any) -> Figure:
        g, env = art["extend"], env_from_demos(art["demos"].info)
        return Figure(
            "four_rooms_reward",
            {
                "reward": g["reward"],
                "reward_option": g["reward_option"],
                "cells": env.cells,
                "walls": wall_grid(),
                "moves": MOVES,
                "visited": g["visited"],
                "goal": env.goal_state,
            },
        )

    def evaluate_params(self, options: EvaluateOptions) -> dict[str, Any]:
        if options.env is not None:
            raise UserError("--env trains on a gymnasium environment: it applies to imported demonstrations")
        return {
            "runs": options.runs or 20,
            "episodes": options.episodes,
            "alpha": options.alpha,
            "temperature": options.temperature,
            "gamma": options.gamma,
            "max_steps": options.max_steps,
            "compare": list(options.compare),
            "transfer": options.transfer,
            "mix": (options.mix or [0.2, 0.5, 0.8]) if options.transfer else [],
        }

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
        env = env_from_demos(art["demos"].info)
        rewards = training_tables(art["extend"])
        for path, other in zip(options.compare, options.others, strict=True):
            label = other["extend"].params.get("source", "ocr-irl")
            if label in [lab for lab, _ in rewards]:
                label = f"{label} ({Path(path).stem})"
            rewards.append((label, other["extend"]["reward"]))
        bc = bc_policy(demos_from(art["demos"].arrays), env)
        return evaluate_four_rooms(
            env,
            rewards,
            config,
            seed=seed,
            bc=bc,
            transfer_alphas=p["mix"] if options.transfer else None,
            jobs=options.jobs,
            cluster=options.cluster,
            progress=progress,
        )

    def evaluation_figure(self, art: Any, options: EvaluateOptions) -> Figure:
        g, runs = art["evaluate"], art["evaluate"].params["runs"]
        task = "transfer" if options.transfer else "original task"
        return Figure(
            "learning_curves",
            {
                "mean": g["mean"],
                "std": g["std"],
                "labels": g.info["labels"],
                "runs": runs,
                "title": f"four rooms, {task}: SARSA, {runs} runs",
                "reference": ("BC", g.info["bc_mean_return"]) if "bc_mean_return" in g.info else None,
            },
        )


FOUR_ROOMS = FourRoomsDomain()
