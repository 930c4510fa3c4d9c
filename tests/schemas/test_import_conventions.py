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
    demos, _, _, labelled = tabular_demonstrations(arrays)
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
    np.savez(tmp_path / "d.npz", offsets=np.array([0, 20, 40]), states=states, actions=actions)
    result = invoke(["demos", "import", "d.npz", "--out", "d.h5"], tmp_path)
    assert result.exit_code == 2, result.stderr
    assert "1,000,001 actions" in result.stderr and "internal error" not in result.stderr
    assert not (tmp_path / "d.h5").exists()
