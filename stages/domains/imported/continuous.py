"""Your own demonstrations with continuous states (float vectors) and discrete actions.

Imported by `ocrirl demos import` (an .npz with states (T, d), or a Minari dataset with a Box
observation space). The state box is the data's (or the file's `state_bounds` (d, 2)); every
state is scaled per dimension to [-1, 1] in it. The expert's parametrisation, fitted to the
demonstrations by L2-regularised maximum likelihood when they are imported: intra-option
Boltzmann policies and sigmoid terminations linear in Gaussian RBF features of the scaled state
(a uniform grid of `rbf_per_dim`^d centres and a constant), and a Boltzmann policy over options
linear in the same features. As in car on the hill (SPEC sections 2, 6), every step is its own
point, Pi and PiOmega are k-nearest-neighbour means, and `extend` is the kernel k-NN model with
the support test; the action coordinate is the action's index over a tiny sigma_A, so a query
takes its values from demonstrations of its own action only.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from scipy.special import softmax

from stages.common.errors import UserError
from stages.domains.base import (
    Arrays,
    Domain,
    EvaluateOptions,
    ExtendDefaults,
    Figure,
    Progress,
    control_labelled,
    episode_ends_line,
    import_has_rewards,
    require_env,
)
from stages.domains.imported.continuous_env import check_box_env, env_dqn_evaluation, env_fqi_evaluation
from stages.learners.rollouts import Demonstrations, demos_from
from stages.method.expert import termination_events
from stages.method.extend_stage import extend_kernel, kernel_reward_models, reward_on_grid
from stages.method.fit import METHOD, maximise_likelihood, method_summary
from stages.method.phase1_stage import phase1_samples
from stages.method.policies import LinearBoltzmann, LinearSigmoid, grid_rbf_features
from stages.method.support import expert_termination, placed_point_values, termination_info

RBF_PER_DIM = 5  # the most centres per dimension a default grid takes
DEFAULT_FEATURES = 1024  # a default grid has at most this many centres (at least 2 per dimension)


def default_rbf_per_dim(state_dim: int) -> int:
    """Centres per dimension of the default RBF grid for d-dimensional states: the most, up to
    RBF_PER_DIM, whose grid of n^d centres stays within DEFAULT_FEATURES, and at least 2 (5 for
    d <= 4, 4 for d = 5, 3 for d = 6, 2 beyond: Acrobot's 6-d observations get 3^6 = 729)."""
    n = RBF_PER_DIM
    while n > 2 and n**state_dim > DEFAULT_FEATURES:
        n -= 1
    return n


RBF_WIDTH = 0.5  # in scaled units, as car on the hill's
MAX_FEATURES = 4096  # rbf_per_dim ** d above this is refused: choose fewer centres per dimension


def scale_states(states: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """(n, d) states mapped per dimension onto [-1, 1] by the box bounds (d, 2)."""
    low, high = bounds[:, 0], bounds[:, 1]
    return 2.0 * (np.asarray(states, float) - low) / (high - low) - 1.0


def state_features(states: np.ndarray, bounds: np.ndarray, rbf_per_dim: int, rbf_width: float) -> np.ndarray:
    """(n, rbf_per_dim^d + 1) Gaussian RBF features of the scaled states and a constant."""
    return grid_rbf_features(scale_states(states, bounds), rbf_per_dim, rbf_width)


def by_sample(demos: Demonstrations) -> Demonstrations:
    """The demonstrations with each step's state replaced by its sample index (the feature
    tables have one row per sample)."""
    return replace(demos, state=np.arange(len(demos.action)))


def fit_continuous_expert(
    demos: Demonstrations, features: np.ndarray, *, n_options: int, n_actions: int, l2: float
) -> Arrays:
    """The fitted expert: expert/theta (K, f, A), expert/vartheta (K, f), expert/omega (f, K)
    (the policy over options, linear in the features, fitted on the steps where an option was
    chosen) and expert/pi_omega (T, K) at every sample."""
    return fitted_continuous_expert(demos, features, n_options=n_options, n_actions=n_actions, l2=l2)[0]


def fitted_continuous_expert(
    demos: Demonstrations, features: np.ndarray, *, n_options: int, n_actions: int, l2: float
) -> tuple[Arrays, dict]:
    """`fit_continuous_expert`'s arrays and the fits' record for info: the optimiser and its
    tolerance (`stages.method.fit.METHOD`) and each fit's Newton steps and final gradient norm."""
    d = by_sample(demos)
    idx, f = d.state, features.shape[1]
    policy = LinearBoltzmann(features, n_options, n_actions, 1.0)
    theta = maximise_likelihood(policy, d.option, idx, d.action, l2=l2)
    _, _, w_prev, s_ev, b_ev = termination_events(d)
    vartheta = maximise_likelihood(LinearSigmoid(features, n_options), w_prev, s_ev, b_ev, l2=l2)
    over = LinearBoltzmann(features, 1, n_options, 1.0)
    chosen = d.termination.astype(bool)
    omega = maximise_likelihood(
        over, np.zeros(int(chosen.sum()), np.int64), idx[chosen], d.option[chosen], l2=l2
    )
    arrays = {
        "expert/theta": theta.params.reshape(n_options, f, n_actions),
        "expert/vartheta": vartheta.params.reshape(n_options, f),
        "expert/omega": omega.params.reshape(f, n_options),
        # over.probs at every sample, as one (T, f) x (f, K) product
        "expert/pi_omega": softmax(np.asarray(features, float) @ omega.params.reshape(f, n_options), axis=1),
    }
    fits = {"policy": theta.info(), "termination": vartheta.info(), "policy_over_options": omega.info()}
    return arrays, METHOD | {"fits": fits}


def imported_continuous_demos(
    demos: Demonstrations,
    *,
    n_actions: int,
    bounds: np.ndarray,
    gamma: float,
    l2: float,
    rbf_per_dim: int,
    rbf_width: float,
    source: dict,
) -> tuple[Arrays, dict]:
    """The /demos group of imported continuous-state demonstrations and the fitted expert."""
    d = demos.state.shape[1]
    if rbf_per_dim**d > MAX_FEATURES:
        raise UserError(
            f"--rbf-per-dim {rbf_per_dim} gives {rbf_per_dim**d:,} RBF centres in {d} dimensions (at most "
            f"{MAX_FEATURES:,}): choose fewer centres per dimension"
        )
    n_options = int(demos.option.max()) + 1
    features = state_features(demos.state, bounds, rbf_per_dim, rbf_width)
    expert, fit = fitted_continuous_expert(demos, features, n_options=n_options, n_actions=n_actions, l2=l2)
    arrays = demos.as_arrays() | expert
    arrays["state_bounds"] = np.asarray(bounds, float)
    info = {
        "domain": {
            "name": "continuous",
            "gamma": gamma,
            "state_dim": d,
            "n_actions": n_actions,
            "actions": list(range(n_actions)),
        },
        "expert": {
            "policy": "linear-boltzmann",
            "termination": "linear-sigmoid",
            "policy_over_options": "linear-boltzmann",
            "temperature": 1.0,
            "rbf_per_dim": rbf_per_dim,
            "rbf_width": rbf_width,
            "l2": l2,
            "n_options": n_options,
            "fit": fit,
        },
        "terminations_recorded": bool(source.get("option_labels")),
        "noise": 0.0,
        "source": source,
        "n_trajectories": demos.n_trajectories,
        "n_steps": int(len(demos.action)),
        "mean_length": float(demos.lengths.mean()),
        "absorbed": int(demos.absorbed.sum()),
        "steps_per_option": np.bincount(demos.option, minlength=n_options).tolist(),
        "state_box": np.asarray(bounds, float).tolist(),  # (d, 2) low and high, as /demos/state_bounds
    }
    return arrays, info


def rbf_grid_line(rbf_per_dim: int, rbf_width: float, state_dim: int, chosen_by: str | None) -> str:
    """The expert's RBF grid in one line: centres per dimension, their number, the width, and
    why that many: the default's budget (at most DEFAULT_FEATURES centres, so fewer than
    RBF_PER_DIM per dimension from 5-d on) or --rbf-per-dim."""
    grid = f"{rbf_per_dim} per dimension: {rbf_per_dim}^{state_dim} = {rbf_per_dim**state_dim:,} centres"
    line = f"{grid} and a constant, width {rbf_width:g} (scaled units)"
    if chosen_by == "--rbf-per-dim":
        return line + ", as --rbf-per-dim says"
    if chosen_by == "default" and rbf_per_dim < RBF_PER_DIM:
        return (
            line + f"; fewer than {RBF_PER_DIM} per dimension, as {RBF_PER_DIM}^{state_dim} = "
            f"{RBF_PER_DIM**state_dim:,} exceeds the default's {DEFAULT_FEATURES:,} (--rbf-per-dim to choose)"
        )
    return line


def state_box_line(box: list[list[float]], told_by: str | None, shown: int = 4) -> str:
    """The state box in one line: [low, high] of the first `shown` dimensions (and how many
    more), and where it came from."""
    sides = " x ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in box[:shown])
    more = f" x ... ({len(box) - shown} more)" if len(box) > shown else ""
    return sides + more + (f" ({told_by})" if told_by else "")


def phase1_imported_continuous(
    demos: Demonstrations,
    arrays: Arrays,
    info: dict,
    *,
    rank_tol: float,
    knn: int,
    max_bytes: float,
    path: str,
) -> tuple[Arrays, dict]:
    """Points (every sample), k-NN aggregation and the Q-feature basis Phi for the imported
    expert (linear Boltzmann policies, sigmoid terminations, in the stored RBF recipe;
    `phase1_samples`)."""
    e, gamma = info["expert"], info["domain"]["gamma"]
    bounds = arrays["state_bounds"]
    features = state_features(demos.state, bounds, e["rbf_per_dim"], e["rbf_width"])
    K, A = e["n_options"], info["domain"]["n_actions"]
    out, shared, n_features = phase1_samples(
        demos,
        demos.action.astype(np.int64),
        scale_states(demos.state, bounds),
        lambda: LinearBoltzmann(features, K, A, 1.0),
        lambda: LinearSigmoid(features, K),
        arrays["expert/theta"].ravel(),
        arrays["expert/vartheta"].ravel(),
        arrays["expert/pi_omega"],
        n_options=K,
        gamma=gamma,
        knn=knn,
        basis={"rank_tol": rank_tol, "path": path, "max_bytes": max_bytes},
        policy_features=features,
    )
    out_info = {
        "expert_source": "demos/expert",
        "policy": {
            "kind": "linear-boltzmann",
            "temperature": 1.0,
            "n_options": K,
            "n_actions": A,
            "n_features": n_features,
        },
        "termination": {"kind": "linear-sigmoid", "n_features": n_features},
        **shared,
    }
    return out, out_info


class ContinuousDomain(Domain):
    learners = ("default", "dqn")
    name = "continuous"
    title = "imported continuous-state demonstrations"
    tabular = False
    extend_defaults = ExtendDefaults("min", 10, 0.05, 1e-3)
    fills = ("min", "knn")
    support_test = True

    def demos_summary(self, info: dict) -> tuple[str, list[tuple[str, Any]]]:
        d, src, e = info["domain"], info["source"], info["expert"]
        labels = "from the data" if src.get("option_labels") else "none: one option (the CR-IRL case)"
        return f"demos import ({src['format']})", [
            ("trajectories", info["n_trajectories"]),
            ("steps", info["n_steps"]),
            ("state dimension / actions", f"{d['state_dim']} / {d['n_actions']}"),
            ("options", f"{e['n_options']} ({labels})"),
            ("steps per option", info["steps_per_option"]),
            ("episode ends", episode_ends_line(info["source"])),
            ("expert", f"Boltzmann, linear in {e['rbf_per_dim']}^{d['state_dim']} RBF features, fitted"),
            (
                "RBF grid",
                rbf_grid_line(e["rbf_per_dim"], e["rbf_width"], d["state_dim"], src.get("rbf_grid")),
            ),
            *(
                [("state box", state_box_line(info["state_box"], src.get("state_box")))]
                if "state_box" in info
                else []
            ),
            *([("expert fit", method_summary(e["fit"]))] if "fit" in e else []),
        ]

    def phase1_choices(
        self, fit_expert: bool | None, policy_features: str | None, demos: Any
    ) -> tuple[bool, str]:
        if fit_expert:
            raise ValueError("--fit-expert: the expert of imported data was fitted by `demos import` already")
        if policy_features not in (None, "rbf"):
            raise ValueError(f"--policy-features {policy_features}: continuous states use rbf")
        return False, "rbf"

    def no_feature_hint(self, info: dict) -> str:
        return (
            f"The policy class has {info['n_theta']:,} parameters for {info['n_points']:,} points; try fewer "
            "RBF centres per dimension (demos import --rbf-per-dim), more demonstrations or a larger "
            "--rank-tol."
        )

    def phase1(self, demos: Any, *, features: str, fit_expert: bool, **options: Any) -> tuple[Arrays, dict]:
        return phase1_imported_continuous(
            demos_from(demos.arrays),
            demos.arrays,
            demos.info,
            rank_tol=options["rank_tol"],
            knn=options["knn"],
            max_bytes=options["max_bytes"],
            path=options["path"],
        )

    def check_extend(
        self, *, fill: str, completion: str, support_radius: float | None, support_share: float | None
    ) -> None:
        if completion != "none":
            raise ValueError("--complete: optimal-value needs a known tabular model")
        super().check_extend(
            fill=fill, completion=completion, support_radius=support_radius, support_share=support_share
        )

    def extend(self, art: Any, **options: Any) -> tuple[Arrays, dict]:
        demos, bounds = art["demos"], art["demos"]["state_bounds"]
        A = demos.info["domain"]["n_actions"]
        steps = demos_from(demos.arrays)
        relation = expert_termination(steps.absorbed)
        ends = steps.final_state[steps.absorbed.astype(bool)]
        arrays, info = extend_kernel(
            steps,
            art["select"]["reward"],
            k=options["k"],
            sigma_s=options["sigma_s"],
            sigma_a=options["sigma_a"],
            fill=options["fill"],
            support_radius=options["support_radius"],
            support_share=options["support_share"],
            state_scale=(bounds[:, 1] - bounds[:, 0]) / 2.0,
            action_scale=1.0,
            actions=np.arange(A, dtype=float),
            state_bounds=bounds,
            # an avoider's few falls are not its goal: every absorbing arrival is off its support
            terminal_states=ends if relation == "seeks" else ends[:0],
        )
        for key in ("values", *(f"controls/{c}" for c in info["controls"])):
            arrays[key] = placed_point_values(arrays[key], relation)
        info["termination"] = termination_info(steps.absorbed)
        return arrays, info

    def reward_models(self, extend: Any) -> dict[str, Any]:
        space = {"actions": extend.info["actions"], "bounds": extend.info["state_bounds"]}  # recorded
        return kernel_reward_models(extend.arrays, extend.info, **space)

    has_figures = True

    def evaluate_params(self, options: EvaluateOptions) -> dict[str, Any]:
        require_env(options, "box observations, discrete actions")
        return {
            "env": options.env,
            "runs": options.runs or 3,
            "iterations": options.iterations,
            "samples": options.samples,
            "rollouts": options.rollouts,
            "max_steps": options.max_steps,
            "n_jobs": options.jobs,
            "fqi": options.fqi,
            "learner": options.learner,
            "steps": options.steps if options.learner == "dqn" else None,
        }

    def check_evaluation(self, art: Any, options: EvaluateOptions) -> None:
        d = art["demos"].info["domain"]
        check_box_env(options.env, d["state_dim"], d["n_actions"])
        if options.learner == "dqn":
            from stages.learners.dqn import require_sb3

            try:
                require_sb3()
            except ImportError as e:
                raise UserError(str(e)) from None

    def evaluate(
        self, art: Any, options: EvaluateOptions, *, seed: int, progress: Progress
    ) -> tuple[Arrays, dict]:
        p = self.evaluate_params(options)
        common = {
            "gamma": art["demos"].info["domain"]["gamma"],
            "runs": p["runs"],
            "rollouts": p["rollouts"],
            "max_steps": p["max_steps"],
            "seed": seed,
            "progress": progress,
            "has_rewards": import_has_rewards(art["demos"]),
        }
        data = (
            p["env"],
            demos_from(art["demos"].arrays),
            control_labelled(self.reward_models(art["extend"])),
        )
        if p["learner"] == "dqn":
            return env_dqn_evaluation(
                *data, steps=p["steps"], checkpoints=p["iterations"], n_jobs=p["n_jobs"], **common
            )
        learner = {
            "iterations": p["iterations"],
            "samples": p["samples"],
            "n_jobs": p["n_jobs"],
            "fqi": p["fqi"],
        }
        return env_fqi_evaluation(*data, **learner, **common)

    def check_reward_figure(self, art: Any) -> None:
        d = art["demos"].info["domain"]["state_dim"]
        if d != 2:
            raise UserError(f"--plot draws the reward over a plane of 2-d states; these have {d} dimensions")

    def reward_figure(self, art: Any) -> Figure:
        g = art["extend"]
        bounds, actions = np.asarray(g.info["state_bounds"]), np.asarray(g.info["actions"])
        x, y, values = reward_on_grid(self.reward_models(g)["ocr-irl"], bounds=bounds, actions=actions)
        return Figure(
            "car_reward",
            {
                "grid_p": x,
                "grid_v": y,
                "values": values,
                "actions": actions,
                "demos": (g["support_states"], g["support_actions"]),
                "axis_labels": ("state[0]", "state[1]"),
            },
        )

    def evaluation_figure(self, art: Any, options: EvaluateOptions) -> Figure:
        g = art["evaluate"]
        return Figure(
            "learning_curves",
            {
                "mean": g["mean"],
                "std": g["std"],
                "labels": g.info["labels"],
                "runs": g.params["runs"],
                "title": f"{g.params['env']}: FQI, {g.params['runs']} runs",
                "ylabel": "greedy policy's return under the environment's reward",
                "xlabel": "FQI iteration",
            },
        )


CONTINUOUS = ContinuousDomain()
