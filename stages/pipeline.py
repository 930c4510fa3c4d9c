"""One function per stage: plain arrays and dataclasses in, arrays and diagnostics out.

These glue the pure kernels of `phase1`, `phase2`, `select`, `extend` and `sarsa` into the
four-rooms pipeline; `phase2_features` and `select_features` serve every domain
(`stages.pipeline_car` holds car on the hill's, `stages.pipeline_baselines` the baselines').
Each returns `(arrays, info)`: the datasets of the stage's artifact group (flat keys,
"points/mu") and a JSON-able dict of diagnostics. The command line turns artifacts into
these inputs and the outputs back into artifact groups; nothing here reads or writes files.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp

from stages.common.errors import UserError
from stages.common.parallel import parallel_map
from stages.common.report import compare_runs, per_run_mean
from stages.domains.car_on_hill.demos import state_rbf_features
from stages.domains.four_rooms.option_critic import LearnedOptions
from stages.domains.four_rooms.world import FourRooms
from stages.learners.rollouts import Demonstrations, call_and_return
from stages.learners.sarsa import Condition, SarsaConfig, rescale_to_default, sarsa_conditions
from stages.method import phase1 as p1
from stages.method import phase2 as p2
from stages.method import reduced
from stages.method import select as sel
from stages.method.expert import OptionModel, fit_expert, tabular_expert
from stages.method.extend import (
    demonstrated_ranking,
    extend_tabular,
    merge_options,
    optimal_value_completion,
)
from stages.method.points import tabular_aggregation, tabular_arrivals, tabular_points
from stages.method.policies import LinearBoltzmann, LinearGaussian, LinearSigmoid
from stages.method.row_space import FactoredConstraints, X2Factors, scaled_rows

Arrays = dict[str, np.ndarray]
Progress = Callable[..., None]  # progress(fraction done, what is done, e.g. '3/10 runs')

EXPERT_TEMPERATURE = 0.01  # option-critic's intra-option temperature (SPEC section 7)
EXPERT_TEMPERATURE_OMEGA = 0.01  # and of its Boltzmann policy over options


def _noop(_: float, __: str = "") -> None:
    return None


def csr_arrays(prefix: str, M: sp.spmatrix) -> Arrays:
    M = sp.csr_matrix(M)
    return {
        f"{prefix}/data": M.data.astype(float),
        f"{prefix}/indices": M.indices.astype(np.int64),
        f"{prefix}/indptr": M.indptr.astype(np.int64),
    }


def csr_from(arrays: Arrays, prefix: str, n: int) -> sp.csr_matrix:
    return sp.csr_matrix(
        (arrays[f"{prefix}/data"], arrays[f"{prefix}/indices"], arrays[f"{prefix}/indptr"]), shape=(n, n)
    )


def basis_arrays(
    name: str,
    basis: np.ndarray,
    spaces: p1.NullSpace | reduced.RowSpace,
    pi: sp.spmatrix,
    pi_omega: sp.spmatrix,
) -> Arrays:
    """The datasets of /phase1 that every domain shares: the basis (Phi on the dense path, the
    constraints' row space on the reduced one) under `name`, the spectra, Pi and PiOmega."""
    return {
        name: basis,
        "singular_values": spaces.singular_values,
        "singular_values_x1": spaces.singular_values_x1,
        "singular_values_x2": spaces.singular_values_x2,
        **csr_arrays("pi", pi),
        **csr_arrays("pi_omega", pi_omega),
    }


def basis_info(spaces: p1.NullSpace | reduced.RowSpace, n: int, rank_tol: float, path: str) -> dict:
    """The diagnostics of /phase1 that every domain shares (SPEC section 3)."""
    return {
        "rank": spaces.rank,
        "p": n - spaces.rank,
        "nullity_x1": spaces.nullity_x1,
        "nullity_x2": spaces.nullity_x2,
        "pinned": spaces.pinned,
        "rank_tol": rank_tol,
        "path": path,
    }


AUTO_DENSE_MAX = 3000  # points up to which --path auto keeps the dense reference path
# ... and the work of the dense path's Hessian test, about n k^3 (one k x k eigenproblem per
# feature, about n of them), up to which it does: 1e11 is about a minute here. A continuous
# import of 2,744 steps with 5^4 RBFs and 2 actions (k = 1,252) is 5e12: hours on the dense path.
AUTO_DENSE_WORK = 1e11


def phase1_basis(
    constraints: FactoredConstraints,
    pi: sp.spmatrix,
    pi_omega: sp.spmatrix,
    *,
    rank_tol: float,
    path: str,
    max_bytes: float,
) -> tuple[Arrays, dict]:
    """Phase 1's basis: Phi (dense path, refused beyond max_bytes) or the constraints' row space
    (reduced path, SPEC section 8), with the spectra, Pi and PiOmega, and their diagnostics.
    `auto` takes the dense path up to AUTO_DENSE_MAX points, within max_bytes and while the
    dense Hessian test's work n k^3 stays within AUTO_DENSE_WORK (k policy parameters), else
    reduced.

    `constraints` holds X1 and X2 by their factors; the reduced path empties it as it copies them
    into its factorisation, so that they are freed early when the caller keeps no other
    reference."""
    n = constraints.a1.shape[0]
    if path == "auto":
        k = constraints.a1.shape[1]
        fits = n <= AUTO_DENSE_MAX and p1.dense_path_bytes(n) <= max_bytes
        path = "dense" if fits and n * float(k) ** 3 <= AUTO_DENSE_WORK else "reduced"
    if path == "reduced":
        rs = reduced.row_space_of(constraints, rank_tol=rank_tol)
        return basis_arrays("row_space", rs.q, rs, pi, pi_omega), basis_info(rs, n, rank_tol, "reduced")
    p1.check_dense_path(n, max_bytes)
    ns = p1.compatible_q_features(*constraints.materialised(), rank_tol=rank_tol)
    return basis_arrays("phi", ns.phi, ns, pi, pi_omega), basis_info(ns, n, rank_tol, "dense")


def demos_from(arrays: Arrays) -> Demonstrations:
    return Demonstrations(**{name: arrays[name] for name in Demonstrations.__dataclass_fields__})


# --- demos -------------------------------------------------------------------------------------------


def demos_four_rooms(
    env: FourRooms,
    options: LearnedOptions,
    *,
    episodes: int,
    max_steps: int,
    rng: np.random.Generator,
    noise: float = 0.0,
) -> tuple[Arrays, dict]:
    """Call-and-return demonstrations of the option-critic expert."""
    expert = tabular_expert(
        options.theta,
        options.vartheta,
        options.q_omega,
        temperature=EXPERT_TEMPERATURE,
        temperature_omega=EXPERT_TEMPERATURE_OMEGA,
    )
    demos = call_and_return(
        env,
        pi=expert.pi,
        beta=expert.beta,
        pi_omega=expert.pi_omega,
        n_episodes=episodes,
        max_steps=max_steps,
        rng=rng,
        noise=noise,
    )
    arrays = demos.as_arrays()
    arrays |= {
        "expert/theta": options.theta,
        "expert/vartheta": options.vartheta,
        "expert/q_omega": options.q_omega,
    }
    info = {
        "domain": {
            "name": "four-rooms",
            "goal": list(env.goal),
            "slip": env.slip,
            "gamma": env.gamma,
            "n_states": env.n_states,
            "n_actions": env.n_actions,
        },
        "expert": {
            "policy": "tabular-boltzmann",
            "temperature": EXPERT_TEMPERATURE,
            "termination": "tabular-sigmoid",
            "policy_over_options": "boltzmann-over-q-omega",
            "temperature_omega": EXPERT_TEMPERATURE_OMEGA,
            "n_options": int(options.theta.shape[0]),
        },
        "terminations_recorded": True,
        "noise": noise,
        "n_trajectories": demos.n_trajectories,
        "n_steps": int(len(demos.state)),
        "mean_length": float(demos.lengths.mean()),
        "absorbed": int(demos.absorbed.sum()),
    }
    return arrays, info


def expert_from_demos(arrays: Arrays, info: dict) -> OptionModel:
    e = info["expert"]
    return tabular_expert(
        arrays["expert/theta"],
        arrays["expert/vartheta"],
        arrays["expert/q_omega"],
        temperature=e["temperature"],
        temperature_omega=e["temperature_omega"],
    )


def env_from_demos(info: dict) -> FourRooms:
    d = info["domain"]
    return FourRooms(goal=tuple(d["goal"]), slip=d["slip"], gamma=d["gamma"])


# --- phase 1 ------------------------------------------------------------------------------------------


def phase1_tabular(
    demos: Demonstrations,
    expert: OptionModel,
    *,
    gamma: float,
    rank_tol: float,
    policy_features: np.ndarray | None = None,
    l2: float = 1e-3,
    terminations: bool = True,
    max_bytes: float = float("inf"),
    path: str = "dense",
) -> tuple[Arrays, dict]:
    """Points, aggregation and the Q-feature basis Phi (Algorithm 1, steps 1-7).

    With `policy_features` (S, f), the expert's parameters are first fitted to the demonstrations
    (`--fit-expert`); otherwise the expert's own parameters are used. `terminations=False` drops
    the termination condition (options with fixed terminations, e.g. CR-IRL's single option).
    """
    S = expert.policy.features.shape[0]
    K, A = expert.policy.n_options, expert.policy.n_actions
    fitted = policy_features is not None
    if fitted:
        expert = fit_expert(
            demos,
            policy_features,
            n_options=K,
            n_actions=A,
            temperature_omega=expert.over_options.temperature,
            l2=l2,
        )
    model, term = expert.policy, expert.termination
    pts = tabular_points(demos, n_states=S, n_actions=A, gamma=gamma)
    pi_at = np.exp(model.log_prob(expert.theta, pts.option, pts.state, pts.action))
    pi_omega = expert.pi_omega
    agg = tabular_aggregation(pts, pi_at_points=pi_at, pi_omega_table=pi_omega)
    a1 = scaled_rows(model.grad_log_prob(expert.theta, pts.option, pts.state, pts.action).to_csr(), pts.mu)
    arr = tabular_arrivals(demos, n_states=S, gamma=gamma)
    B, estimated = agg.advantage_rows(arr.option, arr.state)

    def x2_factors() -> X2Factors:
        dbeta = term.grad_beta(expert.vartheta, arr.option[estimated], arr.state[estimated]).to_csr()
        return dbeta, arr.mu1[estimated], B

    constraints = FactoredConstraints(a1, x2_factors if terminations else None)
    basis, basis_info = phase1_basis(
        constraints, agg.pi, agg.pi_omega, rank_tol=rank_tol, path=path, max_bytes=max_bytes
    )
    beta_at = term.beta(expert.vartheta, pts.option, pts.state)
    arrays: Arrays = {
        "points/option": pts.option,
        "points/state": pts.state,
        "points/action": pts.action,
        "points/mu": pts.mu,
        "points/beta": beta_at,
        "sample_point": pts.sample_point,
        "arrivals/option": arr.option,
        "arrivals/state": arr.state,
        "arrivals/mu1": arr.mu1,
        "arrivals/estimated": estimated,
        "theta": expert.theta,
        "vartheta": expert.vartheta,
        "pi_omega_table": pi_omega,
        "policy_features": np.asarray(model.features, float),
        **basis,
    }
    info = {
        "expert_source": "fitted" if fitted else "demos/expert",
        "policy": {
            "kind": "linear-boltzmann",
            "temperature": model.temperature,
            "n_options": K,
            "n_actions": A,
            "n_features": model.n_features,
        },
        "termination": {"kind": "linear-sigmoid" if terminations else "fixed", "n_features": term.n_features},
        "n_points": pts.n,
        "n_theta": model.n_params,
        "n_vartheta": term.n_params if terminations else 0,
        "n_arrivals": int(len(arr.mu1)),
        "arrivals_without_estimate": int((~estimated).sum()),
        **basis_info,
        "aggregation": "tabular",
    }
    return arrays, info


def models_from_phase1(
    arrays: Arrays, info: dict, states: np.ndarray | None = None
) -> tuple[LinearBoltzmann | LinearGaussian, LinearSigmoid]:
    """The intra-option policy and termination classes phase 1 used, on its feature table: the
    stored `policy_features` (S, f), or for RBF features (info policy.features, car on the hill)
    the table recomputed at `states` (n, 2), the demonstrations' states (one row per sample)."""
    pol = info["policy"]
    recipe = pol.get("features")
    if "policy_features" in arrays:
        features = arrays["policy_features"]
    elif recipe is not None and recipe["kind"] == "rbf" and states is not None:
        features = state_rbf_features(states, recipe["rbf_per_dim"], recipe["rbf_width"])
    else:
        raise UserError(
            "/phase1 holds no policy_features and no RBF recipe to rebuild them: rerun `ocrirl phase1`"
        )
    if pol["kind"] == "linear-gaussian":
        policy: LinearBoltzmann | LinearGaussian = LinearGaussian(features, pol["n_options"], pol["sigma2"])
    else:
        policy = LinearBoltzmann(features, pol["n_options"], pol["n_actions"], pol["temperature"])
    return policy, LinearSigmoid(features, pol["n_options"])


# --- phase 2 ------------------------------------------------------------------------------------------


def shaping_operator_of(phase1: Arrays, shaping: str) -> sp.csr_matrix:
    """Phase 2's L (n, n) from the Phase-1 arrays (Pi, PiOmega, beta at the points)."""
    n = len(phase1["points/mu"])
    pi, pi_omega = csr_from(phase1, "pi", n), csr_from(phase1, "pi_omega", n)
    return reduced.shaping_operator(pi, pi_omega, phase1["points/beta"], shaping)


TRUNCATED_MAX = 1000  # points up to which --projection auto applies phase 2's cut exactly


def reduced_projection(phase1: Arrays, *, shaping: str, projection: str) -> tuple[Arrays, dict]:
    """Phase 2 on the reduced path forms no Psi. With `complement` it stores an orthonormal basis
    of range(Psi)^perp (n x c, c about the Phase-1 rank; `stages.method.reduced.range_complement`);
    with `truncated` select applies phase 2's cut exactly by bidiagonalisation, O(n m^2). `auto`
    takes truncated up to TRUNCATED_MAX points and where the complement refuses (its residual
    check fails, or I - L is not stochastic), else complement; the fallback is noted."""
    n = len(phase1["points/mu"])
    note = None
    chosen = projection
    if projection == "auto":
        chosen = "truncated" if n <= TRUNCATED_MAX else "complement"
    if chosen == "complement":
        L = shaping_operator_of(phase1, shaping)
        try:
            W = reduced.range_complement(L, phase1["row_space"])
            return {"range_complement": W}, {"projection": "complement", "complement_dim": int(W.shape[1])}
        except UserError as err:
            if projection != "auto":
                raise
            note = f"auto fell back to truncated: {err}"
    return {}, {"projection": "truncated", "complement_dim": None, "projection_note": note}


def phase2_features(
    phase1: Arrays, *, shaping: str, range_tol: float, path: str = "dense", projection: str = "auto"
) -> tuple[Arrays, dict]:
    """Reward features Psi by option reward shaping (Algorithm 1, steps 8-9). On the reduced
    path no Psi is formed: select projects onto its span (`reduced_projection`)."""
    n = len(phase1["points/mu"])
    if path == "reduced":
        arrays, proj = reduced_projection(phase1, shaping=shaping, projection=projection)
        return arrays, {
            "shaping": shaping,
            "p": n - phase1["row_space"].shape[1],
            "p2": None,
            "dropped": None,
            "range_tol": range_tol,
            "path": "reduced",
            **proj,
        }
    raw = p2.shaped_reward_features(
        phase1["phi"],
        pi=csr_from(phase1, "pi", n),
        pi_omega=csr_from(phase1, "pi_omega", n),
        beta=phase1["points/beta"],
        shaping=shaping,
    )
    rf = p2.orthonormal_range(raw, range_tol=range_tol)
    info = {
        "shaping": shaping,
        "p": int(raw.shape[1]),
        "p2": int(rf.psi.shape[1]),
        "dropped": rf.dropped,
        "range_tol": range_tol,
        "path": "dense",
    }
    return {"psi": rf.psi, "singular_values": rf.singular_values}, info


# --- select -------------------------------------------------------------------------------------------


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
) -> tuple[Arrays, dict]:
    """The all-kept reward of the reduced path, R = -P_Psi z / ||P_Psi z||: P_Psi from phase 2's
    complement of range(Psi) when it stored one, else phase 2's cut applied exactly."""
    u_t = (
        reduced.trace_vector(th, C0, baseline_kind=baseline) if hessian in ("theta", "both") else np.zeros(n)
    )
    u_v = (
        reduced.trace_vector(tv, C1, baseline_kind=baseline)
        if hessian in ("vartheta", "both")
        else np.zeros(n)
    )
    if not (np.any(u_t) or np.any(u_v)):
        raise UserError("every trace vector is zero: no reward feature carries any Hessian trace")
    if complement is not None:
        project = reduced.complement_projection(complement)
    else:
        L = shaping_operator_of(phase1, shaping)
        project = reduced.truncated_projection(
            L, phase1["row_space"], range_tol=range_tol, floor=p2.ABSOLUTE_FLOOR
        )
    reward = reduced.all_kept_reward(project, u_t, u_v)
    info = {
        "path": "reduced",
        "projection": "complement" if complement is not None else "truncated",
        "hessian_test": "not applied: the reduced path keeps every feature",
        "active_theta": th.n_params,
        "active_vartheta": tv.n_params,
        "reward_min": float(reward.min()),
        "reward_max": float(reward.max()),
    }
    return {"reward": reward, "trace_vector_theta": u_t, "trace_vector_vartheta": u_v}, info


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
    progress: Progress = _noop,
    shaping: str = "paper",
    range_tol: float = 1e-10,
    complement: np.ndarray | None = None,
) -> tuple[Arrays, dict]:
    """Hessian test and trace weights over the reward features (Algorithm 1, steps 10-12).

    `psi=None` is the reduced path: no feature basis, every feature kept, the reward computed
    from the trace vectors and phase 2's complement of range(Psi) (`complement`) or its shaping
    and cut (`shaping`, `range_tol`) by `stages.method.reduced`.

    Works for every domain: a step's row in the parametrisations' feature tables is the state
    index of its point (a state number in tabular domains, the sample itself in continuous ones).
    """
    hessian, hessian_note = hessian_in_use(phase1_info, hessian)
    policy, term = models_from_phase1(phase1, phase1_info, demos.state)
    theta, vartheta = phase1["theta"], phase1["vartheta"]
    N, n = demos.n_trajectories, len(phase1["points/mu"])
    traj, time, sp_ = demos.trajectory, demos.time, phase1["sample_point"]
    C0 = sel.discounted_incidence(sp_, traj, time, n_traj=N, n_points=n, gamma=gamma)
    C1 = sel.discounted_incidence(sp_, traj, time, n_traj=N, n_points=n, gamma=gamma, start=1)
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
            C1,
            n=n,
            baseline=baseline,
            hessian=hessian,
            shaping=shaping,
            range_tol=range_tol,
            complement=complement,
        )
        return arrays, {
            "hessian": hessian,
            **({"hessian_note": hessian_note} if hessian_note else {}),
            **info,
        }
    returns, returns_hat = C0 @ psi, C1 @ psi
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
    info = {
        "hessian": hessian,
        **({"hessian_note": hessian_note} if hessian_note else {}),
        "kept": int(choice.kept.sum()),
        "flipped": int(np.sum(choice.sign < 0)),
        "p2": int(psi.shape[1]),
        "active_theta": th.n_params,
        "active_vartheta": tv.n_params,
        "classes": counts,
        "reward_min": float(choice.reward.min()),
        "reward_max": float(choice.reward.max()),
    }
    return arrays, info


