"""The conventions recorders produce, accepted by `demos import`: the first step's option flag is
implied (a recorder writes False at reset, where no option ran before), and Minari's per-step
`terminations`/`truncations` give the episodes' ends without `offsets` or `terminated`."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.artifact import ArtifactError
from schemas.imports import read_minari, tabular_demonstrations
from tests.schemas.test_minari_import import record


def small_arrays() -> dict[str, np.ndarray]:
    """Three episodes of lengths 3, 2 and 4 over 5 states, two options; the first and third end in
    an absorbing state."""
    return {
        "offsets": np.array([0, 3, 5, 9]),
        "states": np.array([0, 1, 2, 3, 4, 0, 1, 2, 3]),
        "actions": np.array([1, 0, 1, 1, 0, 0, 1, 1, 0]),
        "options": np.array([0, 0, 1, 1, 1, 0, 0, 1, 1]),
        "option_terminations": np.array([1, 0, 1, 1, 0, 1, 0, 1, 0], bool),
        "terminated": np.array([True, False, True]),
    }


@pytest.mark.parametrize("flag", [True, False])
def test_the_first_steps_option_flag_is_implied_either_way(flag):
    arrays = small_arrays()
    arrays["option_terminations"][arrays["offsets"][:-1]] = flag
    demos, _, _, labelled, _ = tabular_demonstrations(arrays)
    assert labelled
    np.testing.assert_array_equal(demos.termination, [1, 0, 1, 1, 0, 1, 0, 1, 0])


def test_terminations_and_truncations_give_the_episodes_ends():
    arrays = small_arrays()
    per_step = {
        "terminations": np.array([0, 0, 1, 0, 0, 0, 0, 0, 1], bool),
        "truncations": np.array([0, 0, 0, 0, 1, 0, 0, 0, 0], bool),
    }
    given = {k: v for k, v in arrays.items() if k not in ("offsets", "terminated")} | per_step
    demos, *_ = tabular_demonstrations(given)
    np.testing.assert_array_equal(demos.offsets, arrays["offsets"])
    np.testing.assert_array_equal(demos.absorbed, arrays["terminated"])
    both, *_ = tabular_demonstrations(arrays | per_step)  # beside offsets: they agree
    np.testing.assert_array_equal(both.offsets, arrays["offsets"])
    truncated_only = given | {"truncations": per_step["terminations"] | per_step["truncations"]}
    truncated_only.pop("terminations")
    demos, *_ = tabular_demonstrations(truncated_only)
    np.testing.assert_array_equal(demos.offsets, arrays["offsets"])
    assert not demos.absorbed.any()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"offsets": np.array([0, 4, 5, 9])}, "offsets disagree"),
        ({"terminated": np.array([False, False, True])}, "terminated disagrees"),
        ({"terminations": np.array([0, 0, 1, 0, 1, 0, 0, 0, 0], bool)}, "the last step"),
        ({"terminations": np.zeros(8, bool)}, "terminations must be booleans of shape"),
    ],
)
def test_ends_that_disagree_or_leave_the_last_episode_open_are_refused(change, message):
    arrays = small_arrays() | {
        "terminations": np.array([0, 0, 1, 0, 0, 0, 0, 0, 1], bool),
        "truncations": np.array([0, 0, 0, 0, 1, 0, 0, 0, 0], bool),
    }
    with pytest.raises(ArtifactError, match=message):
        tabular_demonstrations(arrays | change)


def test_no_offsets_and_no_ends_is_refused():
    arrays = {k: v for k, v in small_arrays().items() if k != "offsets"}
    with pytest.raises(ArtifactError, match="no array 'offsets'"):
        tabular_demonstrations(arrays)


def test_a_minari_recorder_that_writes_false_at_reset_is_imported(tmp_path):
    path = record(
        tmp_path,
        "FrozenLake-v1",
        "lake/reset-false-v0",
        episodes=4,
        infos=lambda obs, t: {"option": int(obs) % 2, "option_terminated": t > 0 and t % 2 == 0},
    )
    arrays = read_minari(path)
    assert not arrays["option_terminations"][arrays["offsets"][:-1]].any()  # as recorded
    demos, *_ = tabular_demonstrations(arrays)
    t = demos.time
    np.testing.assert_array_equal(demos.termination, (t == 0) | (t % 2 == 0))


@pytest.mark.parametrize("continuous", [True, False])
def test_an_action_index_beyond_memory_is_refused_before_any_work(tmp_path, continuous):
    from tests.cli.conftest import invoke

    rng = np.random.default_rng(0)
    actions = rng.integers(0, 2, 40)
    actions[7] = 10**6  # one stray index: a (10^6, 10^6) one-hot table of the policy class
    states = rng.normal(size=(40, 2)) if continuous else rng.integers(0, 5, 40)
    np.savez(
        tmp_path / "d.npz",
        offsets=np.array([0, 20, 40]),
        states=states,
        actions=actions,
        terminated=np.zeros(2, bool),
    )
    result = invoke(["demos", "import", "d.npz", "--out", "d.h5"], tmp_path)
    assert result.exit_code == 2, result.stderr
    assert "1,000,001 actions" in result.stderr and "internal error" not in result.stderr
    assert not (tmp_path / "d.h5").exists()


def lengths_arrays(lengths) -> dict:
    """Demonstrations of the given episode lengths, without terminated or terminations."""
    T = int(np.sum(lengths))
    return {
        "offsets": np.concatenate([[0], np.cumsum(lengths)]),
        "states": np.arange(T) % 7,
        "actions": np.arange(T) % 2,
    }


def test_without_terminated_the_lengths_say_how_episodes_end():
    # lengths that vary, none shared at the longest: no time limit shows, every episode absorbed
    demos, *_, ends = tabular_demonstrations(lengths_arrays([12, 15, 11, 19, 14]))
    assert demos.absorbed.all() and ends == {"told_by": "the lengths", "absorbed": 5, "truncated": 0}
    # a balancing task: 19 episodes at the time limit, one fall
    demos, *_, ends = tabular_demonstrations(lengths_arrays([500] * 9 + [123] + [500] * 10))
    assert demos.absorbed.tolist() == [False] * 9 + [True] + [False] * 10
    assert ends == {"told_by": "the lengths", "absorbed": 1, "truncated": 19, "time_limit": 500}
    # two of 30 at the longest: below a tenth of the episodes, not a time limit
    demos, *_ = tabular_demonstrations(lengths_arrays([40, 40] + list(range(10, 38))))
    assert demos.absorbed.all()
    # three of 30: a time limit
    demos, *_ = tabular_demonstrations(lengths_arrays([40, 40, 40] + list(range(10, 37))))
    assert demos.absorbed.sum() == 27


@pytest.mark.parametrize("lengths", [[30], [20, 20, 20]], ids=["one episode", "equal lengths"])
def test_where_the_lengths_cannot_tell_the_import_is_refused_until_told(lengths):
    arrays = lengths_arrays(lengths)
    with pytest.raises(ArtifactError, match="--episode-ends absorbed"):
        tabular_demonstrations(arrays)
    for told in ("absorbed", "truncated"):
        demos, *_, ends = tabular_demonstrations(arrays, assume_ends=told)
        assert demos.absorbed.all() == (told == "absorbed") and ends["told_by"] == "--episode-ends"
    with pytest.raises(ArtifactError, match="drop the option"):
        tabular_demonstrations(arrays | {"terminated": np.zeros(len(lengths), bool)}, assume_ends="absorbed")


def test_the_import_says_how_episodes_ended_in_one_line(tmp_path):
    from tests.cli.conftest import invoke

    np.savez(tmp_path / "d.npz", **lengths_arrays([20, 20, 20]))
    refused = invoke(["demos", "import", "d.npz", "--out", "d.h5"], tmp_path)
    assert refused.exit_code == 1 and "--episode-ends" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1 and not (tmp_path / "d.h5").exists()
    told = invoke(["demos", "import", "d.npz", "--out", "d.h5", "--episode-ends", "truncated"], tmp_path)
    assert told.exit_code == 0, told.stderr
    assert "0 absorbed, 3 truncated (as --episode-ends says)" in told.stderr
