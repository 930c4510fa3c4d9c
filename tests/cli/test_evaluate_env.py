"""`ocrirl evaluate --env` on a user's own demonstrations: what its help says each option applies
to, its one-line errors, its references (demonstrator, random policy, behavioural cloning) and
normalised returns, on slippery FrozenLake recorded here by a noisy value-iteration expert."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
import pytest
import typer

from ocrirl_cli.app import app
from stages.domains import DOMAINS, EvaluateOptions
from tests.cli.conftest import invoke

IMPORTED_STEPS = [("phase1.h5", ["phase1"]), ("phase2.h5", ["phase2"]), ("reward.h5", ["select"])]


def frozen_lake_policy(env: gym.Env, gamma: float = 0.99) -> np.ndarray:
    """(16,) the greedy actions of Q* on FrozenLake's own table, by value iteration."""
    P, S, A = env.unwrapped.P, env.observation_space.n, env.action_space.n
    v = np.zeros(S)
    for _ in range(2000):
        q = np.array(
            [
                [sum(p * (r + gamma * (0.0 if t else v[s2])) for p, s2, r, t in P[s][a]) for a in range(A)]
                for s in range(S)
            ]
        )
        v = q.max(axis=1)
    return q.argmax(axis=1)


def record_frozen_lake(episodes: int, noise: float, seed: int) -> dict[str, np.ndarray]:
    """The documented .npz arrays of a noisy optimal expert on slippery FrozenLake-v1 (one option)."""
    env = gym.make("FrozenLake-v1")
    policy = frozen_lake_policy(env)
    rng = np.random.default_rng(seed)
    states, actions, rewards, offsets, finals, terminated = [], [], [], [0], [], []
    for e in range(episodes):
        s, _ = env.reset(seed=seed * 1000 + e)
        done = False
        while not done:
            a = int(policy[s]) if rng.random() >= noise else int(rng.integers(4))
            s2, r, term, trunc, _ = env.step(a)
            states.append(s), actions.append(a), rewards.append(r)
            s, done = s2, term or trunc
        offsets.append(len(states)), finals.append(s), terminated.append(term)
    return {
        "offsets": np.array(offsets),
        "states": np.array(states),
        "actions": np.array(actions),
        "rewards": np.array(rewards, float),
        "final_states": np.array(finals),
        "terminated": np.array(terminated),
        "n_states": np.array(16),
        "n_actions": np.array(4),
    }


