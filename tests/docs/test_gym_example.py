"""The README's Taxi example runs as written (recording with Minari's DataCollector, import,
every stage, export, evaluate --env), and the wrapper and the export agree with the artifact."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
import pytest

from schemas import load_reward_model
from stages.domains.envs import RecoveredReward

ROOT = Path(__file__).resolve().parents[2]


def example_commands(script: str = "taxi.py") -> list[str]:
    """The lines of the README's bash block that runs docs/examples/SCRIPT (the pip line dropped,
    continuation lines joined)."""
    block = next(
        b
        for b in re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
        if f"docs/examples/{script}" in b
    )
    block = re.sub(r"\\\n\s*", " ", block)
    lines = [line.strip() for line in block.splitlines() if line.strip() and "pip install" not in line]
    return [line.replace("python3 docs/", f"{sys.executable} {ROOT}/docs/") for line in lines]


@pytest.fixture(scope="module")
def taxi(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("example")
    commands = example_commands()
    assert len(commands) == 8 and commands[-1].startswith("ocrirl evaluate")
    for command in commands:
        result = subprocess.run(["bash", "-c", command], cwd=folder, capture_output=True, text=True)
        assert result.returncode == 0, (command, result.stderr[-2000:])
    return folder / "taxi"


def test_the_example_writes_every_artifact(taxi):
    for name in ("demos.h5", "model.h5", "eval.h5", "reward.npz", "reward.png", "eval.png"):
        assert (taxi / name).exists(), name
    with h5py.File(taxi / "demos.h5") as f:
        assert f["demos/expert/theta"].shape == (2, 500, 6)  # the two labelled options
        assert set(np.unique(f["demos/option"][()])) == {0, 1}
    with h5py.File(taxi / "eval.h5") as f:
        returns = f["evaluate/returns"][()]
    assert returns.shape == (5, 5, 200)  # env reward, recovered, three controls


def test_export_and_wrapper_agree_with_the_artifact(taxi):
    with h5py.File(taxi / "model.h5") as f:
        table = f["extend/reward"][()]
    with np.load(taxi / "reward.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["reward"], table)
    env = RecoveredReward(gym.make("Taxi-v4"), load_reward_model(taxi / "model.h5"))
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=3)
    for _ in range(300):  # a random walk: every reward the wrapper gives is the table's
        a = int(rng.integers(6))
        obs2, r, terminated, truncated, info = env.step(a)
        assert r == table[obs, a] and "env_reward" in info
        obs = obs2
        if terminated or truncated:
            obs, _ = env.reset()


def test_the_wrapper_refuses_a_table_of_another_environment(taxi):
    with pytest.raises(ValueError, match=r"the reward table is \(500, 6\) but the environment has 16 states"):
        RecoveredReward(gym.make("FrozenLake-v1"), load_reward_model(taxi / "model.h5"))
    with pytest.raises(ValueError, match="tabular SARSA needs Discrete"):
        RecoveredReward(gym.make("MountainCar-v0"), load_reward_model(taxi / "model.h5"))


@pytest.fixture(scope="module")
def mountain_car(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("continuous-example")
    commands = example_commands("mountain_car.py")
    assert len(commands) == 8 and commands[-1].startswith("ocrirl evaluate")
    for command in commands:
        result = subprocess.run(["bash", "-c", command], cwd=folder, capture_output=True, text=True)
        assert result.returncode == 0, (command, result.stderr[-2000:])
    return folder / "mountain-car"


def test_the_continuous_example_runs_and_its_model_agrees_with_the_export(mountain_car):
    with h5py.File(mountain_car / "eval.h5") as f:
        assert f["evaluate/returns"].shape == (4, 3, 10)
    with (
        np.load(mountain_car / "reward.npz", allow_pickle=False) as z,
        h5py.File(mountain_car / "model.h5") as f,
    ):
        np.testing.assert_array_equal(z["values"], f["extend/values"][()])
        np.testing.assert_array_equal(z["support_states"], f["extend/support_states"][()])
    model = load_reward_model(mountain_car / "model.h5")
    env = RecoveredReward(gym.make("MountainCar-v0"), model)
    obs, _ = env.reset(seed=0)
    for a in (0, 1, 2, 2, 0):
        obs2, r, *_ = env.step(a)
        assert r == model(np.array([obs]), np.array([float(a)]))[0]
        obs = obs2


@pytest.mark.parametrize(
    "script, dataset", [("mountain_car.py", "mountaincar/pump-v0"), ("taxi.py", "taxi/expert-v0")]
)
def test_an_example_rerun_replaces_its_dataset_even_a_partial_one(tmp_path, monkeypatch, script, dataset):
    """Minari refuses an existing dataset id, and a failed create_dataset leaves a partial folder:
    each recorder removes its own dataset first, so a second run (over a planted partial folder)
    succeeds and leaves the dataset of that run alone."""
    import minari

    command = [sys.executable, str(ROOT / "docs" / "examples" / script), "--out", "x", "--episodes"]
    first = subprocess.run([*command, "1"], cwd=tmp_path, capture_output=True, text=True)
    assert first.returncode == 0, first.stderr[-2000:]
    folder = tmp_path / "x" / "datasets" / dataset
    (folder / "data").mkdir(exist_ok=True)
    (folder / "data" / "partial.hdf5").write_bytes(b"left by a failed create_dataset")
    second = subprocess.run([*command, "2"], cwd=tmp_path, capture_output=True, text=True)
    assert second.returncode == 0, second.stderr[-2000:]
    assert not (folder / "data" / "partial.hdf5").exists()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "x" / "datasets"))
    assert minari.load_dataset(dataset, download=False).total_episodes == 2
