"""Imported tabular demonstrations on a gymnasium environment (`--env`): its transition table as
the model of `extend --complete optimal-value` (`env_model`), and `evaluate --env`: SARSA with the
environment's reward, the recovered one and its controls (`env_evaluation`), the EPIC distances
of the rewards to the environment's (`env_epic`), and where it has a table what the table says of
them: the values against its optimal advantage and the no-trap check (`env_diagnostics`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from stages.common.errors import UserError
from stages.domains.base import (
    Arrays,
    Progress,
    contrasts_with_env,
    demonstrator_reference,
    env_spaces,
    rollout_reference,
)
from stages.learners.rollouts import Demonstrations
from stages.learners.sarsa import SarsaConfig, rescale_to_default
from stages.method.support import (
    demonstrated_counts,
    expert_log_probability,
    expert_policy,
    terminal_values,
)


def env_model(env_id: str, n_states: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """The transitions P[s, a, s'] (S, A, S) and the absorbing states (S,) bool (those a
    terminating outcome reaches) of a toy-text environment's table (`stages.domains.envs.toy_text_table`);
    UserError when the environment has none or another size."""
    import gymnasium as gym

    from stages.domains.envs import toy_text_table

    check_env(env_id, n_states, n_actions)
    env = gym.make(env_id)
    table = toy_text_table(env)
    env.close()
    if table is None:
        raise UserError(
            f"--env {env_id}: not a toy-text environment with a transition table (FrozenLake, "
            "CliffWalking, Taxi); --complete optimal-value needs the model"
        )
    terminal = np.zeros(n_states, dtype=bool)
    terminal[table.next_state[table.terminated & (table.probability > 0)]] = True
    return table.transitions(), terminal


def check_env(env_id: str, n_states: int, n_actions: int) -> None:
    """UserError unless `env_id` makes a gymnasium environment with Discrete(S) observations and
    Discrete(A) actions matching the demonstrations' sizes."""
    from stages.domains.envs import discrete_sizes

    spaces = env_spaces(env_id)  # its UserError names --env already
    try:
        S, A = discrete_sizes(*spaces)
    except ValueError as e:
        raise UserError(f"--env {env_id}: {e}") from None
    if (S, A) != (n_states, n_actions):
        raise UserError(
            f"--env {env_id} has {S} states and {A} actions, the demonstrations {n_states} and {n_actions}"
        )


def env_evaluation(
    env_id: str,
    rewards: list[tuple[str, np.ndarray]],
    config: SarsaConfig,
    *,
    seed: int,
    progress: Progress,
    rescale: bool = True,
    ends: dict[str, np.ndarray] | None = None,
) -> tuple[Arrays, dict]:
    """SARSA on the gymnasium environment `env_id` with its own reward ("env reward") and with
    each (label, (S, A) table) reward, rescaled onto [-1, 0] (unless `rescale` is False: tables
    already placed against the absorbing value, `stages.method.support.termination_scaled`), and
    for each label in `ends`, its (S,) bool demonstrated endings (/extend's "ends"): a step into
    any other absorbing state costs that table an undemonstrated ending
    (`stages.method.support.terminal_values` at the learner's gamma); every
    episode scored by the environment's own return (`stages.domains.envs.sarsa_episodes_with_rewards`: on a
    toy-text environment's transition table, all conditions in one vectorised SARSA; otherwise
    stepping the environment with the table put in by `RecoveredReward`; info["dynamics"] says
    which). Conditions draw from their own seed streams: returns (m, runs, episodes), mean and
    std over runs (m, episodes), terminated (m, runs, episodes) bool (the episode ended by the
    environment's termination)."""
    from stages.common.report import last_tenth
    from stages.domains.envs import sarsa_episodes_with_rewards

    streams = np.random.SeedSequence(seed).spawn(1 + len(rewards))
    labels = ["env reward", *[label for label, _ in rewards]]
    tables: list[np.ndarray | None] = [None]
    scaling = {}
    for label, table in rewards:
        if rescale:
            rescaled, lo, hi = rescale_to_default(table)
            scaling[label] = {"from_min": lo, "from_max": hi, "to_min": -1.0, "to_max": 0.0}
        else:
            rescaled, lo, hi = table, float(table.min()), float(table.max())
            scaling[label] = {"from_min": lo, "from_max": hi, "to_min": lo, "to_max": hi, "as_extended": True}
        tables.append(rescaled)
    ends = ends or {}
    terminal = [None] + [
        terminal_values(ends[label], config.gamma) if label in ends else None for label, _ in rewards
    ]
    returns, terminated, dynamics = sarsa_episodes_with_rewards(
        env_id, tables, config, streams, progress=progress, terminal=terminal
    )
    ret = np.stack(returns)
    tail = last_tenth(config.episodes)
    info = {
        "labels": labels,
        "env": env_id,
        "dynamics": dynamics,
        "rescale": scaling,
        # what a step into an absorbing state no demonstration ended in costs, and which tables pay it
        "undemonstrated_end": {
            "value": float(terminal_values(np.zeros(1, bool), config.gamma)[0]),
            "labels": list(ends),
        },
        "final_mean_return": {lab: float(ret[i, :, -tail:].mean()) for i, lab in enumerate(labels)},
        "area_under_curve": {lab: float(ret[i].mean()) for i, lab in enumerate(labels)},
        "contrasts": contrasts_with_env(ret, labels),
    }
    arrays = {
        "returns": ret,
        "mean": ret.mean(axis=1),
        "std": ret.std(axis=1),
        "terminated": np.stack(terminated),
    }
    return arrays, info


