"""The car-on-the-hill pipeline: one function per stage, arrays in, (arrays, info) out.

Continuous domain (SPEC sections 2, 6 and 7): every demonstration step is its own point, the
parametrisations' "state" index is the sample number (their feature table holds the RBF features
of every sample), Pi and PiOmega are k-nearest-neighbour means, and the reward is carried to new
(s, a) by the kernel k-NN model of `/extend`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from stages.common.parallel import parallel_map
from stages.domains.car_on_hill import dynamics as car
from stages.domains.car_on_hill.demos import (
    GaussianExpertSpec,
    car_demonstrations,
    expert_features,
    fit_gaussian_expert,
)
from stages.domains.car_on_hill.experts import OptionExperts
from stages.learners.fqi import LEARNERS, FQIConfig, fitted_q_iteration
from stages.learners.rollouts import Demonstrations
from stages.method.extend import RewardModel, median_neighbour_distance
from stages.method.points import NeighbourAggregation, at_rows
from stages.method.policies import LinearGaussian, LinearSigmoid, uniform_grid
from stages.method.row_space import FactoredConstraints, X2Factors, scaled_rows
from stages.pipeline import Arrays, Progress, _noop, contrasts, control_values, phase1_basis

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


def sample_arrivals(demos: Demonstrations, gamma: float) -> tuple[np.ndarray, ...]:
    """The arrivals of a sample-indexed domain (every step a point): the steps t (r,) with a next
    step in their trajectory, the option w_t (r,), the arrival state's sample index t + 1 (r,) and
    mu1 = gamma^t / N (r,)."""
    has_next = np.ones(len(demos.action), dtype=bool)
    has_next[demos.offsets[1:] - 1] = False
    t_arr = np.flatnonzero(has_next)
    return (
        t_arr,
        demos.option[t_arr],
        t_arr + 1,
        gamma ** demos.time[t_arr].astype(float) / demos.n_trajectories,
    )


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
    """Points (every sample), k-NN aggregation and the Q-feature basis Phi."""
    spec = spec_from_info(info)
    gamma = info["domain"]["gamma"]
    theta, vartheta = arrays["expert/theta"], arrays["expert/vartheta"]
    if fit_expert:
        theta, vartheta = fit_gaussian_expert(demos, spec, n_options=N_OPTIONS)
    theta, vartheta = theta.ravel(), vartheta.ravel()
    features = expert_features(demos.state, spec)
    policy = LinearGaussian(features, N_OPTIONS, spec.sigma2)
    n_features, n_theta = policy.n_features, policy.n_params
    T = len(demos.action)
    idx = np.arange(T)
    mu = gamma ** demos.time.astype(float) / demos.n_trajectories
    pi_omega = arrays["expert/pi_omega"]
    coords = car.normalise(demos.state)
    agg = NeighbourAggregation(coords, demos.option, N_OPTIONS, knn)
    nearest = agg.nearest(coords)  # the arrival states are points too: their neighbours are rows
    Pi, PiO = agg.operators(pi_omega, nearest)
    a1 = scaled_rows(policy.grad_log_prob(theta, demos.option, idx, demos.action).to_csr(), mu)  # X1^T
    beta_at_points = LinearSigmoid(features, N_OPTIONS).beta(vartheta, demos.option, idx)
    # the (n, f) feature table is not held through the factorisation (0.3 GB at 10^5 points and
    # 401 features): the termination gradients recompute it (0.7 s), and it is not stored
    del policy, features
    t_arr, w_arr, s_arr, mu1 = sample_arrivals(demos, gamma)
    B = agg.advantage_rows(w_arr, pi_omega[s_arr], at_rows(nearest, s_arr))
    del nearest

    def x2_factors() -> X2Factors:  # formed once the policy gradients are copied (row_space.py)
        term = LinearSigmoid(expert_features(demos.state, spec), N_OPTIONS)
        return term.grad_beta(vartheta, w_arr, s_arr), mu1, B

    constraints = FactoredConstraints(a1, x2_factors)
    del a1  # the reduced path frees the policy gradients once copied into its factorisation
    basis, basis_info = phase1_basis(constraints, Pi, PiO, rank_tol=rank_tol, path=path, max_bytes=max_bytes)
    out: Arrays = {
        "points/option": demos.option,
        "points/state": idx,
        "points/action": demos.action,
        "points/mu": mu,
        "points/beta": beta_at_points,
        "sample_point": idx,
        "arrivals/option": w_arr,
        "arrivals/state": s_arr,
        "arrivals/mu1": mu1,
        "arrivals/estimated": np.ones(len(t_arr), dtype=bool),
        "theta": theta,
        "vartheta": vartheta,
        "pi_omega_table": pi_omega,
        **basis,
    }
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
        "n_points": T,
        "n_theta": n_theta,
        "n_vartheta": N_OPTIONS * n_features,
        "n_arrivals": int(len(t_arr)),
        "arrivals_without_estimate": 0,
        **basis_info,
        "aggregation": f"knn ({knn})",
    }
    return out, out_info


# --- extend -------------------------------------------------------------------------------------------


SUPPORT_RADIUS_FACTOR = 2.0  # the support radius in median neighbour distances (docs/choices.md)
TERMINAL_RADIUS_FACTOR = 5.0  # the demonstrated absorbing states' radius, in support radii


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
    )


def extend_kernel(
    demos: Demonstrations,
    reward: np.ndarray,
    *,
    k: int,
    sigma_s: float,
    sigma_a: float,
    fill: str = "min",
    support_radius: float | None = None,
    support_share: float | None = None,
    state_scale: np.ndarray = STATE_SCALE,
    action_scale: float = ACTION_SCALE,
    actions: np.ndarray | None = None,
    state_bounds: np.ndarray | None = None,
) -> tuple[Arrays, dict]:
    """The kernel k-NN model over the demonstration points (states (T, d), actions (T,), the
    point rewards (T,)), merged over options by the points themselves.

    fill "min": off-support queries get the value below every demonstrated one (`RewardModel`),
    with `support_radius` (scaled state units) by default SUPPORT_RADIUS_FACTOR times the median
    distance between neighbouring demonstrations of one action; the absorbing states the
    demonstrations ended in are stored as the support of the terminal value; and a query (s, a)
    is off the support as well when a holds less than `support_share` (default 1/|A|; 0 turns
    the test off) of the k demonstrations nearest to s — a noisy expert's rare actions are not
    its support (docs/choices.md). fill "knn": the kernel average everywhere (the model before
    support tests). The controls (support indicator, -R) are stored as point values under
    "controls/". `actions` (the action set, default car's) and `state_bounds` (d, 2) are
    recorded for the model's input checks when given (car's are its own).
    """
    arrays = {"support_states": demos.state, "support_actions": demos.action.astype(float), "values": reward}
    arrays |= {f"controls/{c}": v for c, v in control_values(reward).items()}
    info = {
        "k": k,
        "sigma_s": sigma_s,
        "sigma_a": sigma_a,
        "state_scale": np.asarray(state_scale, float).tolist(),
        "action_scale": action_scale,
        "n_support": int(len(reward)),
        "method": fill,
        "controls": list(control_values(reward)),
    }
    if actions is not None:
        info["actions"] = np.asarray(actions, float).tolist()
    if state_bounds is not None:
        info["state_bounds"] = np.asarray(state_bounds, float).tolist()
    action_set = car.ACTIONS if actions is None else np.asarray(actions, float)
    if fill == "min":
        if support_radius is None:
            support_radius = SUPPORT_RADIUS_FACTOR * median_neighbour_distance(
                demos.state / np.asarray(state_scale, float), demos.action
            )
        arrays["terminal_states"] = demos.final_state[demos.absorbed.astype(bool)]
        share = 1.0 / len(action_set) if support_share is None else support_share
        info |= {
            "support_radius": float(support_radius),
            "terminal_radius": float(TERMINAL_RADIUS_FACTOR * support_radius),
            "support_share": float(share),
            "support_k": k,
        }
    models = kernel_reward_models(arrays, info)
    info["support_fraction_at_points"] = float(models["ocr-irl"].on_support(demos.state, demos.action).mean())
    info["ranking"] = {
        label: continuous_ranking(model, demos.state, demos.action, action_set)
        for label, model in models.items()
    }
    return arrays, info


def continuous_ranking(
    model: RewardModel, states: np.ndarray, actions: np.ndarray, action_set: np.ndarray = car.ACTIONS
) -> dict[str, float]:
    """At every demonstrated (s, a): does the model give a strictly larger reward than to every
    other action of `action_set` at s? {"strict", "tie"} fractions over the demonstration steps
    (tie: equal to the best other action)."""
    mine = model(states, actions)
    others = np.full(len(actions), -np.inf)
    for u in np.asarray(action_set, float):
        other = actions != u
        if other.any():
            others[other] = np.maximum(others[other], model(states[other], np.full(int(other.sum()), u)))
    return {"strict": float(np.mean(mine > others)), "tie": float(np.mean(mine == others))}


def reward_on_grid(
    model: RewardModel, size: int = 121, *, bounds: np.ndarray = car.BOUNDS, actions: np.ndarray = car.ACTIONS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model over a size x size grid of the 2-d state bounds (2, 2) (car's by default): x
    (size,), y (size,) and values (A, size, size) indexed [action, y, x], for the figure of
    the reward."""
    p, v = np.linspace(*bounds[0], size), np.linspace(*bounds[1], size)
    pp, vv = np.meshgrid(p, v)
    states = np.stack([pp.ravel(), vv.ravel()], axis=1)
    values = np.stack([model(states, np.full(len(states), u)).reshape(size, size) for u in actions])
    return p, v, values


