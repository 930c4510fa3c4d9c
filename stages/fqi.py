"""Fitted Q iteration (Ernst, Geurts & Wehenkel 2005) with extra-trees, one regressor per action.

`Q_1(s, a) = r`, `Q_{k+1}(s, a) = r + gamma (1 - absorbing) max_a' Q_k(s', a')`, each Q_k fitted by
scikit-learn's ExtraTreesRegressor (50 trees, min_samples_split 5, min_samples_leaf 2, as in the
literature) on the samples of each action separately. Shapes: states, next_states (n, d);
action_index (n,) in 0..A-1; rewards, absorbing (n,).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sklearn.ensemble import ExtraTreesRegressor


@dataclass(frozen=True)
class FQIConfig:
    iterations: int = 20
    n_estimators: int = 50
    min_samples_split: int = 5
    min_samples_leaf: int = 2
    gamma: float = 0.95
    n_jobs: int = 1


class FlatForest:
    """A fitted tree ensemble flattened into arrays and evaluated by vectorised traversal.

    All trees' nodes are concatenated (`left`, `right`, `feature`, `threshold`, `value`, with
    child indices made global); a prediction walks every (sample, tree) pair down one level per
    numpy step, so a batch costs O(depth) array operations instead of one Python call per tree.
    Matches `ExtraTreesRegressor.predict` (mean of the trees' leaf values). Small batches (the
    greedy rollouts of the evaluation) gain most; batches above `LARGE` go to scikit-learn's own
    compiled traversal, which is faster there.
    """

    LARGE = 1000

    def __init__(self, forest: ExtraTreesRegressor) -> None:
        self.forest = forest
        trees = [est.tree_ for est in forest.estimators_]
        sizes = np.array([t.node_count for t in trees])
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        left, right = [], []
        for t, off in zip(trees, starts, strict=True):
            leaf = t.children_left < 0
            left.append(np.where(leaf, np.arange(t.node_count) + off, t.children_left + off))
            right.append(np.where(leaf, np.arange(t.node_count) + off, t.children_right + off))
        self.left, self.right = np.concatenate(left), np.concatenate(right)
        self.feature = np.concatenate([np.maximum(t.feature, 0) for t in trees])
        self.threshold = np.concatenate([t.threshold for t in trees])
        self.value = np.concatenate([t.value[:, 0, 0] for t in trees])
        self.is_leaf = self.left == np.arange(len(self.left))
        self.roots = starts
        self.depth = max(t.max_depth for t in trees)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(B,) predictions for x (B, d)."""
        if len(x) > self.LARGE:
            return self.forest.predict(x)
        node = np.broadcast_to(self.roots, (len(x), len(self.roots))).copy()
        rows = np.arange(len(x))[:, None]
        for _ in range(self.depth):
            go_left = x[rows, self.feature[node]] <= self.threshold[node]
            node = np.where(go_left, self.left[node], self.right[node])
        return self.value[node].mean(axis=1)


@dataclass
class QFunction:
    """Q(s, a) as one fitted regressor per action (None: Q = 0 for that action)."""

    regressors: list[FlatForest | None]

    def values(self, states: np.ndarray) -> np.ndarray:
        """(B, A) Q-values."""
        out = np.zeros((len(states), len(self.regressors)))
        if len(states) == 0:
            return out
        for a, reg in enumerate(self.regressors):
            if reg is not None:
                out[:, a] = reg.predict(np.asarray(states, float))
        return out

    def greedy(self, states: np.ndarray) -> np.ndarray:
        """(B,) index of the greedy action (ties to the lowest index)."""
        return np.argmax(self.values(states), axis=1)


def fitted_q_iteration(
    states: np.ndarray,
    action_index: np.ndarray,
    rewards: np.ndarray,
    next_states: np.ndarray,
    absorbing: np.ndarray,
    *,
    n_actions: int,
    config: FQIConfig,
    rng: np.random.Generator,
    callback: Callable[[int, QFunction], None] | None = None,
) -> QFunction:
    """Run `config.iterations` iterations; `callback(k, Q_k)` after each (k = 1..iterations)."""
    if not (len(states) == len(action_index) == len(rewards) == len(next_states) == len(absorbing)):
        raise ValueError("FQI samples must all have the same length")
    from sklearn.ensemble import ExtraTreesRegressor  # imported where used: 50 MB less in every other stage

    masks = [action_index == a for a in range(n_actions)]
    targets = rewards.astype(float).copy()
    q = QFunction([None] * n_actions)
    cont = config.gamma * (~absorbing.astype(bool))
    for k in range(1, config.iterations + 1):
        regs: list[FlatForest | None] = []
        for a in range(n_actions):
            if not masks[a].any():
                regs.append(None)
                continue
            reg = ExtraTreesRegressor(
                n_estimators=config.n_estimators,
                min_samples_split=config.min_samples_split,
                min_samples_leaf=config.min_samples_leaf,
                n_jobs=config.n_jobs,
                random_state=int(rng.integers(2**31 - 1)),
            )
            reg.fit(states[masks[a]], targets[masks[a]])
            regs.append(FlatForest(reg))
        q = QFunction(regs)
        if callback is not None:
            callback(k, q)
        if k < config.iterations:
            targets = rewards + cont * q.values(next_states).max(axis=1)
    return q
