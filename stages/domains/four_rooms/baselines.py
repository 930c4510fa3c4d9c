"""Baseline rewards for four rooms, as `/extend` groups that `evaluate` treats like OCR-IRL's.

- ME-IRL and LPAL use the known four-rooms model and one-hot state features; their reward is a
  state reward r(s), given to every action: R(s, a) = r(s).
- CR-IRL (Metelli et al. 2017) is OCR-IRL's own stages with the option structure removed: one
  option, no termination parameters (so no termination condition and no vartheta Hessian); with
  one option Phase 2 is CR-IRL's `Q - V`.
- Behavioural cloning is not a reward: `bc_policy` is the empirical policy, evaluated directly.
"""

from __future__ import annotations

import numpy as np

from stages.baselines import irl as bl
from stages.common.arrays import Arrays
from stages.domains.four_rooms.world import FourRooms
from stages.learners.rollouts import Demonstrations
from stages.method.expert import tabular_expert
from stages.method.extend_stage import extend_tables
from stages.method.phase1_stage import phase1_tabular
from stages.method.phase2_stage import phase2_features
from stages.method.select_stage import select_features


def _state_reward_tables(reward: np.ndarray, demos: Demonstrations, env: FourRooms) -> Arrays:
    S, A = env.n_states, env.n_actions
    table = np.repeat(reward[:, None], A, axis=1)
    visited = np.zeros((1, S, A), dtype=bool)
    visited[0, demos.state, demos.action] = True
    return {"reward_option": table[None], "reward": table, "visited": visited}


def _terminal_and_counts(demos: Demonstrations, env: FourRooms) -> tuple[np.ndarray, np.ndarray]:
    """The goal as the terminal state (S,) and the discounted demonstration counts c(s, a) (S, A)."""
    terminal = np.zeros(env.n_states, dtype=bool)
    terminal[env.goal_state] = True
    counts = bl.discounted_counts(
        demos.state,
        demos.action,
        demos.time,
        demos.n_trajectories,
        gamma=env.gamma,
        n_states=env.n_states,
        n_actions=env.n_actions,
    )
    return terminal, counts


def me_irl_four_rooms(demos: Demonstrations, env: FourRooms, *, l2: float) -> tuple[Arrays, dict]:
    terminal, counts = _terminal_and_counts(demos, env)
    res = bl.me_irl(env.transitions, np.eye(env.n_states), counts, gamma=env.gamma, terminal=terminal, l2=l2)
    info = {
        "method": "state-reward",
        "source": "me-irl",
        "features": "one-hot states",
        "l2": l2,
        "log_likelihood": res.log_likelihood,
        "iterations": res.iterations,
        "reward_min": float(res.reward.min()),
        "reward_max": float(res.reward.max()),
    }
    return _state_reward_tables(res.reward, demos, env), info


def lpal_four_rooms(demos: Demonstrations, env: FourRooms) -> tuple[Arrays, dict]:
    terminal, counts = _terminal_and_counts(demos, env)
    p0 = bl.start_distribution(demos.state[demos.offsets[:-1]], env.n_states)
    res = bl.lpal(
        env.transitions, np.eye(env.n_states), counts.sum(axis=1), p0, gamma=env.gamma, terminal=terminal
    )
    info = {
        "method": "state-reward",
        "source": "lpal",
        "features": "one-hot states",
        "lp_value": res.value,
        "support": int(np.sum(res.weights > 1e-9)),
        "reward_min": float(res.reward.min()),
        "reward_max": float(res.reward.max()),
    }
    return _state_reward_tables(res.reward, demos, env), info


def without_options(demos: Demonstrations) -> Demonstrations:
    """The same steps with one option that never terminates (b_t = 1 only at t = 0)."""
    return Demonstrations(
        offsets=demos.offsets,
        option=np.zeros_like(demos.option),
        state=demos.state,
        action=demos.action,
        termination=demos.time == 0,
        reward=demos.reward,
        final_state=demos.final_state,
        absorbed=demos.absorbed,
    )


def cr_irl_four_rooms(
    demos: Demonstrations, env: FourRooms, *, policy_features: np.ndarray, rank_tol: float, l2: float
) -> tuple[Arrays, dict]:
    """CR-IRL: phase 1, phase 2 and select on the demonstrations with the options removed."""
    flat = without_options(demos)
    S, A = env.n_states, env.n_actions
    placeholder = tabular_expert(
        np.zeros((1, S, A)), np.zeros((1, S)), np.zeros((S, 1)), temperature=1.0, temperature_omega=1.0
    )
    p1, i1 = phase1_tabular(
        flat,
        placeholder,
        gamma=env.gamma,
        rank_tol=rank_tol,
        policy_features=policy_features,
        l2=l2,
        terminations=False,
    )
    p2, i2 = phase2_features(p1, shaping="exact", range_tol=1e-10)
    p3, i3 = select_features(
        flat,
        p1,
        i1,
        p2["psi"],
        gamma=env.gamma,
        baseline="weighted",
        rule="dominant",
        tol=1e-6,
        hessian="theta",
        lambda_theta=None,
        lambda_vartheta=None,
    )
    arrays, i4 = extend_tables(
        env, p1, p3["reward"], n_options=1, fill="min", k=4, sigma_s=1.0, sigma_a=1.0, controls=False
    )
    info = {
        "method": "min",
        "source": "cr-irl",
        "phase1": {k: i1[k] for k in ("n_points", "n_theta", "rank", "p")},
        "phase2_features": i2["p2"],
        "kept": i3["kept"],
        "reward_min": i3["reward_min"],
        "reward_max": i3["reward_max"],
    } | {"visited": i4["visited"]}
    return arrays, info


def bc_policy(demos: Demonstrations, env: FourRooms) -> np.ndarray:
    """(S, A) the empirical policy: action frequencies per state, uniform where never visited."""
    counts = np.zeros((env.n_states, env.n_actions))
    np.add.at(counts, (demos.state, demos.action), 1.0)
    totals = counts.sum(axis=1, keepdims=True)
    return np.where(totals > 0, counts / np.where(totals > 0, totals, 1), 1.0 / env.n_actions)
