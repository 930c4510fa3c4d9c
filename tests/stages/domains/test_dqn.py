"""`evaluate --env ... --learner dqn` (stable-baselines3, the sb3 extra, in the test extra): the
checkpoints score the greedy policy at their steps, one seed gives the same numbers, the
conditions train on their own rewards (the recovered one through `RecoveredReward`), and the
option reaches the learner."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import stages.domains.imported.continuous as continuous
from stages.domains.base import EvaluateOptions
from stages.learners.dqn import DQN_SETTINGS, dqn_learning_curve
from tests.stages.domains.test_continuous_evaluate import Group, balancing_demonstrations
from tests.stages.domains.test_reward_wrapper import cart_pole_model

SMALL = DQN_SETTINGS | {"learning_starts": 100, "train_freq": 8, "gradient_steps": 1, "buffer_size": 500}


class Counted(gym.Wrapper):
    """Counts the steps taken in the environment."""

    steps = 0

    def step(self, action):
        self.steps += 1
        return self.env.step(action)


def test_the_checkpoints_score_the_greedy_policy_at_their_steps_and_one_seed_repeats():
    def run():
        trained, at = [], []

        def make_env():
            trained.append(Counted(gym.make("CartPole-v1")))
            return trained[-1]

        def evaluate(act):
            at.append(trained[0].steps)
            actions = act(np.zeros((3, 4)))
            assert actions.shape == (3,) and set(actions.tolist()) <= {0, 1}
            return np.full(2, float(actions.sum())), np.array([True, False])

        returns, ended = dqn_learning_curve(
            make_env, evaluate, steps=600, checkpoints=3, seed=4, settings=SMALL
        )
        return returns, ended, at

    returns, ended, at = run()
    assert at == [200, 400, 600]  # each checkpoint after its share of the steps, in one learn call
    np.testing.assert_array_equal(ended, 0.5)
    again, _, _ = run()
    np.testing.assert_array_equal(returns, again)


def test_dqn_on_an_environment_trains_every_condition_and_reports_references(monkeypatch, tmp_path):
    """Real DQN trainings: every condition learns and scores, the references are rolled out, two
    processes give the same arrays as one, and SB3 leaves no log folder in the temporary
    directory."""
    from stages.domains.imported.continuous_env import env_dqn_evaluation

    monkeypatch.setattr("stages.learners.dqn.DQN_SETTINGS", SMALL)
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    demos = balancing_demonstrations(4, seed=7)
    model = cart_pole_model(np.random.default_rng(0))

    def evaluation(n_jobs):
        return env_dqn_evaluation(
            "CartPole-v1",
            demos,
            {"ocr-irl": model},
            gamma=0.9,
            runs=2,
            steps=300,
            checkpoints=2,
            rollouts=2,
            max_steps=30,
            seed=5,
            progress=lambda *a: None,
            has_rewards=True,
            n_jobs=n_jobs,
        )

    arrays, info = evaluation(1)
    assert info["labels"] == ["env reward", "ocr-irl"] and arrays["returns"].shape == (2, 2, 2)
    assert np.isfinite(arrays["returns"]).all() and (arrays["returns"] > 0).all()  # CartPole: +1 a step
    assert info["references"]["bc"]["episodes"] == 4 and info["learner"].startswith("dqn")
    assert list(tmp_path.iterdir()) == []
    in_processes, again = evaluation(2)
    for key in ("returns", "terminated_share"):
        np.testing.assert_array_equal(in_processes[key], arrays[key])
    assert again["references"] == info["references"]


def test_the_learner_option_reaches_dqn(monkeypatch):
    seen = {}

    def fake(env_id, demos, models, **kwargs):
        seen.update(kwargs)
        return {}, {}

    monkeypatch.setattr(continuous, "env_dqn_evaluation", fake)
    monkeypatch.setattr(continuous, "demos_from", lambda arrays: arrays)
    monkeypatch.setattr(continuous.ContinuousDomain, "reward_models", lambda self, extend: {})
    monkeypatch.setattr(continuous, "import_has_rewards", lambda demos: False)
    art = {"demos": Group(arrays={}, info={"domain": {"gamma": 0.9}}), "extend": Group(arrays={}, info={})}
    options = EvaluateOptions(env="CartPole-v1", learner="dqn", steps=1234, iterations=4, runs=2)
    continuous.ContinuousDomain().evaluate(art, options, seed=0, progress=lambda *a: None)
    assert seen["steps"] == 1234 and seen["checkpoints"] == 4 and seen["runs"] == 2
    options = EvaluateOptions(env="CartPole-v1", learner="dqn", jobs=3)
    continuous.ContinuousDomain().evaluate(art, options, seed=0, progress=lambda *a: None)
    assert seen["n_jobs"] == 3  # --jobs: the conditions' trainings in processes


def test_dqn_evaluation_seeds_progress_and_arrays_with_the_learner_replaced(monkeypatch):
    """env_dqn_evaluation with DQN and the rollouts replaced by recorders: each run's learner seed
    and greedy reset seeds drawn from its own stream of `seed` (a train and an evaluation child),
    the same reset seeds for every condition and the references' seeds all runs' in turn; the
    environment's own reward for "env reward" and `RecoveredReward` for each model; a progress
    report per checkpoint; each curve at its (condition, run); the references' rng its own stream,
    the demonstrator's return absent by default."""
    import stages.domains.envs as envs
    import stages.domains.imported.continuous_env as cenv
    import stages.learners.dqn as dqn
    from stages.domains.base import REFERENCE_STREAM

    trained, rolled, states = [], [], []

    def fake_curve(make_train_env, evaluate, *, steps, checkpoints, seed, settings, on_checkpoint):
        assert settings is dqn.DQN_SETTINGS  # CartPole: the zoo table here has none of its own
        trained.append((make_train_env(), steps, checkpoints, seed))
        for c in range(checkpoints):
            evaluate(lambda x: np.zeros(len(x), np.int64))
            on_checkpoint(c)
        j = len(trained)
        return np.arange(checkpoints) + 100.0 * j, np.full(checkpoints, j / 10)

    def fake_episodes(make_env, act, seeds, max_steps, dtype=float):
        rolled.append((list(seeds), max_steps))
        return np.asarray(seeds, float) % 7, np.zeros(len(seeds))

    real_refs = cenv.continuous_references

    def recording_refs(make_env, demos, **kwargs):
        states.append((kwargs["rng"].bit_generator.state, kwargs))
        return real_refs(make_env, demos, **kwargs)

    monkeypatch.setattr(dqn, "dqn_learning_curve", fake_curve)
    monkeypatch.setattr(envs, "policy_episodes", fake_episodes)
    monkeypatch.setattr(cenv, "continuous_references", recording_refs)
    model = cart_pole_model(np.random.default_rng(0))
    progress = []
    arrays, info = cenv.env_dqn_evaluation(
        "CartPole-v1",
        balancing_demonstrations(3, seed=7),
        {"ocr-irl": model},
        gamma=0.9,
        runs=2,
        steps=300,
        checkpoints=3,
        rollouts=2,
        max_steps=30,
        seed=5,
        progress=lambda fraction, what: progress.append((fraction, what)),
    )
    learner, bases = [], []
    for stream in np.random.SeedSequence(5).spawn(2):
        train_seed, eval_seed = stream.spawn(2)
        learner.append(int(np.random.default_rng(train_seed).integers(2**31 - 1)))
        bases.append(int(np.random.default_rng(eval_seed).integers(2**31 - 2)))
    assert [t[1:] for t in trained] == [(300, 3, learner[r]) for r in range(2) for _ in range(2)]
    for (env, *_), wrapped in zip(trained, [False, True, False, True], strict=True):
        assert isinstance(env, envs.RecoveredReward) == wrapped
        if wrapped:
            assert env.reward_function is model and env.gamma == 0.9
    evaluated = [([bases[r], bases[r] + 1], 30) for r in range(2) for _ in range(2) for _ in range(3)]
    assert rolled[:12] == evaluated
    # the references: random and BC rolled out from every run's reset seeds
    refs_seeds = [bases[0], bases[0] + 1, bases[1], bases[1] + 1]
    assert rolled[12:] == [(refs_seeds, 30)] * 2
    ((state, kwargs),) = states
    assert state == np.random.default_rng([5, REFERENCE_STREAM]).bit_generator.state
    assert kwargs["seeds"] == refs_seeds and kwargs["has_rewards"] is False
    total = 2 * 2 * 3
    assert progress == [(0.0, f"0/{total} checkpoints")] + [
        (i / total, f"{i}/{total} checkpoints, run {(i - 1) // 6 + 1}/2") for i in range(1, total + 1)
    ]
    # curve j (1-based, runs outer, conditions inner) at (condition, run)
    for j, (r, m) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)], start=1):
        np.testing.assert_array_equal(arrays["returns"][m, r], np.arange(3) + 100.0 * j)
        np.testing.assert_array_equal(arrays["terminated_share"][m, r], np.full(3, j / 10))
    assert info["env"] == "CartPole-v1" and info["labels"] == ["env reward", "ocr-irl"]
    assert info["learner"] == "dqn (stable-baselines3; settings: rl-baselines3-zoo MountainCar, the default)"


