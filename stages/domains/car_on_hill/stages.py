"""The car-on-the-hill pipeline: one function per stage, arrays in, (arrays, info) out.

Continuous domain (SPEC sections 2, 6 and 7): every demonstration step is its own point, the
parametrisations' "state" index is the sample number (their feature table holds the RBF features
of every sample), Pi and PiOmega are k-nearest-neighbour means, and the reward is carried to new
(s, a) by the kernel k-NN model of `/extend`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from stages.common.arrays import Arrays
from stages.domains.car_on_hill import dynamics as car
from stages.domains.car_on_hill.demos import (
    GaussianExpertSpec,
    car_demonstrations,
    expert_features,
    fit_gaussian_expert,
)
from stages.domains.car_on_hill.experts import OptionExperts, learn_experts
from stages.learners.rollouts import Demonstrations
from stages.method.extend_stage import extend_kernel
from stages.method.phase1_stage import phase1_samples
from stages.method.policies import LinearGaussian, LinearSigmoid, uniform_grid

N_OPTIONS = 2
STATE_SCALE = np.array([1.0, 3.0])  # per-dimension scaling of (p, v) to [-1, 1]
ACTION_SCALE = 4.0


def spec_from_info(info: dict) -> GaussianExpertSpec:
    e = info["expert"]
    return GaussianExpertSpec(
        rbf_per_dim=e["rbf_per_dim"],
        rbf_width=e["rbf_width"],
        sigma2=e["sigma2"],
        ridge=e["ridge"],
        l2=e["l2"],
    )


def experts_from_demos(arrays: Arrays) -> OptionExperts:
    return OptionExperts(subgoal=arrays["expert/subgoal"].astype(bool), policy=arrays["expert/policy"])


# --- demos -------------------------------------------------------------------------------------------


def demos_car(
    experts: OptionExperts,
    spec: GaussianExpertSpec,
    *,
    episodes: int,
    noise: float,
    spread: np.ndarray,
    horizon: int,
    rng: np.random.Generator,
) -> tuple[Arrays, dict]:
    """Noisy expert demonstrations and the expert's fitted Gaussian / sigmoid parameters."""
    demos = car_demonstrations(
        experts, n_episodes=episodes, noise=noise, spread=spread, horizon=horizon, rng=rng
    )
    theta, vartheta = fit_gaussian_expert(demos, spec, n_options=N_OPTIONS)
    pi_omega = np.eye(N_OPTIONS)[experts.option_choice(demos.state)]
    arrays = demos.as_arrays() | {
        "expert/theta": theta,
        "expert/vartheta": vartheta,
        "expert/centres": uniform_grid(spec.rbf_per_dim),
        "expert/pi_omega": pi_omega,
        "expert/subgoal": experts.subgoal,
        "expert/policy": experts.policy.astype(np.int64),
    }
    last = demos.offsets[1:] - 1
    info = {
        "domain": {
            "name": "car-on-hill",
            "gamma": car.GAMMA,
            "horizon": horizon,
            "dt": car.DT,
            "state_dim": 2,
            "actions": car.ACTIONS.tolist(),
        },
        "expert": {
            "policy": "linear-gaussian",
            "sigma2": spec.sigma2,
            "rbf_per_dim": spec.rbf_per_dim,
            "rbf_width": spec.rbf_width,
            "ridge": spec.ridge,
            "l2": spec.l2,
            "termination": "linear-sigmoid",
            "policy_over_options": "deterministic (option 1 in G1)",
            "n_options": N_OPTIONS,
        },
        "noise": noise,
        "terminations_recorded": True,
        "n_trajectories": demos.n_trajectories,
        "n_steps": int(len(demos.action)),
        "mean_length": float(demos.lengths.mean()),
        "absorbed": int(demos.absorbed.sum()),
        "reached_top": int(np.sum(demos.reward[last] > 0)),
        "steps_per_option": np.bincount(demos.option, minlength=N_OPTIONS).tolist(),
    }
    return arrays, info


# --- phase 1 ------------------------------------------------------------------------------------------


