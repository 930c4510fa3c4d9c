"""Car on the hill's evaluation (paper section 7.2): FQI with the original reward, the recovered
one and its controls, the greedy policies rolled out on car's dynamics from the start and over a
grid of starts, beside the noise-free expert and behavioural cloning of the fitted expert."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from stages.common.arrays import Arrays, Progress, no_progress
from stages.common.parallel import parallel_map
from stages.domains.car_on_hill import dynamics as car
from stages.domains.car_on_hill.demos import GaussianExpertSpec, expert_features
from stages.domains.car_on_hill.experts import OptionExperts
from stages.domains.car_on_hill.stages import N_OPTIONS, experts_from_demos, spec_from_info
from stages.learners.contrasts import contrasts, first_against_rest
from stages.learners.fqi import LEARNERS, FQIConfig, fitted_q_iteration
from stages.method.extend import RewardModel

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
    rewards += [model.transition_reward(s, car.ACTIONS[a], s2, done, gamma=config.gamma) for model in models]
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
    progress: Progress = no_progress,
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
            "start": contrasts(ret_start, first_against_rest(labels)),
            "grid_last": contrasts(ret_grid[:, :, -1:], first_against_rest(labels)),
        },
        "expert_start_return": float(references[0][0]),
        "bc_start_return": float(references[1][0]),
        "expert_grid_return": float(references[0][1]),
        "bc_grid_return": float(references[1][1]),
    }
    return arrays, info
