"""Behavioural cloning as the field's first reference (the imitation library's BC): a greedy
classifier of the demonstrated (state, action) pairs, followed without learning.

- Tabular states (`tabular_bc_actions`): at each demonstrated state its most frequent
  demonstrated action (ties to the lowest index); at a state no demonstration visited, the most
  probable action of the fitted expert (its action distribution (S, A), ties to the lowest
  index), since a table has nothing to generalise with.
- Continuous states (`ClassifierPolicy`): scikit-learn's extra-trees classifier fitted on the
  demonstrated states (T, d) and action indices (T,) with a fixed seed, acting greedily (the
  class of highest predicted probability; docs/choices.md says why extra-trees).
"""

from __future__ import annotations

import numpy as np

BC_TREES = 50  # the classifier's trees, as FQI's regressors (stages.learners.fqi.FQIConfig)


def tabular_bc_actions(
    states: np.ndarray, actions: np.ndarray, expert_probabilities: np.ndarray
) -> np.ndarray:
    """(S,) the BC action of every state: states, actions (T,) the demonstrated indices,
    expert_probabilities (S, A) the fitted expert's pi(a|s)."""
    S, A = expert_probabilities.shape
    counts = np.zeros((S, A), dtype=np.int64)
    np.add.at(counts, (np.asarray(states, np.int64), np.asarray(actions, np.int64)), 1)
    demonstrated = counts.sum(axis=1) > 0
    return np.where(demonstrated, counts.argmax(axis=1), expert_probabilities.argmax(axis=1))


class ClassifierPolicy:
    """BC on continuous states: an ExtraTreesClassifier (BC_TREES trees, scikit-learn's other
    defaults) fitted on states (T, d) and action indices (T,), seeded by `seed`; `act(states
    (m, d))` -> (m,) its most probable action index (ties: the lowest)."""

    def __init__(self, states: np.ndarray, actions: np.ndarray, *, seed: int) -> None:
        from sklearn.ensemble import ExtraTreesClassifier  # imported where used, as FQI's trees

        from stages.learners.fqi import FlatForest

        self.classifier = ExtraTreesClassifier(n_estimators=BC_TREES, random_state=seed, n_jobs=1)
        self.classifier.fit(np.asarray(states, float), np.asarray(actions, np.int64))
        # the trees flattened (FQI's traversal: a rollout step is one call, not one per tree) and
        # each node's class probabilities, the trees' nodes concatenated as FlatForest does
        self.flat = FlatForest(self.classifier)
        values = [t.tree_.value[:, 0, :] for t in self.classifier.estimators_]
        self.node_probabilities = np.concatenate([v / v.sum(axis=1, keepdims=True) for v in values])

    def probabilities(self, states: np.ndarray) -> np.ndarray:
        """(m, C) the forest's class probabilities at states (m, d): the mean over the trees of
        the class shares at the leaf each state reaches (scikit-learn's predict_proba)."""
        return self.node_probabilities[self.flat.leaves(np.asarray(states, float))].mean(axis=1)

    def act(self, states: np.ndarray) -> np.ndarray:
        return self.classifier.classes_[self.probabilities(states).argmax(axis=1)]