def tabular_references(
    env_id: str,
    demos: Demonstrations,
    expert_probabilities: np.ndarray,
    *,
    episodes: int,
    max_steps: int,
    has_rewards: bool,
    rng: np.random.Generator,
) -> dict:
    """The references of a tabular evaluation (`stages.domains.base`): the demonstrator's mean
    return (from the import's rewards), and a uniformly random policy and BC (the most frequent
    demonstrated action at each demonstrated state, the fitted expert's most probable one
    elsewhere: `stages.learners.bc.tabular_bc_actions`; expert_probabilities (S, A)) rolled out
    for `episodes` episodes on the environment from the same reset seeds, drawn from rng."""
    import gymnasium as gym

    from stages.domains.envs import policy_episodes
    from stages.learners.bc import tabular_bc_actions

    S, A = expert_probabilities.shape
    seeds = [int(x) for x in rng.integers(2**31 - 1, size=episodes)]
    bc = tabular_bc_actions(demos.state, demos.action, expert_probabilities)

    def make_env():
        return gym.make(env_id)

    random_ret, random_end = policy_episodes(
        make_env, lambda x, idx: rng.integers(A, size=len(idx)), seeds, max_steps, dtype=np.int64
    )
    bc_ret, bc_end = policy_episodes(make_env, lambda x, idx: bc[x], seeds, max_steps, dtype=np.int64)
    return {
        "demonstrator": demonstrator_reference(demos, has_rewards),
        "random": rollout_reference(random_ret, random_end, "uniformly random actions"),
        "bc": rollout_reference(
            bc_ret,
            bc_end,
            "greedy: the most frequent demonstrated action, the fitted expert's elsewhere",
        ),
    }


def next_states(demos: Demonstrations) -> np.ndarray:
    """(T,) the state after each demonstrated step: the next step's state, or the episode's final
    state after its last step."""
    nxt = np.empty_like(demos.state)
    nxt[:-1] = demos.state[1:]
    last = demos.offsets[1:] - 1
    nxt[last] = demos.final_state
    return nxt


def finite_or_none(x: float) -> float | None:
    """x, or None where it is nan (an EPIC distance of a constant reward: JSON has no nan)."""
    return None if np.isnan(x) else float(x)


def env_epic(
    env_id: str, rewards: list[tuple[str, np.ndarray]], demos: Demonstrations, *, gamma: float
) -> dict | None:
    """The EPIC distance (stages.common.epic) of each (label, (S, A) table) reward to the environment's
    own expected reward R(s, a), under uniform coverage and under the demonstrations' own
    transitions; None when the environment exposes no transition table (`unwrapped.P`)."""
    import gymnasium as gym

    from stages.common.epic import empirical_coverage, epic_distance, reward_table_of

    env = gym.make(env_id)
    model = getattr(env.unwrapped, "P", None)
    S, A = env.observation_space.n, env.action_space.n
    env.close()
    if model is None:
        return None
    P, R = reward_table_of(model, S, A)
    own = (P * R).sum(axis=2)
    coverages = {
        "uniform": None,
        "demonstrations": empirical_coverage(demos.state, demos.action, next_states(demos), S, A),
    }
    return {
        name: {
            label: finite_or_none(epic_distance(table, own, gamma=gamma, coverage=c))
            for label, table in rewards
        }
        for name, c in coverages.items()
    }