@pytest.fixture(scope="module")
def frozen_lake(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("frozen-lake")
    arrays = record_frozen_lake(40, 0.1, seed=0)
    np.savez(folder / "demos.npz", **arrays, state_features=np.eye(16)[:, :15] + 0.0)
    result = invoke(["demos", "import", "demos.npz", "--out", "demos.h5"], folder)
    assert result.exit_code == 0, result.stderr
    previous = "demos.h5"
    for out, args in [*IMPORTED_STEPS, ("model.h5", ["extend"])]:
        result = invoke(args + ["--in", previous, "--out", out], folder)
        assert result.exit_code == 0, (args, result.stderr)
        previous = out
    return folder


def evaluate_help() -> dict[str, str]:
    """Each option of `ocrirl evaluate` -> its help text, whitespace normalised."""
    command = typer.main.get_command(app).commands["evaluate"]
    return {
        p.opts[0]: " ".join((p.help or "").split()) for p in command.params if p.param_type_name == "option"
    }


def test_the_help_says_which_learners_read_each_option():
    helps = evaluate_help()
    for name in ("--episodes", "--alpha", "--temperature", "--gamma", "--max-steps"):
        assert helps[name].startswith(
            ("SARSA (four rooms, --env with discrete states)", "Four rooms and --env")
        ), (
            name,
            helps[name],
        )
    for name in ("--iterations", "--samples", "--fqi"):
        assert helps[name].startswith("FQI (car on the hill, --env with continuous states)"), (
            name,
            helps[name],
        )
    assert "SARSA for discrete observations, FQI for Box observations" in helps["--env"]
    assert "MODULE:ID imports MODULE first" in helps["--env"]


def test_the_help_gives_every_domain_its_own_default_number_of_runs():
    """The defaults the domains apply (each domain's evaluate_params), one by one in --runs' help."""
    named = {
        "four-rooms": "four rooms",
        "car-on-hill": "car on the hill",
        "tabular": "--env with discrete states",
        "continuous": "--env with continuous states",
    }
    runs_help = evaluate_help()["--runs"]
    for name, domain in DOMAINS.items():
        env = "X-v0" if name in ("tabular", "continuous") else None
        runs = domain.evaluate_params(EvaluateOptions(env=env))["runs"]
        assert f"{named[name]} {runs}" in runs_help, (name, runs, runs_help)


@pytest.mark.parametrize(
    "env, message",
    [
        ("NoSuchEnv-v0", "--env NoSuchEnv-v0: gymnasium cannot make it (NameNotFound"),
        ("no_such_module:Thing-v0", "--env no_such_module:Thing-v0: gymnasium cannot make it"),
        ("MountainCar-v0", "--env MountainCar-v0: the environment's observation space is Box"),
        ("CliffWalking-v1", "--env CliffWalking-v1 has 48 states and 4 actions, the demonstrations 16 and 4"),
    ],
)
def test_an_environment_that_does_not_fit_is_one_line_naming_it_once(frozen_lake, tmp_path, env, message):
    result = invoke(
        ["evaluate", "--in", str(frozen_lake / "model.h5"), "--out", "e.h5", "--env", env], tmp_path
    )
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1, result.stderr
    assert message in lines[0], lines[0]
    assert lines[0].count(f"--env {env}") == 1, lines[0]
    assert not (tmp_path / "e.h5").exists()


def test_an_environment_of_ones_own_module_is_found_on_pythonpath_only(frozen_lake, tmp_path, monkeypatch):
    """README: `--env MODULE:ID` imports MODULE, which registers ID; the module's folder must be on
    the path (here sys.path, as PYTHONPATH puts it there)."""
    (tmp_path / "my_lake_envs.py").write_text(
        "import gymnasium\n"
        'gymnasium.register(id="MyLake-v0", entry_point="gymnasium.envs.toy_text:FrozenLakeEnv", '
        "max_episode_steps=100)\n"
    )
    args = ["evaluate", "--in", str(frozen_lake / "model.h5"), "--env", "my_lake_envs:MyLake-v0"]
    args += ["--runs", "1", "--episodes", "3"]
    result = invoke([*args, "--out", "e.h5"], frozen_lake)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and "No module named 'my_lake_envs'" in lines[0]
    monkeypatch.syspath_prepend(str(tmp_path))
    result = invoke([*args, "--out", str(tmp_path / "e.h5")], frozen_lake)
    assert result.exit_code == 0, result.stderr
    from schemas.artifact import read_artifact

    info = read_artifact(tmp_path / "e.h5")["evaluate"].info
    assert info["env"] == "my_lake_envs:MyLake-v0" and info["dynamics"] == "transition table"


def evaluation_info(folder: Path, out: str, seed: int = 0) -> tuple[dict, str]:
    args = ["evaluate", "--in", "model.h5", "--out", out, "--env", "FrozenLake-v1", "--runs", "2"]
    result = invoke([*args, "--episodes", "20", "--seed", str(seed)], folder)
    assert result.exit_code == 0, result.stderr
    from schemas.artifact import read_artifact

    return read_artifact(folder / out)["evaluate"].info, " ".join(result.stderr.split())


def test_the_summary_gives_references_normalised_returns_and_terminations(frozen_lake):
    """The demonstrator's return is the mean of its episodes' reward sums (counted from the
    .npz here); random and BC are rolled out on 100 episodes; every condition's return is
    normalised against them over the last 10% and over training, and says how often episodes
    ended by termination. One seed in, the same numbers out."""
    info, text = evaluation_info(frozen_lake, "e1.h5")
    with np.load(frozen_lake / "demos.npz") as z:
        sums = np.add.reduceat(z["rewards"], z["offsets"][:-1])
    refs = info["references"]
    assert refs["demonstrator"]["mean_return"] == pytest.approx(sums.mean(), abs=1e-12)
    assert refs["random"]["episodes"] == refs["bc"]["episodes"] == 100
    assert refs["random"]["mean_return"] < refs["bc"]["mean_return"]  # BC of a good expert beats chance
    lo, hi = refs["random"]["mean_return"], refs["demonstrator"]["mean_return"]
    with h5py.File(frozen_lake / "e1.h5") as f:
        returns, terminated = f["evaluate/returns"][()], f["evaluate/terminated"][()]
    for i, label in enumerate(info["labels"]):
        by_hand = (returns[i, :, -2:].mean() - lo) / (hi - lo)  # 20 episodes: the last 10% is 2
        assert info["normalised_return"][label]["last_10_percent"] == pytest.approx(by_hand, abs=1e-12)
        assert info["terminated_share"][label]["over_training"] == pytest.approx(
            terminated[i].mean(), abs=1e-12
        )
    for row in (
        "demonstrator: mean return",
        "random policy: mean",
        "ocr-irl: normalised",
        "ended by termination",
    ):
        assert row in text, row  # (the table wraps its long labels)
    again, _ = evaluation_info(frozen_lake, "e2.h5")
    assert again["references"] == refs and again["normalised_return"] == info["normalised_return"]
    other, _ = evaluation_info(frozen_lake, "e3.h5", seed=1)
    assert other["references"]["random"] != refs["random"]


def test_without_rewards_in_the_import_there_is_no_normalised_return(frozen_lake, tmp_path):
    with np.load(frozen_lake / "demos.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "rewards"}
    np.savez(tmp_path / "demos.npz", **arrays)
    assert invoke(["demos", "import", "demos.npz", "--out", "demos.h5"], tmp_path).exit_code == 0
    previous = "demos.h5"
    for out, args in [*IMPORTED_STEPS, ("model.h5", ["extend"])]:
        assert invoke(args + ["--in", previous, "--out", out], tmp_path).exit_code == 0
        previous = out
    info, text = evaluation_info(tmp_path, "e.h5")
    assert info["references"]["demonstrator"]["mean_return"] is None
    assert all(
        v == {"last_10_percent": None, "over_training": None} for v in info["normalised_return"].values()
    )
    assert "n/a: demos import saw no rewards" in text


def test_dqn_is_refused_where_the_domain_learns_tables(frozen_lake, tmp_path):
    model = str(frozen_lake / "model.h5")
    args = ["evaluate", "--in", model, "--out", "e.h5", "--env", "FrozenLake-v1", "--learner", "dqn"]
    result = invoke(args, tmp_path)
    assert result.exit_code == 2, result.stderr
    assert "--learner dqn" in result.stderr and not (tmp_path / "e.h5").exists()


@pytest.mark.parametrize("option", ["--k", "--sigma-s", "--sigma-a"])
def test_kernel_settings_are_refused_where_no_kernel_extends(frozen_lake, tmp_path, option):
    """Imported tabular data extend by the share test and the fitted expert, without a kernel:
    its settings would be recorded and ignored, so they are a usage error naming the option."""
    args = ["extend", "--in", str(frozen_lake / "reward.h5"), "--out", "m.h5", option, "2"]
    result = invoke(args, tmp_path)
    assert result.exit_code == 2 and option in result.stderr and not (tmp_path / "m.h5").exists()
