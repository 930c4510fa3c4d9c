"""Select as a stage (SPEC section 5): the policy Hessians of the demonstrations, the test of
each reward feature and the trace weights (dense path), or the all-kept reward (reduced path).

`select_features` serves every domain: a step's row in the parametrisations' feature tables is
the state index of its point (a state number in tabular domains, the sample itself in continuous
ones). The feature table is Phase 1's stored `policy_features`, or rebuilt from the states by the
recipe Phase 1 recorded: a domain that stores a recipe instead of its table registers how to
rebuild it in `FEATURE_RECIPES` (car on the hill: "rbf").
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from stages.common.arrays import Arrays, Progress, csr_from, no_progress
from stages.common.errors import UserError
from stages.learners.rollouts import Demonstrations
from stages.method import phase2 as p2
from stages.method import reduced
from stages.method import select as sel
from stages.method.phase2_stage import shaping_operator_of
from stages.method.points import discounted_incidence
from stages.method.policies import LinearBoltzmann, LinearGaussian, LinearSigmoid

# recipe kind -> features(states (n, d), recipe) (n, f): how a domain's feature table that Phase 1
# recorded as a recipe (info policy.features) is rebuilt at the demonstrations' states
FEATURE_RECIPES: dict[str, Callable[[np.ndarray, dict], np.ndarray]] = {}


def models_from_phase1(
    arrays: Arrays, info: dict, states: np.ndarray | None = None
) -> tuple[LinearBoltzmann | LinearGaussian, LinearSigmoid]:
    """The intra-option policy and termination classes phase 1 used, on its feature table: the
    stored `policy_features` (S, f), or for a recorded recipe (info policy.features, e.g. car on
    the hill's RBFs) the table recomputed at `states` (n, d), the demonstrations' states (one row
    per sample), by the domain's entry in FEATURE_RECIPES."""
    pol = info["policy"]
    recipe = pol.get("features")
    if "policy_features" in arrays:
        features = arrays["policy_features"]
    elif recipe is not None and recipe["kind"] in FEATURE_RECIPES and states is not None:
        features = FEATURE_RECIPES[recipe["kind"]](states, recipe)
    else:
        raise UserError(
            "/phase1 holds no policy_features and no RBF recipe to rebuild them: rerun `ocrirl phase1`"
        )
    if pol["kind"] == "linear-gaussian":
        policy: LinearBoltzmann | LinearGaussian = LinearGaussian(features, pol["n_options"], pol["sigma2"])
    else:
        policy = LinearBoltzmann(features, pol["n_options"], pol["n_actions"], pol["temperature"])
    return policy, LinearSigmoid(features, pol["n_options"])


def reduced_selection(
    phase1: Arrays,
    th: sel.TrajectoryHessians,
    tv: sel.TrajectoryHessians,
    C0: sp.spmatrix,
    C1: sp.spmatrix,
    *,
    n: int,
    baseline: str,
    hessian: str,
    shaping: str,
    range_tol: float,
    complement: np.ndarray | None,
    projection: str = "truncated",
) -> tuple[Arrays, dict]:
    """The all-kept reward of the reduced path, R = -P_Psi z / ||P_Psi z||: P_Psi from phase 2's
    complement of range(Psi) when it stored one, by LSQR when phase 2 chose `lsqr`, else phase
    2's cut applied exactly."""
    u_t = (
        reduced.trace_vector(th, C0, baseline_kind=baseline) if hessian in ("theta", "both") else np.zeros(n)
    )
    u_v = (
        reduced.trace_vector(tv, C1, baseline_kind=baseline)
        if hessian in ("vartheta", "both")
        else np.zeros(n)
    )
    if not (np.any(u_t) or np.any(u_v)):
        return {"reward": np.zeros(n), "trace_vector_theta": u_t, "trace_vector_vartheta": u_v}, {
            "path": "reduced",
            "note": sel.NO_TRACE_NOTE,
            "hessian_test": "not applied: the reduced path keeps every feature",
            "active_theta": th.n_params,
            "active_vartheta": tv.n_params,
            "reward_min": 0.0,
            "reward_max": 0.0,
        }
    if complement is not None:
        project = reduced.complement_projection(complement)
        projection = "complement"
    elif projection == "lsqr":
        project = reduced.lsqr_projection(shaping_operator_of(phase1, shaping), phase1["row_space"])
    else:
        projection = "truncated"
        L = shaping_operator_of(phase1, shaping)
        project = reduced.truncated_projection(
            L, phase1["row_space"], range_tol=range_tol, floor=p2.ABSOLUTE_FLOOR
        )
    reward = reduced.all_kept_reward(project, u_t, u_v)
    info = {
        "path": "reduced",
        "projection": projection,
        "hessian_test": "not applied: the reduced path keeps every feature",
        "active_theta": th.n_params,
        "active_vartheta": tv.n_params,
        "reward_min": float(reward.min()),
        "reward_max": float(reward.max()),
    }
    return {"reward": reward, "trace_vector_theta": u_t, "trace_vector_vartheta": u_v}, info


def expected_over_actions(phase1: Arrays, psi: np.ndarray) -> np.ndarray:
    """(n, p) Pi psi: each feature's expected value over the actions at its point's (option,
    state) (SPEC section 2's aggregation), columns below NUMERICAL_ZERO of the feature's norm set
    to 0. The terminations change which (state, option) pairs a trajectory visits, never the
    action taken there, so a feature's return depends on vartheta exactly as that of Pi psi does
    (the tower property over each step's action; exactly where Pi averages a tabular point's
    visited actions by the policy, as its Monte-Carlo estimate where Pi is a k-NN mean): select's
    termination Hessians weigh the returns of Pi psi, which have the same expectation as psi's
    and none of the actions' noise. For the
    within-option advantage (I - Pi) q, Pi psi = 0 (Pi (I - Pi) = 0): its termination Hessian is
    zero, and so is every feature's where phase 2's option term vanishes (one demonstrated option
    per state, or terminations expressive enough that Phase 1 zeroes A_Omega at every arrival)."""
    n = psi.shape[0]
    out = csr_from(phase1, "pi", n) @ psi
    norms = np.linalg.norm(psi, axis=0)
    out[:, np.linalg.norm(out, axis=0) <= sel.NUMERICAL_ZERO * norms] = 0.0
    return out


ONE_OPTION_NOTE = "one option: no termination parameters, so --hessian both uses theta alone"


def has_termination_parameters(phase1_info: dict) -> bool:
    """Whether the options have termination parameters select can test: not with fixed
    terminations, nor with one option (it is re-chosen, never left: every b_t is 0 and
    P(b_t | w_{t-1}, s_t) of SPEC section 5 carries no choice)."""
    return phase1_info["termination"]["kind"] != "fixed" and phase1_info["policy"]["n_options"] > 1


def hessian_in_use(phase1_info: dict, hessian: str) -> tuple[str, str | None]:
    """(the Hessians select's test uses, a note when that is not `hessian`): without termination
    parameters `both` is theta alone and `vartheta` is refused (a UserError naming --hessian)."""
    if has_termination_parameters(phase1_info):
        return hessian, None
    if hessian == "vartheta":
        raise UserError(
            "--hessian vartheta needs termination parameters, and these demonstrations have none "
            "(one option, or fixed terminations): use --hessian theta"
        )
    return "theta", ONE_OPTION_NOTE if hessian == "both" else None


def select_features(
    demos: Demonstrations,
    phase1: Arrays,
    phase1_info: dict,
    psi: np.ndarray,
    *,
    gamma: float,
    baseline: str,
    rule: str,
    tol: float,
    hessian: str,
    lambda_theta: float | None,
    lambda_vartheta: float | None,
    progress: Progress = no_progress,
    shaping: str = "paper",
    range_tol: float = 1e-10,
    complement: np.ndarray | None = None,
    projection: str = "truncated",
) -> tuple[Arrays, dict]:
    """Hessian test and trace weights over the reward features (Algorithm 1, steps 10-12).

    `psi=None` is the reduced path: no feature basis, every feature kept, the reward computed
    from the trace vectors and phase 2's complement of range(Psi) (`complement`), by LSQR
    (`projection="lsqr"`) or by its shaping and cut (`shaping`, `range_tol`) by
    `stages.method.reduced`.

    Works for every domain: a step's row in the parametrisations' feature tables is the state
    index of its point (a state number in tabular domains, the sample itself in continuous ones).
    """
    hessian, hessian_note = hessian_in_use(phase1_info, hessian)
    policy, term = models_from_phase1(phase1, phase1_info, demos.state)
    theta, vartheta = phase1["theta"], phase1["vartheta"]
    N, n = demos.n_trajectories, len(phase1["points/mu"])
    traj, time, sp_ = demos.trajectory, demos.time, phase1["sample_point"]
    C0 = discounted_incidence(sp_, traj, time, n_traj=N, n_points=n, gamma=gamma)
    C1 = discounted_incidence(sp_, traj, time, n_traj=N, n_points=n, gamma=gamma, start=1)
    w, s, a = demos.option, phase1["points/state"][sp_], phase1["points/action"][sp_]
    # the reduced path needs only the Hessians its test uses; the dense path reports both
    use_theta = psi is not None or hessian in ("theta", "both")
    use_vartheta = psi is not None or hessian in ("vartheta", "both")
    steps = slice(None) if use_theta else slice(0, 0)
    th = sel.trajectory_hessians(
        policy.grad_log_prob(theta, w[steps], s[steps], a[steps]),
        policy.hess_log_prob(theta, w[steps], s[steps], a[steps]),
        traj[steps],
        N,
    )
    ev = (
        np.flatnonzero(time >= 1)
        if has_termination_parameters(phase1_info) and use_vartheta
        else np.zeros(0, dtype=int)
    )
    ev_traj, w_prev, s_ev, b_ev = traj[ev], w[ev - 1], s[ev], demos.termination[ev]
    tv = sel.trajectory_hessians(
        term.grad_log_prob(vartheta, w_prev, s_ev, b_ev),
        term.hess_log_prob(vartheta, w_prev, s_ev, b_ev),
        ev_traj,
        N,
    )
    progress(0.1)
    if psi is None:  # the reduced path: every feature kept, no basis formed (SPEC section 8)
        arrays, info = reduced_selection(
            phase1,
            th,
            tv,
            C0,
            C1 @ csr_from(phase1, "pi", n),  # the returns of Pi psi (`expected_over_actions`)
            n=n,
            baseline=baseline,
            hessian=hessian,
            shaping=shaping,
            range_tol=range_tol,
            complement=complement,
            projection=projection,
        )
        return arrays, {
            "hessian": hessian,
            **({"hessian_note": hessian_note} if hessian_note else {}),
            **info,
        }
    option_part = expected_over_actions(phase1, psi)
    returns, returns_hat = C0 @ psi, C1 @ option_part
    hs_t = sel.hessian_summary(th, returns, baseline_kind=baseline)
    progress(0.55)
    hs_v = sel.hessian_summary(tv, returns_hat, baseline_kind=baseline)
    progress(0.95)
    choice = sel.select_reward(
        psi,
        hs_t,
        hs_v,
        rule=rule,
        tol=tol,
        hessian=hessian,
        lambda_theta=lambda_theta,
        lambda_vartheta=lambda_vartheta,
    )
    arrays = {
        "reward": choice.reward,
        "kept": choice.kept,
        "sign": choice.sign,
        "weight": choice.weight,
        "trace_theta": hs_t.trace,
        "trace_vartheta": hs_v.trace,
        "eig_min_theta": hs_t.eig_min,
        "eig_max_theta": hs_t.eig_max,
        "eig_min_vartheta": hs_v.eig_min,
        "eig_max_vartheta": hs_v.eig_max,
        "class_theta": choice.class_theta,
        "class_vartheta": choice.class_vartheta,
        "baseline_theta": hs_t.baseline,
        "baseline_vartheta": hs_v.baseline,
    }
    counts = {
        f"{which}_{name}": int(np.sum(cls == code))
        for which, cls in (("theta", choice.class_theta), ("vartheta", choice.class_vartheta))
        for code, name in sel.CLASS_NAMES.items()
    }
    resolution = (
        "scalarised: the dominant rule on diag(H_theta / ||tr_theta||, H_vartheta / ||tr_vartheta||)"
        if hessian == "both" and rule == "dominant"
        else "common sign: every Hessian used NSD after one sign"
    )
    info = {
        "hessian": hessian,
        **({"hessian_note": hessian_note} if hessian_note else {}),
        "kept": int(choice.kept.sum()),
        "flipped": int(np.sum(choice.sign < 0)),
        "p2": int(psi.shape[1]),
        "active_theta": th.n_params,
        "active_vartheta": tv.n_params,
        "classes": counts,
        "resolution": resolution,
        "disagreements": sel.disagreements(choice.class_theta, choice.class_vartheta, choice.sign),
        "termination_returns": "of Pi psi, the features' expected values over the actions",
        "termination_hessian_zero": int(np.sum(~option_part.any(axis=0))),
        "reward_min": float(choice.reward.min()),
        "reward_max": float(choice.reward.max()),
    }
    return arrays, info | ({"note": choice.note} if choice.note else {})


# --- extend -------------------------------------------------------------------------------------------


# --- evaluate -----------------------------------------------------------------------------------------
