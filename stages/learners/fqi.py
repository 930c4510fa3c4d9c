"""Fitted Q iteration (Ernst, Geurts & Wehenkel 2005) with extra-trees, one regressor per action.

`Q_1(s, a) = r`, `Q_{k+1}(s, a) = r + gamma (1 - absorbing) max_a' Q_k(s', a')`, each Q_k fitted by
scikit-learn's ExtraTreesRegressor (50 trees, min_samples_split 5, min_samples_leaf 2, as in the
literature) on the samples of each action separately. Shapes: states, next_states (n, d);
action_index (n,) in 0..A-1; rewards, absorbing (n,).

Two ways to grow the trees (`FQIConfig.structure`):

- "refit" (the reference, the usual implementation): a new forest per action and iteration,
  grown on that iteration's targets.
- "frozen": each action's forest is grown once, on i.i.d. uniform targets, so its structure does
  not depend on the outputs (Ernst et al. 2005, section 4: with output-independent trees FQI is a
  kernel-based averager and converges). Each iteration then only refits the leaf values — the
  mean target of the samples in each leaf, one sparse product of the (leaves x samples) incidence
  matrix — and the next states' values are one sparse product of their (samples x leaves)
  incidence, found once. No tree is grown after the first iteration.
  With `regrow_every` m > 0 the forests are instead grown on the current targets at iterations
  1, m + 1, 2m + 1, ..., and with `jitter` > 0 on the targets plus i.i.d. uniform noise of that
  fraction of their range: extra-trees stop splitting where the targets are equal, so a region
  the values have not reached yet (all targets 0 at iteration 1) would stay one large leaf until
  the next regrowth; the noise splits it down to `min_samples_split` as it splits everywhere
  else, and is too small to move a split where the targets differ.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sklearn.ensemble import ExtraTreesRegressor


REGROW_EVERY = 7  # `--fqi regrow`: iterations between two growths (docs/choices.md, FQI)
LEARNERS = {  # `--fqi`: the name of each way to grow the trees (docs/choices.md, FQI)
    "refit": {"structure": "refit", "regrow_every": 0},  # the reference: new trees every iteration
    "regrow": {"structure": "frozen", "regrow_every": REGROW_EVERY, "jitter": 1e-6},  # see the docstring
    "random-trees": {"structure": "frozen", "regrow_every": 0},  # grown once, on noise
}


@dataclass(frozen=True)
class FQIConfig:
    iterations: int = 20
    n_estimators: int = 50
    min_samples_split: int = 5
    min_samples_leaf: int = 2
    gamma: float = 0.95
    n_jobs: int = 1
    structure: str = "refit"  # or "frozen": trees grown once, leaf values refitted (module docstring)
    regrow_every: int = 0  # frozen: 0 grows once on noise; m > 0 regrows on the targets every m iterations
    jitter: float = 0.0  # frozen, m > 0: noise added to the targets the trees grow on, x their range


def grows_at(config: FQIConfig, k: int) -> bool:
    """Whether iteration k (1-based) grows new trees, as `fitted_q_iteration` runs it: every
    iteration with "refit"; with "frozen" the first, and every `regrow_every` after it when set."""
    if config.structure != "frozen":
        return True
    return k == 1 or bool(config.regrow_every and (k - 1) % config.regrow_every == 0)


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
        self.own_values = False  # True: `value` is not the forest's own (`with_values`)
        self.is_leaf = self.left == np.arange(len(self.left))
        self.roots = starts
        self.depth = max(t.max_depth for t in trees)
        # the compiled traversal's records: 16 bytes a node (`packed_nodes`)
        self.nodes = packed_nodes(self.left, self.right, self.feature, self.threshold, self.is_leaf)

    def with_values(self, value: np.ndarray) -> FlatForest:
        """The same trees with other node values (the frozen structure's refitted leaves)."""
        other = copy.copy(self)
        other.value, other.own_values = value, True
        return other

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(B,) predictions for x (B, d)."""
        if len(x) > self.LARGE:
            if self.own_values:
                return self.value[self.forest.apply(x) + self.roots].mean(axis=1)
            return self.forest.predict(x)
        return self.value[self.leaves(x)].mean(axis=1)

    def leaves(self, x: np.ndarray) -> np.ndarray:
        """(B, T) the global index of the leaf each x (B, d) reaches in each tree (any batch
        size): compiled (`compiled_leaves`) where numba is installed, else by the vectorised
        traversal (`numpy_leaves`); the same comparisons in double precision, the same leaves."""
        x = np.ascontiguousarray(x, dtype=float)
        if COMPILED is not None and self.nodes is not None:
            return COMPILED(x, self.roots, self.nodes)
        return self.numpy_leaves(x)

    def numpy_leaves(self, x: np.ndarray) -> np.ndarray:
        """`leaves` by the vectorised traversal: every (sample, tree) pair down one level per numpy
        step, `depth` steps (a leaf's children are itself)."""
        node = np.broadcast_to(self.roots, (len(x), len(self.roots))).copy()
        rows = np.arange(len(x))[:, None]
        for _ in range(self.depth):
            go_left = x[rows, self.feature[node]] <= self.threshold[node]
            node = np.where(go_left, self.left[node], self.right[node])
        return node


NODE = np.dtype([("threshold", float), ("right", np.int32), ("feature", np.int32)])


def packed_nodes(
    left: np.ndarray, right: np.ndarray, feature: np.ndarray, threshold: np.ndarray, is_leaf: np.ndarray
) -> np.ndarray | None:
    """(N,) `NODE` records of a flattened forest's nodes (global left, right, feature,
    threshold, is_leaf (N,) each), 16 bytes a node against 32 with both children: the left child
    is not stored, since scikit-learn grows its trees depth first and puts every internal node's
    left child just after it (checked here); the feature is -1 at a leaf. None where a forest
    breaks that order (or has 2^31 nodes): the numpy traversal then serves."""
    n = np.arange(len(left))
    if len(left) >= 2**31 or not np.array_equal(left[~is_leaf], n[~is_leaf] + 1):
        return None
    nodes = np.zeros(len(left), dtype=NODE)
    nodes["threshold"] = threshold
    nodes["right"] = np.where(is_leaf, 0, right)
    nodes["feature"] = np.where(is_leaf, -1, feature)
    return nodes


def compiled_traversal():
    """The leaves of a flattened forest by a compiled loop (numba, cached on disk), or None where
    numba is not installed: tree by tree (the nodes near a root stay in cache across the batch),
    each sample down from the root while the node is not a leaf, left where x[feature] <=
    threshold (NaN goes right, as in the numpy traversal), over 16-byte `packed_nodes` records:
    the same comparisons, the same leaves.
    A rollout batch of 10 states through 50 trees of 16,000 samples takes about 80 us (150-180
    with 32-byte records) against the numpy traversal's 960 us (docs/performance.md); the visits
    are memory-bound."""
    try:
        from numba import njit
    except ImportError:  # numba is a dependency; without it the numpy traversal serves
        return None

    @njit(cache=True, nogil=True)
    def leaves(x, roots, nodes):  # pragma: no cover - compiled; tested against numpy_leaves
        out = np.empty((x.shape[0], roots.shape[0]), dtype=np.int64)
        for t in range(roots.shape[0]):
            for i in range(x.shape[0]):
                n = roots[t]
                while nodes[n].feature >= 0:  # an internal node: its left child is n + 1
                    n = n + 1 if x[i, nodes[n].feature] <= nodes[n].threshold else nodes[n].right
                out[i, t] = n
        return out

    return leaves


COMPILED = compiled_traversal()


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

    def trees(self) -> tuple:
        """What identifies this Q-function's tree structures: the Q-functions of a frozen FQI
        between two growths share them and differ only in their leaf values."""
        return tuple(None if reg is None else id(reg.left) for reg in self.regressors)

    def leaves(self, states: np.ndarray) -> list[np.ndarray | None]:
        """Per action, the (B, T) leaves the states reach (`FlatForest.leaves`), None for Q = 0."""
        return [None if reg is None else reg.leaves(np.asarray(states, float)) for reg in self.regressors]

    def values_at(self, leaves: list[np.ndarray | None]) -> np.ndarray:
        """(B, A) Q-values from the leaves of `leaves` (of this Q-function's trees, or of
        another's with the same `trees()`): the mean of the leaf values, as `values` computes it."""
        n = next((len(x) for x in leaves if x is not None), 0)
        out = np.zeros((n, len(self.regressors)))
        for a, (reg, x) in enumerate(zip(self.regressors, leaves, strict=True)):
            if reg is not None:
                out[:, a] = reg.value[x].mean(axis=1)
        return out


def extra_trees(config: FQIConfig, rng: np.random.Generator) -> ExtraTreesRegressor:
    """An unfitted ExtraTreesRegressor with the configuration's settings, seeded from rng."""
    from sklearn.ensemble import ExtraTreesRegressor  # imported where used: 50 MB less in every other stage

    return ExtraTreesRegressor(
        n_estimators=config.n_estimators,
        min_samples_split=config.min_samples_split,
        min_samples_leaf=config.min_samples_leaf,
        n_jobs=config.n_jobs,
        random_state=int(rng.integers(2**31 - 1)),
    )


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
    if config.structure == "frozen":
        return _frozen_structure_fqi(
            states,
            action_index,
            rewards,
            next_states,
            absorbing,
            n_actions=n_actions,
            config=config,
            rng=rng,
            callback=callback,
        )
    if config.structure != "refit":
        raise ValueError(f"unknown FQI structure '{config.structure}': choose refit or frozen")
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
            reg = extra_trees(config, rng).fit(states[masks[a]], targets[masks[a]])
            regs.append(FlatForest(reg))
        q = QFunction(regs)
        if callback is not None:
            callback(k, q)
        if k < config.iterations:
            targets = rewards + cont * q.values(next_states).max(axis=1)
    return q


def leaf_incidence(forest: ExtraTreesRegressor, x: np.ndarray, roots: np.ndarray, n_nodes: int):
    """(m, n_nodes) CSR: row i has a 1 at the leaf x_i reaches in each tree (the trees' nodes
    concatenated, tree t's from roots[t])."""
    import scipy.sparse as sp

    leaves = forest.apply(x) + roots  # (m, T)
    m, T = leaves.shape
    return sp.csr_matrix(
        (np.ones(leaves.size), leaves.ravel(), np.arange(0, leaves.size + 1, T)), shape=(m, n_nodes)
    )


@dataclass
class FrozenForest:
    """One action's output-independent forest: its flattened trees, the (leaves x samples)
    incidence of its training samples, their count per leaf, and the (next states x leaves)
    incidence scaled by 1 / number of trees."""

    flat: FlatForest
    fit_rows: Any
    counts: np.ndarray
    next_rows: Any

    def leaf_values(self, targets: np.ndarray) -> np.ndarray:
        """Each leaf's mean target (internal nodes: 0, never reached by a prediction)."""
        return (self.fit_rows @ targets) / self.counts


def jittered(targets: np.ndarray, jitter: float, rng: np.random.Generator) -> np.ndarray:
    """targets (n,) plus i.i.d. uniform noise in [0, jitter x their range) (range 0: x 1)."""
    span = float(np.ptp(targets)) if len(targets) else 0.0
    return targets + jitter * (span if span > 0 else 1.0) * rng.random(len(targets))


def grow_frozen_forest(
    states: np.ndarray,
    next_states: np.ndarray,
    config: FQIConfig,
    rng: np.random.Generator,
    targets: np.ndarray | None = None,
) -> FrozenForest:
    """Extra-trees with the reference settings grown on `targets` (n_a,) — jittered when
    `config.jitter` > 0 — by default on i.i.d. uniform ones (then the splits depend on no
    output), and the incidences of `states` (n_a, d) and `next_states` (n, d)."""
    if targets is None:
        targets = rng.random(len(states))
    elif config.jitter > 0:
        targets = jittered(targets, config.jitter, rng)
    reg = extra_trees(config, rng).fit(states, targets)
    flat = FlatForest(reg)
    n_nodes, n_trees = len(flat.value), len(flat.roots)
    fit_rows = leaf_incidence(reg, states, flat.roots, n_nodes).T.tocsr()
    counts = np.maximum(np.asarray(fit_rows.sum(axis=1)).ravel(), 1.0)
    next_rows = leaf_incidence(reg, next_states, flat.roots, n_nodes) / n_trees
    return FrozenForest(flat, fit_rows, counts, next_rows)


def _frozen_structure_fqi(
    states: np.ndarray,
    action_index: np.ndarray,
    rewards: np.ndarray,
    next_states: np.ndarray,
    absorbing: np.ndarray,
    *,
    n_actions: int,
    config: FQIConfig,
    rng: np.random.Generator,
    callback: Callable[[int, QFunction], None] | None,
) -> QFunction:
    """FQI on frozen trees (`grow_frozen_forest` per action: once on noise, or with
    `regrow_every` m > 0 on the current targets at iterations 1, m + 1, 2m + 1, ...); every other
    iteration only refits the leaf values, and the next states' values are one sparse product."""
    masks = [action_index == a for a in range(n_actions)]
    targets = rewards.astype(float).copy()
    cont = config.gamma * (~absorbing.astype(bool))
    q = QFunction([None] * n_actions)
    forests: list[FrozenForest | None] = []
    for k in range(1, config.iterations + 1):
        if k == 1 or (config.regrow_every and (k - 1) % config.regrow_every == 0):
            forests = [
                grow_frozen_forest(
                    states[m], next_states, config, rng, targets[m] if config.regrow_every else None
                )
                if m.any()
                else None
                for m in masks
            ]
        values = [
            None if f is None else f.leaf_values(targets[m]) for f, m in zip(forests, masks, strict=True)
        ]
        q = QFunction(
            [None if f is None else f.flat.with_values(v) for f, v in zip(forests, values, strict=True)]
        )
        if callback is not None:
            callback(k, q)
        if k < config.iterations:
            nxt = np.zeros((len(next_states), n_actions))
            for a, (f, v) in enumerate(zip(forests, values, strict=True)):
                if f is not None:
                    nxt[:, a] = f.next_rows @ v
            targets = rewards + cont * nxt.max(axis=1)
    return q
