"""Extend as a stage (SPEC section 6): the recovered point reward, and its two controls, over
every (option, state, action) of a tabular domain (`extend_tables`) or as a kernel k-NN model
of a continuous one (`extend_kernel`), and a kernel model read back as a callable."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from stages.common.arrays import Arrays
from stages.learners.rollouts import Demonstrations
from stages.method.extend import (
    RewardModel,
    demonstrated_ranking,
    extend_tabular,
    median_neighbour_distance,
    merge_options,
    optimal_value_completion,
)


def control_values(reward: np.ndarray) -> dict[str, np.ndarray]:
    """The point values (n,) of the two controls every evaluation carries (SPEC section 6), extended
    exactly like the recovered reward (n,): the support indicator (0 at every point, so the
    extension alone decides) and -R."""
    return {"support": np.zeros_like(reward), "negated": -reward}


def extend_tables(
    env: Any,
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


SUPPORT_RADIUS_FACTOR = 2.0  # the support radius in median neighbour distances (docs/choices.md)


TERMINAL_RADIUS_FACTOR = 5.0  # the demonstrated absorbing states' radius, in support radii


# A demonstrated absorbing state counts as a demonstrated ending (worth 0 to a learner that
# arrives within the terminal radius) only where this many of the demonstrations' endings,
# itself included, lie within the terminal radius of it: confirmed by a second demonstration.
# A noisy expert's accidents end in scattered states (LunarLander's crashes), its goal where
# the others end too (landings come to rest on the pad). Choice seeds 0-9 of the suite (labels
# from the data's last reward, for the count only): LunarLander keeps 181 of 223 landings and
# 16 of 72 crashes, MountainCar 196 of 198 goal arrivals, Acrobot 194 of 200 (docs/choices.md).
ENDING_CONFIRMATIONS = 2


def confirmed_endings(ends: np.ndarray, *, state_scale: np.ndarray, radius: float) -> np.ndarray:
    """(m,) bool: the demonstrated absorbing states ends (m, d) that at least ENDING_CONFIRMATIONS
    of them (itself included) lie within `radius` of, in state units scaled by `state_scale`
    (d,), as `RewardModel.terminal_value` measures; every one when none is confirmed (one
    ending, or endings all apart: nothing tells a goal from an accident there)."""
    ends = np.asarray(ends, float)
    if len(ends) == 0:
        return np.zeros(0, dtype=bool)
    scaled = ends / np.asarray(state_scale, float)
    counts = cKDTree(scaled).query_ball_point(scaled, r=radius, return_length=True)
    confirmed = np.asarray(counts) >= ENDING_CONFIRMATIONS
    return confirmed if confirmed.any() else np.ones(len(ends), dtype=bool)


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
    state_scale: np.ndarray,
    action_scale: float,
    actions: np.ndarray,
    state_bounds: np.ndarray,
    record_space: bool = True,
    terminal_states: np.ndarray | None = None,
) -> tuple[Arrays, dict]:
    """The kernel k-NN model over the demonstration points (states (T, d), actions (T,), the
    point rewards (T,)), merged over options by the points themselves.

    fill "min": off-support queries get the value below every demonstrated one (`RewardModel`),
    with `support_radius` (scaled state units) by default SUPPORT_RADIUS_FACTOR times the median
    distance between neighbouring demonstrations of one action; the absorbing states the
    demonstrations ended in (or `terminal_states`, (m, d), where the caller says otherwise: an
    expert that avoids termination reached none by choice) are stored as the support of the
    terminal value; and a query (s, a)
    is off the support as well when a holds less than `support_share` (default 1/|A|; 0 turns
    the test off) of the k demonstrations nearest to s — a noisy expert's rare actions are not
    its support (docs/choices.md). fill "knn": the kernel average everywhere (the model before
    support tests). The controls (support indicator, -R) are stored as point values under
    "controls/". `actions` (the action set) and `state_bounds` (d, 2) are recorded for the model's
    input checks with `record_space` (a domain whose space is fixed, car on the hill, passes its
    own at every read instead: `reward_model`).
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
    if record_space:
        info["actions"] = np.asarray(actions, float).tolist()
        info["state_bounds"] = np.asarray(state_bounds, float).tolist()
    action_set = np.asarray(actions, float)
    if fill == "min":
        if support_radius is None:
            support_radius = SUPPORT_RADIUS_FACTOR * median_neighbour_distance(
                demos.state / np.asarray(state_scale, float), demos.action
            )
        ends = demos.final_state[demos.absorbed.astype(bool)] if terminal_states is None else terminal_states
        terminal_radius = TERMINAL_RADIUS_FACTOR * support_radius
        kept = confirmed_endings(ends, state_scale=state_scale, radius=terminal_radius)
        arrays["terminal_states"] = np.asarray(ends)[kept]
        share = 1.0 / len(action_set) if support_share is None else support_share
        info |= {
            "support_radius": float(support_radius),
            "terminal_radius": float(terminal_radius),
            "endings": {"demonstrated": len(ends), "confirmed": int(kept.sum())},
            "support_share": float(share),
            "support_k": k,
        }
    models = kernel_reward_models(arrays, info, actions=actions, bounds=state_bounds)
    info["support_fraction_at_points"] = float(models["ocr-irl"].on_support(demos.state, demos.action).mean())
    info["ranking"] = {
        label: continuous_ranking(model, demos.state, demos.action, action_set)
        for label, model in models.items()
    }
    return arrays, info


def continuous_ranking(
    model: RewardModel, states: np.ndarray, actions: np.ndarray, action_set: np.ndarray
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
    model: RewardModel, size: int = 121, *, bounds: np.ndarray, actions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model over a size x size grid of the 2-d state bounds (2, 2): x
    (size,), y (size,) and values (A, size, size) indexed [action, y, x], for the figure of
    the reward."""
    p, v = np.linspace(*bounds[0], size), np.linspace(*bounds[1], size)
    pp, vv = np.meshgrid(p, v)
    states = np.stack([pp.ravel(), vv.ravel()], axis=1)
    values = np.stack([model(states, np.full(len(states), u)).reshape(size, size) for u in actions])
    return p, v, values


def kernel_reward_models(
    arrays: Arrays, info: dict, *, actions: np.ndarray, bounds: np.ndarray
) -> dict[str, RewardModel]:
    """The recovered reward ("ocr-irl") and each control the `/extend` group stores ("support",
    "negated"; none in files written before them), as models that differ only in their values
    (`reward_model`: `actions` and `bounds` where the group records none)."""
    keys = {"ocr-irl": "values"} | {c: f"controls/{c}" for c in info.get("controls", [])}
    return {
        label: reward_model(arrays, info, values=key, actions=actions, bounds=bounds)
        for label, key in keys.items()
    }


def reward_model(
    arrays: Arrays, info: dict, *, values: str = "values", actions: np.ndarray, bounds: np.ndarray
) -> RewardModel:
    """A kernel `/extend` group (car on the hill's, or imported continuous data's: its action set
    and state bounds in info, else `actions` and `bounds`, the domain's own) as a callable
    R(states (m, d), actions (m,));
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
        admissible_actions=np.asarray(info.get("actions", actions), float),
        state_bounds=np.asarray(info.get("state_bounds", bounds), float),
    )
