"""The default chain (`demos import` -> phase1 -> phase2 -> select -> extend) on the test
gridworlds, judged by what the reward's optimal policy does, solved exactly (tests/tasks/worlds.py)."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.artifact import read_artifact
from stages.common.tables import live_states
from stages.method import select as sel
from tests.cli.conftest import invoke
from tests.tasks.worlds import (
    Balance,
    ToyText,
    alive_probability,
    goal_probability,
    greedy_policy,
    grid_features,
    gridworlds,
    trapped_starts,
)


def default_chain(folder, arrays: dict, *, until: str = "extend") -> dict:
    """Run the default stages on demonstrations `arrays` (an .npz of `demos import`) in `folder`
    up to `until`; the artifacts read back, by stage."""
    np.savez(folder / "demos.npz", **arrays)
    steps = [
        ("demos", ["demos", "import", "demos.npz", "--out", "demos.h5"]),
        ("phase1", ["phase1", "--in", "demos.h5", "--out", "phase1.h5"]),
        ("phase2", ["phase2", "--in", "phase1.h5", "--out", "phase2.h5"]),
        ("select", ["select", "--in", "phase2.h5", "--out", "reward.h5"]),
        ("extend", ["extend", "--in", "reward.h5", "--out", "model.h5"]),
    ]
    out = {}
    for stage, args in steps:
        result = invoke(args, folder)
        assert result.exit_code == 0, f"{stage}: {result.stderr}"
        out[stage] = read_artifact(folder / args[-1])[stage]
        if stage == until:
            break
    return out


@pytest.mark.parametrize("memory", [False, True], ids=["option-of-state", "option-memory"])
def test_two_option_switch_at_a_subgoal_decides_by_theta_with_zero_termination_hessians(tmp_path, memory):
    """Options that switch deterministically at a sub-goal (tworooms' gap): the termination
    Hessians are exactly zero (every feature's Pi psi vanishes, Phase 1's termination condition
    holding at every arrival), so the default `--hessian both` keeps every feature with theta's
    dominant sign instead of dead-ending on the noise of their estimates (issue 28)."""
    w = gridworlds.world("tworooms")
    arrays = gridworlds.demonstrations(w, episodes=50, noise=0.1, seed=0, option_memory=memory)
    g = default_chain(tmp_path, arrays, until="select")["select"]
    assert g.info["termination_hessian_zero"] == g.info["p2"] > 0
    np.testing.assert_array_equal(g["trace_vartheta"], 0.0)
    assert (g["class_vartheta"] == sel.ZERO).all()
    theta_sign = np.where(g["class_theta"] == sel.NSD, 1.0, -1.0)
    np.testing.assert_array_equal(g["sign"], theta_sign)
    assert g.info["kept"] == g.info["p2"]


@pytest.mark.parametrize("name", ["tworooms", "keydoor", "lavacorridor"])
@pytest.mark.parametrize("drop", [(), ("terminated", "final_states")], ids=["as-recorded", "no-terminated"])
def test_the_default_reward_reaches_the_goal_from_every_start(tmp_path, name, drop):
    """The reward the default chain extends, solved exactly on the map's own table: its optimal
    policy reaches the goal from every start state the task's own reward's does. Without the
    terminated array (the arrays README's table lists first) the lengths say the episodes ended
    in an absorbing state, and the reward is placed for an expert that seeks termination (issue
    28: it used to be placed for one that avoids it, and never reached the goal)."""
    w = gridworlds.world(name)
    arrays = gridworlds.demonstrations(w, episodes=50, noise=0.1, seed=1)
    for key in drop:
        arrays.pop(key)
    g = default_chain(tmp_path, arrays)["extend"]
    assert g.info["termination"]["relation"] == "seeks"
    assert trapped_starts(g["reward"], w, ends=g["ends"]).tolist() == []


@pytest.mark.parametrize("drop", [(), ("terminated",)], ids=["as-recorded", "no-terminated"])
def test_one_fall_of_a_balancing_expert_keeps_the_pole_up(tmp_path, drop):
    """20 demonstrations of a balancing expert, 19 cut at the time limit and one fall: the
    relation is "avoids" (the majority), and the reward's optimal policy keeps the pole up from
    every position as long as the task's own reward's does. With 0.2.0's rule one fall made the
    relation "mixed", treated as seeking, every step negative, and the learner fell at once."""
    b = Balance()
    arrays = gridworlds.demonstrations(b, episodes=20, noise=0.1, seed=0, max_steps=40)
    assert arrays["terminated"].sum() == 1
    for key in drop:
        arrays.pop(key)
    g = default_chain(tmp_path, arrays)["extend"]
    assert g.info["termination"]["relation"] == "avoids"
    own = gridworlds.table_arrays(b.P, b.n_states, b.n_actions)[0]
    best = alive_probability(greedy_policy(own, b), b)[1:-1]
    mine = alive_probability(greedy_policy(g["reward"], b), b)[1:-1]
    assert best.min() > 0.5
    np.testing.assert_array_less(0.9 * best, mine)


@pytest.mark.parametrize("name, seed", [("keydoor", 0), ("keydoor", 1), ("tworooms", 0)])
def test_no_trap_at_states_no_demonstration_visited(tmp_path, name, seed):
    """From every state of the map (every cell, heading, key and door; most never demonstrated)
    from which the task's own reward's optimal policy reaches the goal, the default reward's does
    too, and so do the controls': the undemonstrated states' rows are the fitted expert's
    log-probability. 0.2.0 copied the rows of the nearest demonstrated states there, which put
    turning in place on the support and moving off it: 9 and 12 trapped states on these keydoor
    seeds (issue 27)."""
    w = gridworlds.world(name)
    arrays = gridworlds.demonstrations(w, episodes=50, noise=0.1, seed=seed)
    g = default_chain(tmp_path, arrays)["extend"]
    visited = np.zeros(w.n_states, bool)
    visited[arrays["states"]] = True
    everywhere = np.flatnonzero(live_states(w.P, w.n_states, w.n_actions))
    assert (~visited[everywhere]).sum() > len(everywhere) / 2  # most states held out
    for label in ("reward", *(f"controls/{c}" for c in ("support", "negated"))):
        assert trapped_starts(g[label], w, everywhere, g["ends"]).tolist() == [], label


def test_evaluate_on_the_environment_reports_traps_and_what_the_values_know(tmp_path):
    """`evaluate --env gridworlds:KeyDoor-v0` (a user's module:EnvId with a toy-text table): the
    no-trap check of every learner's reward against the map's own, and the AUC of the recovered
    values, counts, shares and log pi-hat against the optimal advantage, in /evaluate's info."""
    w = gridworlds.world("keydoor")
    default_chain(tmp_path, gridworlds.demonstrations(w, episodes=30, noise=0.1, seed=0))
    args = ["evaluate", "--in", "model.h5", "--out", "eval.h5", "--env", "gridworlds:KeyDoor-v0"]
    result = invoke([*args, "--runs", "1", "--episodes", "3"], tmp_path)
    assert result.exit_code == 0, result.stderr
    info = read_artifact(tmp_path / "eval.h5")["evaluate"].info
    traps = info["traps"]["ocr-irl"]
    assert traps["trapped"] == 0 and traps["start_states"] == len(w.start_states)
    assert traps["reached"] == int(live_states(w.P, w.n_states, w.n_actions).sum())
    scores = info["values_information"]["scores"]
    assert set(scores) == {"R", "-R", "count", "share", "log pi-hat"}
    assert scores["share"]["auc"]["value"] > 0.9  # the share knows the noisy expert's actions
    assert "trapped states" in result.stderr


def test_slippery_frozenlake_keeps_the_noisy_experts_random_actions_off_the_support(tmp_path):
    """200 demonstrations of slippery FrozenLake by a planned expert with 10% random actions: the
    share test keeps the random ones off the support, and the reward's optimal policy reaches the
    goal from the start as often as the task's own optimal policy (0.82). With every demonstrated
    action on the support (no share test) the support holds the random actions that lead into
    holes, and its optimal policy reaches the goal 2% of the time."""
    lake = ToyText("FrozenLake-v1", grid_features(4, 4), map_name="4x4", is_slippery=True)
    arrays = gridworlds.demonstrations(lake, episodes=200, noise=0.1, seed=0)
    g = default_chain(tmp_path, arrays)["extend"]
    own = gridworlds.table_arrays(lake.P, 16, 4)[0]
    best = goal_probability(greedy_policy(own, lake), lake)[0]
    mine = goal_probability(greedy_policy(g["reward"], lake), lake)[0]
    assert best > 0.8 and mine >= 0.95 * best
    assert g.info["support_pairs"]["kept"] < g.info["support_pairs"]["visited"]


def test_an_ending_no_demonstration_showed_costs_enough_to_walk_round_the_lava(tmp_path):
    """LavaCorridor: from every state of the map (every cell and heading, the row the expert
    never walked included) the reward's optimal policy reaches the goal when a step into an
    absorbing state no demonstration ended in costs what evaluate's learner pays (/extend's
    "ends", `terminal_values`). With every ending worth 0 instead (the table alone), the cells
    of the never-walked row that face the lava step into it: one step ends the costs sooner
    than the way round (2 and 4 states on these seeds). Beside the route the fitted expert's
    rows already lead back to it."""
    w = gridworlds.world("lavacorridor")
    everywhere = np.flatnonzero(live_states(w.P, w.n_states, w.n_actions))
    rows = w.cell_of(w.decode(everywhere)[0])[:, 0]
    for seed in (0, 1):
        arrays = gridworlds.demonstrations(w, episodes=50, noise=0.1, seed=seed)
        (tmp_path / str(seed)).mkdir()
        g = default_chain(tmp_path / str(seed), arrays)["extend"]
        ends = g["ends"]
        goal = np.flatnonzero(w.grid[tuple(w.cell_of(w.decode(np.arange(w.n_states))[0]).T)] == "G")
        assert ends.any() and set(np.flatnonzero(ends)) <= set(goal)  # the goal, with a heading
        for label in ("reward", "controls/support", "controls/negated"):
            assert trapped_starts(g[label], w, everywhere, ends).tolist() == [], label
        trapped = trapped_starts(g["reward"], w, everywhere)
        assert len(trapped) > 0
        assert set(w.cell_of(w.decode(trapped)[0])[:, 0]) == {1}  # the row the expert never walked
        beside = everywhere[rows >= 2]
        assert trapped_starts(g["reward"], w, beside).tolist() == []


def test_an_undemonstrated_ending_costs_less_than_never_ending(tmp_path):
    """KeyDoor's right room without the key (no start reaches it; the door opens only with the
    key): the goal is the only ending left, and no demonstration ended there without the key.
    The cost of an undemonstrated ending is below that of staying on the support for ever, so
    the reward's optimal policy still goes to the goal from every such state; a kernel model's
    cost, an eternity off the support (fill / (1 - gamma)), would keep it away for ever."""
    w = gridworlds.world("keydoor")
    arrays = gridworlds.demonstrations(w, episodes=50, noise=0.1, seed=0)
    g = default_chain(tmp_path, arrays)["extend"]
    pos, _, key, door = w.decode(np.arange(w.n_states))
    cells = w.cell_of(pos)
    no_key = (cells[:, 1] > 3) & (key == 0) & (door == 0) & (w.grid[cells[:, 0], cells[:, 1]] == ".")
    states = np.flatnonzero(no_key & live_states(w.P, w.n_states, w.n_actions))
    assert len(states) >= 40 and not g["ends"][states].any()
    assert trapped_starts(g["reward"], w, states, g["ends"]).tolist() == []
    _, moves, going_on = gridworlds.table_arrays(w.P, w.n_states, w.n_actions)
    eternity = np.where(g["ends"], 0.0, -1.0 / (1.0 - 0.99))
    reward = g["reward"] + 0.99 * (moves - going_on) @ eternity
    assert set(trapped_starts(reward, w, states).tolist()) == set(states.tolist())


def test_the_lava_corridors_reward_reaches_the_goal_from_other_starts_and_round_the_moved_lava(tmp_path):
    """The reward recovered on LavaCorridor, with its undemonstrated-ending cost, solved exactly
    on changed layouts (the transfer suite's cases): from every start spread over the map
    (LavaCorridorAnywhere, every floor cell and heading) it reaches the goal, where the table
    alone traps the never-walked row facing the lava; with the lava strip moved one cell along
    (LavaCorridorMoved) it reaches the goal from every start of the map. It does not know the
    moved lava: from the one cell above the new lava where the expert used to step down, it steps
    in (the expert's action, now wrong), so every state of the moved map is not asked."""
    w = gridworlds.world("lavacorridor")
    anywhere = gridworlds.world("lavacorridor", starts="anywhere")
    moved = gridworlds.world("lavacorridor-moved")
    for seed in (0, 1):
        (tmp_path / str(seed)).mkdir()
        arrays = gridworlds.demonstrations(w, episodes=50, noise=0.1, seed=seed)
        g = default_chain(tmp_path / str(seed), arrays)["extend"]
        assert len(anywhere.start_states) > 4 * len(w.start_states)
        assert trapped_starts(g["reward"], anywhere, ends=g["ends"]).tolist() == []
        assert len(trapped_starts(g["reward"], anywhere)) > 0  # every ending worth 0: traps
        assert trapped_starts(g["reward"], moved, ends=g["ends"]).tolist() == []
