"""`evaluate --env` of imported continuous demonstrations hands every learner option to FQI; the
default RBF grid of continuous imports by dimension."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import stages.domains.imported.continuous as continuous
from stages.domains.base import EvaluateOptions


class Group(SimpleNamespace):
    def __getitem__(self, key):
        return self.arrays[key]


@pytest.mark.parametrize("fqi", ["refit", "regrow"])
def test_the_fqi_option_reaches_the_learner(monkeypatch, fqi):
    seen = {}

    def fake(env_id, demos, models, **kwargs):
        seen.update(kwargs)
        return {}, {}

    monkeypatch.setattr(continuous, "env_fqi_evaluation", fake)
    monkeypatch.setattr(continuous, "demos_from", lambda arrays: arrays)
    monkeypatch.setattr(continuous.ContinuousDomain, "reward_models", lambda self, extend: {})
    art = {
        "demos": Group(arrays={}, info={"domain": {"gamma": 0.9}}),
        "extend": Group(arrays={}, info={}),
    }
    options = EvaluateOptions(env="MountainCar-v0", fqi=fqi, iterations=3, runs=2)
    continuous.ContinuousDomain().evaluate(art, options, seed=0, progress=lambda *a: None)
    assert seen["fqi"] == fqi and seen["iterations"] == 3 and seen["runs"] == 2
    assert np.isclose(seen["gamma"], 0.9)


def test_the_default_rbf_grid_is_the_largest_within_its_budget():
    for d in range(1, 14):
        n = continuous.default_rbf_per_dim(d)
        assert 2 <= n <= continuous.RBF_PER_DIM
        assert n**d <= continuous.DEFAULT_FEATURES or n == 2
        assert n == continuous.RBF_PER_DIM or (n + 1) ** d > continuous.DEFAULT_FEATURES
    assert [continuous.default_rbf_per_dim(d) for d in (2, 4, 6)] == [5, 5, 3]


def balancing_demonstrations(episodes: int, seed: int):
    """CartPole episodes of a simple balancing rule (push towards the pole's fall), with rewards."""
    import gymnasium as gym

    from stages.learners.rollouts import Demonstrations

    env = gym.make("CartPole-v1")
    states, actions, rewards, offsets, finals, absorbed = [], [], [], [0], [], []
    for e in range(episodes):
        s, _ = env.reset(seed=seed + e)
        for _ in range(60):
            a = int(s[2] + 0.5 * s[3] > 0)
            states.append(s), actions.append(a)
            s, r, terminated, truncated, _ = env.step(a)
            rewards.append(r)
            if terminated:
                break
        offsets.append(len(states)), finals.append(s), absorbed.append(terminated)
    T = len(states)
    return Demonstrations(
        offsets=np.array(offsets),
        option=np.zeros(T, np.int64),
        state=np.array(states, float),
        action=np.array(actions, np.int64),
        termination=np.isin(np.arange(T), offsets[:-1]),
        reward=np.array(rewards),
        final_state=np.array(finals, float),
        absorbed=np.array(absorbed),
    )


def test_fqi_on_an_environment_reports_references_and_paced_progress():
    """Progress at the start, after each run's samples, after every FQI iteration of every
    condition (in two processes after each fit) and after the references, its fraction rising
    to 1; the references (demonstrator from the rewards, random and BC from the greedy policies'
    reset seeds) and the last 10% of the iterations; one seed in, the same numbers out, in one
    process or two."""
    from stages.domains.imported.continuous_env import env_fqi_evaluation
    from tests.stages.domains.test_reward_wrapper import cart_pole_model

    demos = balancing_demonstrations(4, seed=7)
    model = cart_pole_model(np.random.default_rng(0))
    calls = []

    def run(progress, n_jobs=1):
        return env_fqi_evaluation(
            "CartPole-v1",
            demos,
            {"ocr-irl": model},
            gamma=0.9,
            runs=2,
            iterations=3,
            samples=60,
            rollouts=2,
            max_steps=40,
            n_jobs=n_jobs,
            seed=5,
            progress=progress,
            fqi="regrow",
            has_rewards=True,
        )

    arrays, info = run(lambda fraction, what="": calls.append((fraction, what)))
    assert len(calls) == 1 + 2 + 2 * 2 * 3 + 1
    fractions = [f for f, _ in calls]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0 and all(np.diff(fractions) >= -1e-12)
    assert [w for _, w in calls[1:5]] == [  # every run's samples, then the fits
        "0/12 FQI iterations, run 1/2",
        "0/12 FQI iterations, run 2/2",
        "1/12 FQI iterations, run 1/2",
        "2/12 FQI iterations, run 1/2",
    ]
    refs = info["references"]
    sums = np.add.reduceat(demos.reward, demos.offsets[:-1])
    assert refs["demonstrator"]["mean_return"] == pytest.approx(sums.mean(), abs=1e-12)
    assert refs["random"]["episodes"] == refs["bc"]["episodes"] == 4  # 2 runs x 2 greedy episodes
    assert refs["bc"]["mean_return"] > refs["random"]["mean_return"]
    np.testing.assert_allclose(
        info["final_mean_return"]["ocr-irl"], arrays["returns"][1, :, -1].mean(), atol=1e-12
    )
    assert arrays["terminated_share"].shape == (2, 2, 3)
    again = run(lambda *a: None)[1]
    assert again["references"] == refs and again["normalised_return"] == info["normalised_return"]
    # in two processes, one (run, condition) fit each at a time: the same arrays, and progress
    # after each fit for all its iterations, still rising to 1
    calls.clear()
    arrays2, info2 = run(lambda fraction, what="": calls.append((fraction, what)), n_jobs=2)
    for key in arrays:
        np.testing.assert_array_equal(arrays2[key], arrays[key], strict=True)
    assert info2 == info
    assert len(calls) == 1 + 2 + 2 * 2 * 3 + 1 and calls[-1][0] == 1.0
    assert all(np.diff([f for f, _ in calls]) >= -1e-12)


def test_fqi_evaluation_hands_fqi_its_configuration_and_summarises_every_iteration(monkeypatch):
    """FQI gets the discount, the jobs and the learner `fqi` names, the demonstrations' and the
    random transitions with each reward, and the number of actions; the references are rolled out
    from every run's greedy reset seeds; the arrays are the returns with their mean and spread over
    runs, the info their last tenth and mean over the iterations per condition."""
    import stages.domains.imported.continuous_env as cenv
    import stages.learners.fqi as fqi
    from stages.common.report import last_tenth
    from stages.domains.base import contrasts_with_env
    from tests.stages.domains.test_reward_wrapper import cart_pole_model

    configs, refs = [], []
    real_fqi, real_refs = fqi.fitted_q_iteration, cenv.continuous_references

    def recording_fqi(s, a, reward, s2, done, *, n_actions, config, rng, callback):
        configs.append((config, n_actions, len(s)))
        return real_fqi(
            s, a, reward, s2, done, n_actions=n_actions, config=config, rng=rng, callback=callback
        )

    def recording_refs(make_env, demos, **kwargs):
        refs.append(kwargs)
        return real_refs(make_env, demos, **kwargs)

    monkeypatch.setattr(fqi, "fitted_q_iteration", recording_fqi)
    monkeypatch.setattr(cenv, "continuous_references", recording_refs)
    demos = balancing_demonstrations(3, seed=2)
    calls = []
    arrays, info = cenv.env_fqi_evaluation(
        "CartPole-v1",
        demos,
        {"ocr-irl": cart_pole_model(np.random.default_rng(1))},
        gamma=0.8,
        runs=2,
        iterations=2,
        samples=30,
        rollouts=2,
        max_steps=20,
        n_jobs=1,
        seed=3,
        progress=lambda fraction, what="": calls.append(what),
        fqi="refit",
    )
    expected = fqi.FQIConfig(iterations=2, gamma=0.8, n_jobs=1, **fqi.LEARNERS["refit"])
    assert configs == [(expected, 2, len(demos.action) + 30)] * 4  # 2 runs x (env reward, ocr-irl)
    assert calls[0] == "0/8 FQI iterations" and calls[-1] == "references: random policy, BC"
    bases = [
        int(np.random.default_rng(stream.spawn(3)[2]).integers(2**31 - 2))
        for stream in np.random.SeedSequence(3).spawn(2)
    ]
    (kwargs,) = refs
    assert kwargs["seeds"] == [b + i for b in bases for i in range(2)]
    assert kwargs["max_steps"] == 20 and kwargs["has_rewards"] is False
    out = arrays["returns"]
    assert out.shape == (2, 2, 2) and arrays.keys() == {"returns", "mean", "std", "terminated_share"}
    np.testing.assert_allclose(arrays["mean"], out.mean(axis=1), rtol=1e-15)
    np.testing.assert_allclose(arrays["std"], out.std(axis=1), rtol=1e-15)
    labels = ["env reward", "ocr-irl"]
    tail = last_tenth(2)
    assert info["labels"] == labels and info["env"] == "CartPole-v1"
    assert info["final_mean_return"] == {lab: float(out[i, :, -tail:].mean()) for i, lab in enumerate(labels)}
    assert info["mean_return_over_iterations"] == {lab: float(out[i].mean()) for i, lab in enumerate(labels)}
    assert info["contrasts"] == contrasts_with_env(out, labels)
    assert info["references"]["demonstrator"]["mean_return"] is None  # has_rewards defaults to False


def test_fqi_evaluation_scores_each_iteration_in_its_place_with_the_named_learner(monkeypatch):
    """FQI replaced by a recorder that calls back after each iteration, the greedy rollouts by one
    that numbers its calls: the i-th score lands at (condition, run, iteration) in the order FQI
    ran them, the mean over the last tenth (1 of 3 iterations) is the last iteration's; FQI gets
    the learner `fqi` names ("regrow" is not the default configuration), the jobs and the number
    of actions."""
    import stages.domains.envs as envs
    import stages.domains.imported.continuous_env as cenv
    import stages.learners.fqi as fqi
    from tests.stages.domains.test_reward_wrapper import cart_pole_model

    configs, calls = [], []

    def fake_fqi(s, a, reward, s2, done, *, n_actions, config, rng, callback):
        configs.append((config, n_actions))
        for k in range(1, config.iterations + 1):
            callback(k, None)

    def fake_greedy(make_env, q, episodes, seed, max_steps):
        calls.append(seed)
        return np.full(episodes, float(len(calls))), np.full(episodes, len(calls) / 100)

    monkeypatch.setattr(fqi, "fitted_q_iteration", fake_fqi)
    monkeypatch.setattr(envs, "greedy_episodes", fake_greedy)
    arrays, info = cenv.env_fqi_evaluation(
        "CartPole-v1",
        balancing_demonstrations(2, seed=4),
        {"ocr-irl": cart_pole_model(np.random.default_rng(2))},
        gamma=0.7,
        runs=2,
        iterations=3,
        samples=10,
        rollouts=2,
        max_steps=10,
        n_jobs=1,  # in this process, where the recorders are
        seed=1,
        progress=lambda *a: None,
        fqi="regrow",
    )
    expected = fqi.FQIConfig(iterations=3, gamma=0.7, n_jobs=1, **fqi.LEARNERS["regrow"])
    assert expected != fqi.FQIConfig(iterations=3, gamma=0.7, n_jobs=1)
    assert configs == [(expected, 2)] * 4
    order = [(r, m, k) for r in range(2) for m in range(2) for k in range(3)]  # runs, conditions, iterations
    for i, (r, m, k) in enumerate(order, start=1):
        assert arrays["returns"][m, r, k] == float(i)
        assert arrays["terminated_share"][m, r, k] == i / 100
    assert info["final_mean_return"] == {
        "env reward": (3.0 + 9.0) / 2,  # iteration 3 of runs 0 and 1
        "ocr-irl": (6.0 + 12.0) / 2,
    }