# --- extend -------------------------------------------------------------------------------------------


def control_values(reward: np.ndarray) -> dict[str, np.ndarray]:
    """The point values (n,) of the two controls every evaluation carries (SPEC section 6), extended
    exactly like the recovered reward (n,): the support indicator (0 at every point, so the
    extension alone decides) and -R."""
    return {"support": np.zeros_like(reward), "negated": -reward}


def extend_four_rooms(
    env: FourRooms | Any,
    phase1: Arrays,
    reward: np.ndarray,
    *,
    n_options: int,
    fill: str,
    k: int,
    sigma_s: float,
    sigma_a: float,
    completion: str = "none",
    controls: bool = True,
) -> tuple[Arrays, dict]:
    """Option-wise reward tables over every (w, s, a), the merged reward R(s, a) and its controls.

    `env` gives n_states and n_actions, `cells` for the kernel fill and, for the completion, the
    model (transitions, gamma, goal_state): four rooms, or a domain's space without a model.
    reward (n,) at the Phase-1 points -> "reward_option" (K, S, A), "reward" (S, A), "visited"
    (K, S, A) and, with `controls`, "controls/support" and "controls/negated" (S, A): the same
    fill, merge and completion applied to the support indicator and to -R. `completion`
    "optimal-value" replaces each merged table R by Q*_R - V*_R on the known four-rooms model
    (`optimal_value_completion`, the same optimal policies); the option tables stay as filled.
    info["ranking"]: per reward, the fraction of demonstrated states at which a demonstrated
    action ranks strictly highest, and ties (`demonstrated_ranking`).
    """
    values = {"ocr-irl": reward} | (control_values(reward) if controls else {})
    demonstrated = np.zeros((env.n_states, env.n_actions), dtype=bool)
    demonstrated[phase1["points/state"], phase1["points/action"]] = True
    arrays: Arrays = {}
    ranking = {}
    for label, point_values in values.items():
        table, visited = extend_tabular(
            option=phase1["points/option"],
            state=phase1["points/state"],
            action=phase1["points/action"],
            reward=point_values,
            cells=env.cells,
            n_options=n_options,
            n_actions=env.n_actions,
            fill=fill,
            k=k,
            sigma_s=sigma_s,
            sigma_a=sigma_a,
        )
        merged = merge_options(table, phase1["pi_omega_table"])
        if completion == "optimal-value":
            terminal = np.zeros(env.n_states, dtype=bool)
            terminal[env.goal_state] = True
            merged = optimal_value_completion(merged, env.transitions, gamma=env.gamma, terminal=terminal)
        elif completion != "none":
            raise ValueError(f"unknown completion '{completion}': choose none or optimal-value")
        strict, tie = demonstrated_ranking(merged, demonstrated)
        ranking[label] = {"strict": strict, "tie": tie}
        if label == "ocr-irl":
            arrays |= {"reward_option": table, "reward": merged, "visited": visited}
        else:
            arrays[f"controls/{label}"] = merged
    info = {
        "visited": int(visited.sum()),
        "filled": int((~visited).sum()),
        "method": fill,
        "completion": completion,
        "controls": list(values)[1:],
        "ranking": ranking,
    }
    return arrays, info