def phase1_continuous(
    demos: Demonstrations,
    arrays: Arrays,
    info: dict,
    *,
    rank_tol: float,
    fit_expert: bool,
    knn: int,
    max_bytes: float = float("inf"),
    path: str = "dense",
) -> tuple[Arrays, dict]:
    """Points (every sample), k-NN aggregation and the Q-feature basis Phi (`phase1_samples`)."""
    spec = spec_from_info(info)
    gamma = info["domain"]["gamma"]
    theta, vartheta = arrays["expert/theta"], arrays["expert/vartheta"]
    if fit_expert:
        theta, vartheta = fit_gaussian_expert(demos, spec, n_options=N_OPTIONS)
    theta, vartheta = theta.ravel(), vartheta.ravel()
    # the (n, f) feature table is not held through the factorisation (0.3 GB at 10^5 points and
    # 401 features): the policy and the terminations recompute it (0.7 s), and it is not stored
    out, shared, n_features = phase1_samples(
        demos,
        demos.action,
        car.normalise(demos.state),
        lambda: LinearGaussian(expert_features(demos.state, spec), N_OPTIONS, spec.sigma2),
        lambda: LinearSigmoid(expert_features(demos.state, spec), N_OPTIONS),
        theta,
        vartheta,
        arrays["expert/pi_omega"],
        n_options=N_OPTIONS,
        gamma=gamma,
        knn=knn,
        basis={"rank_tol": rank_tol, "path": path, "max_bytes": max_bytes},
    )
    out_info = {
        "expert_source": "fitted" if fit_expert else "demos/expert",
        "policy": {
            "kind": "linear-gaussian",
            "sigma2": spec.sigma2,
            "n_options": N_OPTIONS,
            "n_actions": 1,
            "n_features": n_features,
            # the feature table, one row per sample, is recomputed from /demos/state by
            # `models_from_phase1` rather than stored (0.3 GB at 10^5 points, 401 features)
            "features": {"kind": "rbf", "rbf_per_dim": spec.rbf_per_dim, "rbf_width": spec.rbf_width},
        },
        "termination": {"kind": "linear-sigmoid", "n_features": n_features},
        **shared,
    }
    return out, out_info


# --- extend -------------------------------------------------------------------------------------------


def extend_car(
    demos: Demonstrations,
    reward: np.ndarray,
    *,
    k: int,
    sigma_s: float,
    sigma_a: float,
    fill: str = "min",
    support_radius: float | None = None,
    support_share: float | None = None,
) -> tuple[Arrays, dict]:
    """`extend_kernel` on car on the hill's scales and actions; the option term is dropped
    because the policy over options is deterministic (paper section 7.2)."""
    return extend_kernel(
        demos,
        reward,
        k=k,
        sigma_s=sigma_s,
        sigma_a=sigma_a,
        fill=fill,
        support_radius=support_radius,
        support_share=support_share,
        state_scale=STATE_SCALE,
        action_scale=ACTION_SCALE,
        actions=car.ACTIONS,
        state_bounds=car.BOUNDS,
        record_space=False,  # car's own, supplied again by its domain where the model is read
    )


# --- evaluate -----------------------------------------------------------------------------------------


def demonstrations_of_seed(
    spec: GaussianExpertSpec,
    *,
    seed: int,
    learn: bool,
    shipped: Callable[[], tuple[OptionExperts, dict]],
    episodes: int,
    noise: float,
    spread: np.ndarray,
    horizon: int,
    progress: Callable[..., None],
) -> tuple[Arrays, dict, OptionExperts, dict]:
    """`ocrirl demos car-on-hill`: the option experts, learned by FQI from the seed's first stream
    (`learn`) or the shipped ones (`shipped()`, the command line reads the file), then the noisy
    demonstrations from its second stream. Returns the arrays and info of /demos, the experts and
    their provenance."""
    experts_seed, demos_seed = np.random.SeedSequence(seed).spawn(2)
    if learn:
        experts = learn_experts(np.random.default_rng(experts_seed))
        provenance = {"command": f"ocrirl demos car-on-hill --learn-experts --seed {seed}", "seed": seed}
    else:
        experts, provenance = shipped()
    progress(0.5)
    arrays, info = demos_car(
        experts,
        spec,
        episodes=episodes,
        noise=noise,
        spread=spread,
        horizon=horizon,
        rng=np.random.default_rng(demos_seed),
    )
    info["experts"] = provenance | {"source": "learned" if learn else "shipped"}
    return arrays, info, experts, provenance