def kernel_reward_models(arrays: Arrays, info: dict) -> dict[str, RewardModel]:
    """The recovered reward ("ocr-irl") and each control the `/extend` group stores ("support",
    "negated"; none in files written before them), as models that differ only in their values."""
    keys = {"ocr-irl": "values"} | {c: f"controls/{c}" for c in info.get("controls", [])}
    return {label: reward_model(arrays, info, values=key) for label, key in keys.items()}


def reward_model(arrays: Arrays, info: dict, *, values: str = "values") -> RewardModel:
    """A kernel `/extend` group (car on the hill's, or imported continuous data's: its action set
    and state bounds in info) as a callable R(states (m, d), actions (m,));
    `values` names the point values: the recovered reward or a control ("controls/support")."""
    return RewardModel(
        arrays["support_states"],
        arrays["support_actions"],
        arrays[values],
        state_scale=np.asarray(info["state_scale"]),
        action_scale=info["action_scale"],
        sigma_s=info["sigma_s"],
        sigma_a=info["sigma_a"],
        k=info["k"],
        support_radius=info.get("support_radius"),
        support_share=info.get("support_share"),
        support_k=info.get("support_k"),
        terminal_states=arrays["terminal_states"] if "terminal_states" in arrays else None,
        terminal_radius=info.get("terminal_radius"),
        admissible_actions=np.asarray(info.get("actions", car.ACTIONS), float),
        state_bounds=np.asarray(info.get("state_bounds", car.BOUNDS), float),
    )