# --- evaluate -----------------------------------------------------------------------------------------


def evaluate_four_rooms(
    env: FourRooms,
    rewards: list[tuple[str, np.ndarray]],
    config: SarsaConfig,
    *,
    seed: int,
    bc: np.ndarray | None = None,
    transfer_alphas: list[float] | None = None,
    jobs: int = 1,
    cluster: str | None = None,
    progress: Progress = _noop,
) -> tuple[Arrays, dict]:
    """SARSA learning curves under the default reward and each (rescaled) recovered reward.

    rewards: (label, (S, A) merged reward) pairs, each mapped onto [-1, 0] before training. With
    `transfer_alphas` the goal moves to a random cell of the lower-right room in each run (the same
    cells for every reward) and each reward is trained as `(1 - alpha) R_default + alpha R` for
    every alpha (paper section 7.1). `bc` (S, A): the empirical expert policy, followed without
    learning, as a reference. Every condition draws from its own seed stream and the conditions go
    to `jobs` processes or to the Dask cluster at `cluster` (`stages.common.parallel`): the results are
    the same either way.
    """
    transfer = transfer_alphas is not None
    goal_seed, condition_seed, bc_seed = np.random.SeedSequence(seed).spawn(3)
    goals = None
    if transfer:
        goals = np.random.default_rng(goal_seed).choice(env.transfer_goals, size=config.runs)
        default_tables = np.stack([env.default_reward_for(int(g)) for g in goals])  # (R, S, A)
    conditions: list[tuple[str, np.ndarray | None]] = [("default", None)]
    mix_of: dict[str, str] = {"default": ""}  # the condition's transfer weight, "" on the original task
    rescaled_tables, rescale_info = [], {}
    for label, table in rewards:
        rescaled, lo, hi = rescale_to_default(table)
        rescaled_tables.append(rescaled)
        rescale_info[label] = {"from_min": lo, "from_max": hi, "to_min": -1.0, "to_max": 0.0}
        if transfer:
            for alpha in transfer_alphas:
                conditions.append(
                    (f"{label} alpha={alpha:g}", (1 - alpha) * default_tables + alpha * rescaled[None])
                )
                mix_of[conditions[-1][0]] = f"{alpha:g}"
        else:
            conditions.append((label, rescaled))
            mix_of[label] = ""
    tasks = [
        (env, table, config, stream, goals, None)
        for (_, table), stream in zip(conditions, condition_seed.spawn(len(conditions)), strict=True)
    ]
    if bc is not None:
        follow = SarsaConfig(
            runs=config.runs,
            episodes=config.episodes,
            alpha=0.0,
            temperature=1.0,
            gamma=config.gamma,
            max_steps=config.max_steps,
        )
        # first: following BC never learns to shorten its episodes, the longest task by far, so
        # started first it runs beside the others instead of after them (the same results)
        tasks.insert(0, (env, None, follow, bc_seed, goals, np.log(np.maximum(bc, 1e-300))))
    returns, steps = [], []
    groups = condition_groups(len(tasks), jobs=jobs, cluster=cluster, first_alone=bc is not None)
    batches, finished = [[tasks[i] for i in g] for g in groups], 0
    if len(batches) == 1 and not cluster:  # in this process: progress from inside the batch, by episodes
        results = [_sarsa_group(batches[0], progress=progress)]
    else:  # progress by batches done
        results = parallel_map(_sarsa_group, batches, jobs=jobs, cluster=cluster)
    for group in results:
        for r, st in group:
            returns.append(r)
            steps.append(st)
        finished += len(group)
        progress(finished / len(tasks), f"{finished}/{len(tasks)} conditions")
    order = np.argsort(np.concatenate(groups), kind="stable")  # back to the order of the tasks
    returns, steps = [returns[i] for i in order], [steps[i] for i in order]
    bc_ret = returns.pop(0) if bc is not None else None
    if bc is not None:
        steps.pop(0)
    ret = np.stack(returns)
    labels = [label for label, _ in conditions]
    arrays = {
        "returns": ret,
        "steps": np.stack(steps),
        "mean": ret.mean(axis=1),
        "std": ret.std(axis=1),
        "training_rewards": np.stack([env.default_reward_table(), *rescaled_tables]),
    }
    tail = max(1, config.episodes // 10)
    info = {
        "labels": labels,
        "rescale": rescale_info,
        "transfer": transfer,
        "transfer_alphas": transfer_alphas or [],
        "goals": [] if goals is None else goals.tolist(),
        "final_mean_return": {lab: float(ret[i, :, -tail:].mean()) for i, lab in enumerate(labels)},
        "area_under_curve": {lab: float(ret[i].mean()) for i, lab in enumerate(labels)},
    }
    info["contrasts"] = contrasts(ret, labels, first=rewards[0][0] if rewards else None, mix_of=mix_of)
    if bc_ret is not None:
        arrays["bc_returns"] = bc_ret
        info["bc_mean_return"] = float(bc_ret.mean())
    return arrays, info


def contrasts(
    returns: np.ndarray, labels: list[str], *, first: str | None, mix_of: dict[str, str]
) -> list[dict]:
    """The first reward's conditions against every other condition of the same transfer weight.

    returns (m, runs, episodes), labels (m,) -> one dict per pair: "a", "b", the difference of the
    per-run mean returns (the area under the curves, a - b), its standard error and verdict
    (`stages.common.report.compare_runs`). The default reward trains at every weight: it is b for all.
    """
    if first is None:
        return []
    out = []
    auc = {lab: per_run_mean(returns[i]) for i, lab in enumerate(labels)}
    for a in labels:
        if a != first and not a.startswith(f"{first} alpha="):
            continue
        for b in labels:
            if b == a or b.startswith(f"{first} alpha=") or b == first:
                continue
            if b != "default" and mix_of[b] != mix_of[a]:
                continue
            c = compare_runs(auc[a], auc[b])
            out.append(
                {"a": a, "b": b, "difference": c.difference, "standard_error": c.standard_error}
                | {"verdict": c.verdict}
            )
    return out


def condition_groups(n: int, *, jobs: int, cluster: str | None, first_alone: bool) -> list[list[int]]:
    """How the n conditions of an evaluation are batched (`_sarsa_group`; the results do not
    depend on it): on a cluster one per task; here one batch per process, the first condition
    (following BC, the longest) alone in its own when there are several processes."""
    if cluster:
        return [[i] for i in range(n)]
    if jobs <= 1 or n <= 1:
        return [list(range(n))]
    head = [[0]] if first_alone else []
    rest = list(range(len(head), n))
    k = max(1, jobs - len(head))
    return head + [g for g in (rest[i::k] for i in range(k)) if g]


def _sarsa_group(tasks: list[tuple], progress: Progress | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Evaluation conditions (training rewards, or BC with q0) run together, each from its own
    seed stream (`stages.learners.sarsa.sarsa_conditions`: the same results as one at a time)."""
    env = tasks[0][0]
    return sarsa_conditions(
        env,
        [
            Condition(table, config, np.random.default_rng(stream), goals, q0)
            for _, table, config, stream, goals, q0 in tasks
        ],
        progress=progress,
    )
