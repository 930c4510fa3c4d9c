"""`demos import` of local Minari datasets recorded here with Minari's DataCollector: with and
without option labels in the step infos, and the spaces it refuses."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
import pytest

from schemas.artifact import ArtifactError
from schemas.imports import imported_demonstrations, read_minari, tabular_demonstrations
from tests.cli.conftest import invoke


def record(root: Path, env_id: str, dataset_id: str, *, episodes: int, infos=None, **kwargs) -> Path:
    """A dataset of `episodes` random-action episodes of env_id; `infos(obs, t)` adds step infos."""
    from minari import DataCollector

    class Label(gym.Wrapper):
        def reset(self, **kw):
            obs, info = self.env.reset(**kw)
            self.t = 0
            return obs, info | (infos(obs, 0) if infos else {})

        def step(self, action):
            obs, r, te, tr, info = self.env.step(action)
            self.t += 1
            return obs, r, te, tr, info | (infos(obs, self.t) if infos else {})

    with pytest.MonkeyPatch.context() as m:  # the collector's buffers and the dataset under root
        m.setenv("MINARI_DATASETS_PATH", str(root))
        env = DataCollector(
            Label(gym.make(env_id, **kwargs)), record_infos=infos is not None, data_format="hdf5"
        )
        env.action_space.seed(0)
        for e in range(episodes):
            env.reset(seed=e)
            done = False
            while not done:
                _, _, te, tr, _ = env.step(env.action_space.sample())
                done = te or tr
        env.create_dataset(dataset_id, eval_env=env_id, algorithm_name="random", description="a test")
    return root / dataset_id


def test_frozen_lake_without_labels_is_one_option(tmp_path):
    path = record(tmp_path, "FrozenLake-v1", "lake/random-v0", episodes=6)
    arrays = read_minari(path)
    demos, S, A, labelled, _ = tabular_demonstrations(arrays)
    assert (S, A, labelled) == (16, 4, False)
    assert demos.n_trajectories == 6 and (demos.option == 0).all()
    assert demos.termination[demos.offsets[:-1]].all() and demos.termination.sum() == 6
    result = invoke(["demos", "import", str(path), "--out", "d.h5"], tmp_path)
    assert result.exit_code == 0, result.stderr
    with h5py.File(tmp_path / "d.h5") as f:
        np.testing.assert_array_equal(f["demos/state"][()], arrays["states"])
        assert f["demos/expert/theta"].shape == (1, 16, 4)


def test_labels_come_from_the_step_infos(tmp_path):
    path = record(
        tmp_path,
        "FrozenLake-v1",
        "lake/labelled-v0",
        episodes=5,
        infos=lambda obs, t: {"option": int(obs) % 2, "option_terminated": t == 0 or t % 3 == 0},
    )
    arrays = read_minari(path)
    demos, _, _, labelled, _ = tabular_demonstrations(arrays)
    assert labelled
    np.testing.assert_array_equal(demos.option, demos.state % 2)  # the info that came with s_t
    t = demos.time
    np.testing.assert_array_equal(demos.termination, (t == 0) | (t % 3 == 0))


def test_box_observations_are_continuous_states_with_the_space_bounds(tmp_path):
    path = record(tmp_path, "MountainCar-v0", "car/random-v0", episodes=2, max_episode_steps=30)
    arrays = read_minari(path)
    box = gym.make("MountainCar-v0").observation_space
    np.testing.assert_array_equal(arrays["state_bounds"], np.stack([box.low, box.high], axis=1).astype(float))
    imported = imported_demonstrations(arrays)
    assert imported.continuous and imported.n_actions == 3 and imported.demos.state.shape == (60, 2)
    result = invoke(["demos", "import", str(path), "--out", "d.h5"], tmp_path)
    assert result.exit_code == 0, result.stderr
    with h5py.File(tmp_path / "d.h5") as f:
        assert f["demos/expert/theta"].shape == (1, 26, 3)  # 5 x 5 RBFs and a constant, 3 actions


def test_continuous_actions_are_refused_in_one_line_and_nothing_is_written(tmp_path):
    path = record(tmp_path, "Pendulum-v1", "box/random-v0", episodes=1, max_episode_steps=20)
    result = invoke(["demos", "import", str(path), "--out", "d.h5"], tmp_path)
    assert result.exit_code == 1 and "continuous actions are not supported" in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "d.h5").exists()


def test_a_folder_that_is_not_a_dataset_is_refused(tmp_path):
    with pytest.raises(ArtifactError, match="neither an .npz file nor a Minari dataset folder"):
        read_minari(tmp_path)


@pytest.mark.parametrize(
    "edit, message",
    [
        ("empty episode", "episode 1 has no step (actions of shape (0,))"),
        ("scalar actions", "episode 1 has no step (actions of shape ())"),
        ("one observation short", "episode 1: observations has shape"),
        ("rewards of another length", "episode 1: rewards has shape"),
        ("rewards of two dimensions", "episode 1: rewards has shape (11, 1)"),
        ("observations of another shape", "the episodes' observations differ in shape"),
        ("a scalar option label", "episode 1: the step infos' 'option' has shape ()"),
    ],
)
def test_a_malformed_episode_is_refused_in_one_line(tmp_path, edit, message):
    """Episodes whose arrays do not fit together (found by fuzzing, issue 22: each was an
    internal error) are refused by name, and nothing is written."""
    path = record(
        tmp_path,
        "FrozenLake-v1",
        "lake/labelled-v0",
        episodes=3,
        infos=lambda obs, t: {"option": int(obs) % 2, "option_terminated": t == 0},
    )
    with h5py.File(path / "data" / "main_data.hdf5", "r+") as f:
        episode = f["episode_1"]

        def replace(group, key, data):
            del group[key]
            group[key] = data

        if edit == "empty episode":
            for key in ("actions", "rewards", "terminations", "truncations"):
                replace(episode, key, episode[key][:0])
            replace(episode, "observations", episode["observations"][:1])
        elif edit == "scalar actions":
            replace(episode, "actions", episode["actions"][0])
        elif edit == "one observation short":
            replace(episode, "observations", episode["observations"][:-1])
        elif edit == "rewards of another length":
            replace(episode, "rewards", episode["rewards"][()].tolist() + [0])
        elif edit == "rewards of two dimensions":
            replace(episode, "rewards", episode["rewards"][()][:, None])
        elif edit == "observations of another shape":
            replace(episode, "observations", episode["observations"][()][:, None])
        else:
            replace(episode["infos"], "option", episode["infos"]["option"][0])
    result = invoke(["demos", "import", str(path), "--out", "d.h5"], tmp_path)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "d.h5").exists()
