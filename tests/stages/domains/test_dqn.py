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


def test_dqn_on_an_environment_trains_every_condition_and_reports_references(monkeypatch):
    from stages.domains.imported.continuous_env import env_dqn_evaluation

    monkeypatch.setattr("stages.learners.dqn.DQN_SETTINGS", SMALL)
    demos = balancing_demonstrations(4, seed=7)
    model = cart_pole_model(np.random.default_rng(0))
    arrays, info = env_dqn_evaluation(
        "CartPole-v1",
        demos,
        {"ocr-irl": model},
        gamma=0.9,
        runs=1,
        steps=300,
        checkpoints=2,
        rollouts=2,
        max_steps=30,
        seed=5,
        progress=lambda *a: None,
        has_rewards=True,
    )
    assert info["labels"] == ["env reward", "ocr-irl"] and arrays["returns"].shape == (2, 1, 2)
    assert np.isfinite(arrays["returns"]).all() and (arrays["returns"] > 0).all()  # CartPole: +1 a step
    assert info["references"]["bc"]["episodes"] == 2 and info["learner"].startswith("dqn")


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
