"""Behavioural cloning: the tabular greedy classifier against a table counted by hand, the
continuous classifier's greed and its seed."""

from __future__ import annotations

import numpy as np

from stages.learners.bc import ClassifierPolicy, tabular_bc_actions


def test_tabular_bc_takes_the_most_frequent_demonstrated_action_and_the_expert_elsewhere():
    # 5 states, 3 actions. Demonstrated, counted by hand:
    #   state 0: action 2 three times, action 1 once        -> 2
    #   state 1: actions 0 and 2 twice each (a tie)          -> 0, the lowest
    #   state 3: action 1 once                               -> 1, whatever the expert prefers
    # undemonstrated: states 2 and 4 take the expert's most probable action (4: a tie -> 1)
    states = np.array([0, 0, 1, 0, 1, 3, 1, 0, 1])
    actions = np.array([2, 2, 0, 1, 2, 1, 2, 2, 0])
    expert = np.array(
        [
            [0.8, 0.1, 0.1],
            [0.1, 0.1, 0.8],
            [0.2, 0.2, 0.6],
            [0.9, 0.05, 0.05],
            [0.1, 0.45, 0.45],
        ]
    )
    np.testing.assert_array_equal(tabular_bc_actions(states, actions, expert), [2, 0, 2, 1, 1])


def test_the_classifier_is_greedy_and_its_seed_fixes_it():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(400, 2))
    a = np.where(x[:, 0] > 0, 2, 0)  # a clean split; action 1 never demonstrated
    a[rng.random(400) < 0.1] = 1
    bc = ClassifierPolicy(x, a, seed=3)
    probe = np.array([[0.8, 0.0], [-0.8, 0.0], [0.5, 0.9], [-0.5, -0.9]])
    np.testing.assert_array_equal(bc.act(probe), [2, 0, 2, 0])
    grid = rng.uniform(-1, 1, size=(200, 2))
    proba = bc.classifier.predict_proba(grid)
    np.testing.assert_allclose(bc.probabilities(grid), proba, rtol=0, atol=1e-12)  # the flattened trees
    np.testing.assert_array_equal(bc.act(grid), bc.classifier.classes_[proba.argmax(axis=1)])
    np.testing.assert_array_equal(ClassifierPolicy(x, a, seed=3).act(grid), bc.act(grid))