def env_table(env_id: str):
    """The toy-text model `unwrapped.P` of the gymnasium environment `env_id`, its sizes and its
    `initial_state_distrib` (None where it has none), or None when it has no model."""
    import gymnasium as gym

    env = gym.make(env_id)
    model = getattr(env.unwrapped, "P", None)
    isd = getattr(env.unwrapped, "initial_state_distrib", None)
    S, A = int(env.observation_space.n), int(env.action_space.n)
    env.close()
    return None if model is None else (model, S, A, isd)


def fitted_expert_tables(demos_group: Any) -> tuple[np.ndarray, np.ndarray]:
    """(S, A) the fitted expert's action distribution pi-hat(a|s) = sum_w pi_Omega(w|s) pi_w(a|s)
    and its logarithm, from a /demos group's expert (`stages.method.support.expert_policy`)."""
    e = demos_group.info["expert"]
    args = (demos_group["expert/theta"], demos_group["expert/q_omega"])
    temperatures = {"temperature": e["temperature"], "temperature_omega": e["temperature_omega"]}
    return expert_policy(*args, **temperatures), expert_log_probability(*args, **temperatures)


def point_scores(art: Any) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """The scores of the demonstrated points of an artifact (`stages.common.values`): the
    recovered value R (/select/reward), -R, the point's demonstrated count, its share of its
    (option, state)'s demonstrated steps, and the fitted expert's log pi-hat(a|s); and the points'
    states and actions."""
    d, p1 = art["demos"], art["phase1"]
    S, A = d.info["domain"]["n_states"], d.info["domain"]["n_actions"]
    K = p1.info["policy"]["n_options"]
    w, s, a = (p1[f"points/{k}"] for k in ("option", "state", "action"))
    counts = demonstrated_counts(d["option"], d["state"], d["action"], n_options=K, n_states=S, n_actions=A)
    log_pi = fitted_expert_tables(d)[1]
    R = art["select"]["reward"]
    count = counts[w, s, a].astype(float)
    scores = {
        "R": R,
        "-R": -R,
        "count": count,
        "share": count / counts.sum(axis=2)[w, s],
        "log pi-hat": log_pi[s, a],
    }
    return scores, s, a


VALUE_BASE = ("count", "share", "log pi-hat")  # what R must add to (values_information's added_to)


def env_diagnostics(
    env_id: str,
    art: Any,
    rewards: list[tuple[str, np.ndarray]],
    *,
    gamma: float,
    ends: np.ndarray | None = None,
) -> dict:
    """What a toy-text environment's table says of the rewards (issue 27), {} without a table:
    "values_information" — the recovered values against its optimal advantage A* beside the
    counts' and log pi-hat's (`stages.common.values.values_information`); "traps" — per (label,
    (S, A) table) learner's reward, from how many states the task's own optimal policy reaches the
    goal and from how many of them the reward's optimal policy does not
    (`stages.common.tables.trapped_states`; with `ends` (S,) bool, /extend's demonstrated
    endings, an arrival in any other absorbing state costing what evaluate's learner pays), over
    every state and over the start states."""
    from stages.common.tables import no_trap_check, optimal_advantage
    from stages.common.values import values_information

    found = env_table(env_id)
    if found is None:
        return {}
    model, S, A, isd = found
    scores, s, a = point_scores(art)
    info = values_information(scores, optimal_advantage(model, S, A, gamma)[s, a], s, added_to=VALUE_BASE)
    starts = np.asarray(isd) > 0 if isd is not None else np.zeros(S, bool)
    check = no_trap_check(model, S, A, gamma)  # the task's own optimal policy solved once
    terminal = None if ends is None else terminal_values(ends, gamma)
    traps = {}
    for label, table in rewards:
        reached, trapped = check(table, terminal)
        traps[label] = {
            "reached": int(reached.sum()),
            "trapped": int(trapped.sum()),
            "start_states": int((reached & starts).sum()),
            "trapped_starts": int((trapped & starts).sum()),
        }
    return {"values_information": info, "traps": traps}