# --- evaluate -----------------------------------------------------------------------------------------

Act = Callable[[np.ndarray, np.ndarray], np.ndarray]


def rollout(act: Act, starts: np.ndarray, *, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discounted original-reward returns (B,), trajectories (B, horizon + 1, 2) (the last state
    repeated after the end) and lengths (B,) of a policy `act(states, ids) -> actions`."""
    B = len(starts)
    traj = np.repeat(starts[:, None, :], horizon + 1, axis=1).astype(float)
    returns = np.zeros(B)
    lengths = np.full(B, horizon)
    alive = np.arange(B)
    s = starts.astype(float).copy()
    for t in range(horizon):
        if len(alive) == 0:
            break
        s2, r, done = car.step(s[alive], act(s[alive], alive))
        returns[alive] += car.GAMMA**t * r
        s[alive] = s2
        traj[alive, t + 1 :] = s2[:, None, :]
        lengths[alive[done]] = t + 1
        alive = alive[~done]
    return returns, traj, lengths


def greedy_act(q) -> Act:
    return lambda states, _ids: car.ACTIONS[q.greedy(states)]


# Greedy policies rolled out together (one integrator call per step for all of them): as many as
# memory allows — a refitted Q holds its own forests (tens of MB), a frozen one only leaf values.
ROLLOUT_BATCH = {"refit": 4, "frozen": 20}


def greedy_returns_batched(qs: list, starts: np.ndarray, *, horizon: int) -> np.ndarray:
    """(P, B) the discounted returns of the greedy policies of qs (P Q-functions) from each of the
    starts (B, 2), all P * B trajectories integrated in one batch (the integrator adapts its step
    per trajectory, so each return is the one `rollout` gives it alone). Q-functions on the same
    trees (a frozen FQI's iterations between two growths) share one traversal per step; each
    takes the mean of its own leaf values, as it would alone (B <= FlatForest.LARGE)."""
    B = len(starts)

    def act(states: np.ndarray, ids: np.ndarray) -> np.ndarray:
        actions = np.empty(len(ids))
        policy = ids // B
        groups: dict[tuple, list[int]] = {}
        for p in np.unique(policy):
            groups.setdefault(qs[p].trees(), []).append(int(p))
        for members in groups.values():
            rows = np.flatnonzero(np.isin(policy, members))
            leaves = qs[members[0]].leaves(states[rows])
            for p in members:
                mine = policy[rows] == p
                values = qs[p].values_at([None if x is None else x[mine] for x in leaves])
                actions[rows[mine]] = car.ACTIONS[np.argmax(values, axis=1)]
        return actions

    returns, _, _ = rollout(act, np.tile(starts, (len(qs), 1)), horizon=horizon)
    return returns.reshape(len(qs), B)


def expert_act(experts: OptionExperts) -> Act:
    """The noise-free FQI expert in call-and-return (its options switch exactly in G1)."""
    option: dict[str, np.ndarray] = {}

    def act(states: np.ndarray, ids: np.ndarray) -> np.ndarray:
        if "w" not in option:
            option["w"] = np.full(int(ids.max()) + 1 if len(ids) else 0, -1)
        w = option["w"]
        fresh = w[ids] < 0
        w[ids[fresh]] = experts.option_choice(states[fresh])
        switch = (w[ids] == 0) & experts.in_subgoal(states)
        w[ids[switch]] = 1
        return car.ACTIONS[experts.action_index(w[ids], states)]

    return act


def bc_act(theta: np.ndarray, vartheta: np.ndarray, spec: GaussianExpertSpec, experts: OptionExperts) -> Act:
    """Behavioural cloning: the fitted Gaussian means (the nearest admissible action), fitted sigmoid
    terminations (terminate when beta >= 1/2) and the expert's policy over options."""
    option: dict[str, np.ndarray] = {}
    th, vt = theta.reshape(N_OPTIONS, -1), vartheta.reshape(N_OPTIONS, -1)

    def act(states: np.ndarray, ids: np.ndarray) -> np.ndarray:
        phi = expert_features(states, spec)
        if "w" not in option:
            option["w"] = np.full(int(ids.max()) + 1 if len(ids) else 0, -1)
        w = option["w"]
        fresh = w[ids] < 0
        w[ids[fresh]] = experts.option_choice(states[fresh])
        running = w[ids]
        stop = np.einsum("nf,nf->n", phi, vt[running]) >= 0
        stop &= ~fresh
        w[ids[stop]] = experts.option_choice(states[stop])
        mean = np.einsum("nf,nf->n", phi, th[w[ids]])
        return np.where(mean >= 0, 4.0, -4.0)

    return act


def start_states(grid: int) -> np.ndarray:
    """(1 + grid^2, 2): the start state (-0.5, 0), then a grid over p in [-0.9, 0.9], v in [-2.7, 2.7]."""
    p, v = np.linspace(-0.9, 0.9, grid), np.linspace(-2.7, 2.7, grid)
    g = np.stack([x.ravel() for x in np.meshgrid(p, v, indexing="ij")], axis=1)
    return np.vstack([car.START[None, :], g])


def _car_run(task: tuple) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, int]]:
    """One evaluation run: its FQI samples, FQI with the original reward and with each extended
    reward (the recovered one, then the controls), the greedy policy's returns after every
    iteration (m, I) from the start and over the grid, and the recovered reward's policy's final
    trajectory from the start. A transition into an absorbing state adds gamma times the model's
    `terminal_value` of that state to an extended reward (0 at the absorbing states the
    demonstrations reached). Depends only on its own seed stream."""
    stream, samples, models, config, starts, horizon = task
    rng = np.random.default_rng(stream)
    s = rng.uniform(car.BOUNDS[:, 0], car.BOUNDS[:, 1], size=(samples, 2))
    a = rng.integers(2, size=samples)
    s2, rew, done = car.step(s, car.ACTIONS[a])
    rewards = [rew]
    for model in models:
        arrival = np.zeros(samples)
        arrival[done] = config.gamma * model.terminal_value(s2[done], gamma=config.gamma)
        rewards.append(model(s, car.ACTIONS[a]) + arrival)
    ret_start = np.zeros((len(rewards), config.iterations))
    ret_grid = np.zeros((len(rewards), config.iterations))
    final_q = None
    pending: list[tuple[int, int, object]] = []  # (reward, iteration, Q) awaiting their rollouts
    cap = ROLLOUT_BATCH[config.structure]

    def flush() -> None:
        returns = greedy_returns_batched([q for _, _, q in pending], starts, horizon=horizon)
        for (m, k, _), ret in zip(pending, returns, strict=True):
            ret_start[m, k - 1], ret_grid[m, k - 1] = ret[0], ret[1:].mean()
        pending.clear()

    for m, reward in enumerate(rewards):

        def record(k: int, qk, m=m) -> None:
            pending.append((m, k, qk))
            if len(pending) >= cap:
                flush()

        q = fitted_q_iteration(s, a, reward, s2, done, n_actions=2, config=config, rng=rng, callback=record)
        if m == 1:
            final_q = q
    if pending:
        flush()
    _, traj, length = rollout(greedy_act(final_q), starts[:1], horizon=horizon)
    return ret_start, ret_grid, (traj[0], int(length[0]))


