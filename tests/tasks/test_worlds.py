"""The test gridworlds themselves: their tables against the rules written out step by step."""

from __future__ import annotations

import numpy as np

from tests.tasks.worlds import goal_probability, greedy_policy, gridworlds, trapped_starts


def test_keydoor_moves_turns_picks_up_and_opens_as_written():
    w = gridworlds.world("keydoor")
    pos = w._position(3, 2)  # the cell left of the door, facing east (heading 0)
    s = w.encode(pos, 0, 0, 0)
    ((_, s2, _, _),) = w.P[s][gridworlds.FORWARD]
    assert s2 == s  # the closed door blocks
    ((_, s2, _, _),) = w.P[s][gridworlds.TOGGLE]
    assert s2 == s  # no key: the door stays closed
    keyed = w.encode(pos, 0, 1, 0)
    ((_, opened, _, _),) = w.P[keyed][gridworlds.TOGGLE]
    assert opened == w.encode(pos, 0, 1, 1)
    ((_, through, _, _),) = w.P[opened][gridworlds.FORWARD]
    assert w.decode(through)[0] == w._position(3, 3)
    ((_, turned, _, _),) = w.P[s][gridworlds.LEFT]
    assert w.decode(turned)[1] == 3  # east -> north
    below_key = w.encode(w._position(3, 1), 3, 0, 0)  # under the key, facing north
    ((_, took, _, _),) = w.P[below_key][gridworlds.PICKUP]
    assert w.decode(took)[2] == 1


def test_the_task_reward_reaches_the_goal_from_every_start_and_a_constant_does_not():
    for name in ("tworooms", "keydoor", "lavacorridor", "keydoor-door-moved"):
        w = gridworlds.world(name)
        own = gridworlds.table_arrays(w.P, w.n_states, w.n_actions)[0]
        assert goal_probability(greedy_policy(own, w), w)[w.start_states].min() == 1.0
        assert len(trapped_starts(own, w)) == 0
        # a zero reward: every policy optimal, the lowest action (turn left) for ever
        assert len(trapped_starts(np.zeros_like(own), w)) == len(w.start_states)


def test_lava_ends_the_episode_as_a_failure_and_a_step_cost_seeks_it():
    w = gridworlds.world("lavacorridor")
    own = gridworlds.table_arrays(w.P, w.n_states, w.n_actions)[0]
    step_cost = np.full_like(own, -1.0)
    # a -1 step cost makes ending anywhere good: from the starts next to the lava it dives in
    assert len(trapped_starts(step_cost, w)) > 0
    assert len(trapped_starts(own, w)) == 0


def test_the_changed_worlds_agree_with_the_original_where_they_must():
    """The transfer suite's targets change only what they say: the start spread over the map keeps
    every transition; the moved door changes only the moves into or through the two door cells;
    the slip changes only forward moves, each keeping the original's outcome with probability 1 -
    slip; and one state numbering serves all (a reward recovered on one is read on the other)."""
    base = gridworlds.world("keydoor")
    anywhere = gridworlds.world("keydoor", starts="anywhere")
    moved = gridworlds.world("keydoor-door-moved")
    slippery = gridworlds.world("keydoor", slip=0.2)
    assert base.n_states == moved.n_states == anywhere.n_states == slippery.n_states
    assert anywhere.P == base.P and len(anywhere.start_states) > len(base.start_states)
    old_door, new_door = base._position(3, 3), base._position(2, 3)
    changed = 0
    for s in range(base.n_states):
        pos = base.decode(s)[0]
        for a in range(base.n_actions):
            outcome_base, outcome_moved = base.P[s][a], moved.P[s][a]
            if outcome_base != outcome_moved:
                changed += 1
                front = base.cell_of(pos) + gridworlds.HEADINGS[base.decode(s)[1]]
                touches = {
                    int(pos),
                    base._position(*front)
                    if base.grid[front[0], front[1]] != "#" or moved.grid[front[0], front[1]] != "#"
                    else -1,
                }
                assert touches & {old_door, new_door}, (s, a)
            (p, s2, r, d), *rest = slippery.P[s][a]
            if a != gridworlds.FORWARD or outcome_base[0][1] == s:
                assert slippery.P[s][a] == outcome_base
            else:
                assert (
                    (s2, r, d) == outcome_base[0][1:]
                    and np.isclose(p, 0.8)
                    and rest == [(0.2, s, 0.0, False)]
                )
    assert changed > 0