def test_the_zoos_settings_for_an_environment_reach_its_dqn_and_the_rest_get_the_default(monkeypatch):
    """`settings_for` names the zoo's settings by the environment's name without its version
    (LunarLander's for LunarLander-v3, with or without a module), DQN_SETTINGS for any other; and
    `env_dqn_evaluation` trains every condition with the environment's settings, saying which."""
    from stages.domains.imported import continuous_env
    from stages.learners import dqn

    assert dqn.settings_for("LunarLander-v3") == (
        "rl-baselines3-zoo LunarLander",
        dqn.ZOO_SETTINGS["LunarLander"],
    )
    assert dqn.settings_for("gymnasium.envs.box2d:LunarLander-v2")[1] is dqn.ZOO_SETTINGS["LunarLander"]
    assert dqn.settings_for("CartPole-v1")[1] is dqn.DQN_SETTINGS
    assert dqn.ZOO_SETTINGS["LunarLander"]["gradient_steps"] == -1  # the zoo's: one per step taken
    own = SMALL | {"learning_rate": 1e-3}
    monkeypatch.setitem(dqn.ZOO_SETTINGS, "CartPole", own)
    seen = []

    def curve(make_train_env, evaluate, *, steps, checkpoints, seed, settings, on_checkpoint):
        seen.append(settings)
        return np.zeros(checkpoints), np.zeros(checkpoints)

    monkeypatch.setattr("stages.learners.dqn.dqn_learning_curve", curve)
    _, info = continuous_env.env_dqn_evaluation(
        "CartPole-v1",
        balancing_demonstrations(2, seed=1),
        {"ocr-irl": cart_pole_model(np.random.default_rng(0))},
        gamma=0.9,
        runs=2,
        steps=300,
        checkpoints=2,
        rollouts=1,
        max_steps=10,
        seed=3,
        progress=lambda *a: None,
    )
    assert len(seen) == 4 and all(s is own for s in seen)
    assert info["learner"] == "dqn (stable-baselines3; settings: rl-baselines3-zoo CartPole)"