def evaluate_car(
    demos_arrays: Arrays,
    demos_info: dict,
    models: dict[str, RewardModel],
    *,
    runs: int,
    iterations: int,
    samples: int,
    grid: int,
    n_jobs: int,
    seed: int,
    progress: Progress = _noop,
    fqi: str = "regrow",
    cluster: str | None = None,
) -> tuple[Arrays, dict]:
    """FQI with the original reward and with each extended reward of `models` (label -> model: the
    recovered reward first, then the controls); the expert and BC as references. `fqi` names
    the way the trees are grown (`stages.learners.fqi.LEARNERS`).

    Returns per run and FQI iteration the greedy policy's discounted return (original reward,
    horizon of the domain) from the start state and its mean over the grid of start states. Runs
    are independent, each with its own seed stream, and go to `n_jobs` processes or to the Dask
    cluster at `cluster` (`stages.common.parallel`): the results are the same either way.
    """
    horizon = demos_info["domain"]["horizon"]
    experts = experts_from_demos(demos_arrays)
    spec = spec_from_info(demos_info)
    starts = start_states(grid)
    labels = ["original", *models]
    ret_start = np.zeros((len(labels), runs, iterations))
    ret_grid = np.zeros((len(labels), runs, iterations))
    config = FQIConfig(iterations=iterations, n_jobs=1, gamma=demos_info["domain"]["gamma"], **LEARNERS[fqi])
    streams = np.random.SeedSequence(seed).spawn(runs)
    tasks = [(streams[r], samples, list(models.values()), config, starts, horizon) for r in range(runs)]
    finals = []
    for r, (start_r, grid_r, final) in enumerate(parallel_map(_car_run, tasks, jobs=n_jobs, cluster=cluster)):
        ret_start[:, r], ret_grid[:, r] = start_r, grid_r
        finals.append(final)
        progress((r + 1) / runs, f"{r + 1}/{runs} runs")
    last = finals[-1]
    references = []
    trajectories, lengths = [], []
    for act in (
        expert_act(experts),
        bc_act(demos_arrays["expert/theta"], demos_arrays["expert/vartheta"], spec, experts),
    ):
        returns, traj, length = rollout(act, starts, horizon=horizon)
        references.append((returns[0], returns[1:].mean()))
        trajectories.append(traj[0])
        lengths.append(length[0])
    trajectories.append(last[0])
    lengths.append(last[1])
    arrays = {
        "returns_start": ret_start,
        "returns_grid": ret_grid,
        "reference_start": np.array([x[0] for x in references]),
        "reference_grid": np.array([x[1] for x in references]),
        "trajectories": np.stack(trajectories),
        "trajectory_lengths": np.array(lengths, dtype=np.int64),
    }
    info = {
        "labels": labels,
        "references": ["expert", "bc"],
        "trajectory_labels": ["expert", "bc", "ocr-irl"],
        "noise": demos_info.get("noise"),
        "final_start_return": {lab: float(ret_start[i, :, -1].mean()) for i, lab in enumerate(labels)},
        "final_grid_return": {lab: float(ret_grid[i, :, -1].mean()) for i, lab in enumerate(labels)},
        "first_iteration_start_return": {
            lab: float(ret_start[i, :, 0].mean()) for i, lab in enumerate(labels)
        },
        "contrasts": {
            "start": contrasts(ret_start, labels, first=labels[1], mix_of=dict.fromkeys(labels, "")),
            "grid_last": contrasts(
                ret_grid[:, :, -1:], labels, first=labels[1], mix_of=dict.fromkeys(labels, "")
            ),
        },
        "expert_start_return": float(references[0][0]),
        "bc_start_return": float(references[1][0]),
        "expert_grid_return": float(references[0][1]),
        "bc_grid_return": float(references[1][1]),
    }
    return arrays, info
