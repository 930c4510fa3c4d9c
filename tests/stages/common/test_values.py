"""The values-information statistics (stages.common.values) against brute force: every pair
counted by a loop, the logistic fit against scipy's optimiser, the bootstrap on known cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import minimize

from stages.common import values as vi


def brute_auc(score, positive):
    pos, neg = score[positive], score[~positive]
    return np.mean([(p > q) + 0.5 * (p == q) for p, q in itertools.product(pos, neg)])


def test_auc_against_every_pair():
    rng = np.random.default_rng(0)
    for _ in range(5):
        score = rng.integers(0, 4, 40).astype(float)  # many ties
        positive = rng.random(40) < 0.4
        assert_allclose(vi.auc(score, positive), brute_auc(score, positive), rtol=1e-12)
    assert np.isnan(vi.auc(np.ones(3), np.ones(3, bool)))


def test_within_state_order_against_every_pair_of_a_state():
    rng = np.random.default_rng(1)
    state = rng.integers(0, 6, 50)
    advantage = -rng.integers(0, 3, 50).astype(float)
    score = rng.integers(0, 3, 50).astype(float)
    agree, pairs = 0.0, 0
    for i, j in itertools.combinations(range(50), 2):
        if state[i] != state[j] or advantage[i] == advantage[j]:
            continue
        pairs += 1
        better, worse = (i, j) if advantage[i] > advantage[j] else (j, i)
        agree += (score[better] > score[worse]) + 0.5 * (score[better] == score[worse])
    assert_allclose(vi.within_state_order(score, advantage, state), agree / pairs, rtol=1e-12)
    assert vi.within_state_order(advantage, advantage, state) == 1.0
    assert vi.within_state_order(-advantage, advantage, state) == 0.0


def test_logistic_fit_is_the_maximum_likelihood():
    rng = np.random.default_rng(2)
    X = np.hstack([np.ones((200, 1)), rng.normal(size=(200, 2))])
    y = rng.random(200) < 1 / (1 + np.exp(-(X @ [0.3, 1.5, -0.7])))
    w = vi.logistic_fit(X, y)
    best = minimize(
        lambda v: -vi.log_likelihood(X, y, v), np.zeros(3), method="BFGS", options={"gtol": 1e-10}
    )
    assert_allclose(w, best.x, atol=1e-5)


def test_a_score_that_is_the_label_separates_and_noise_does_not():
    rng = np.random.default_rng(3)
    state = np.repeat(np.arange(40), 3)
    advantage = np.where(rng.random(120) < 0.5, 0.0, -1.0)
    noise = rng.normal(size=120)
    out = vi.values_information(
        {"perfect": advantage, "noise": noise}, advantage, state, n_boot=200, seed=0, added_to=("perfect",)
    )
    perfect, chance = out["scores"]["perfect"], out["scores"]["noise"]
    assert perfect["auc"]["value"] == 1.0 and perfect["auc"]["p"] == pytest.approx(1 / 200)
    assert abs(chance["auc"]["value"] - 0.5) < 3 * chance["auc"]["se"]
    assert chance["auc"]["p"] > 0.01
    assert chance["adds_to"]["p"] > 0.01  # noise adds nothing to the label itself
    assert out["optimal"] == int((advantage == 0).sum()) and out["states"] == 40
