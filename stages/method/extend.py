"""Extend: the recovered reward at state-action pairs no demonstration visited (paper section 7.2).

Kernel k-NN regression with the Gaussian kernel
`K((s,a),(s',a')) = exp(-||s-s'||^2 / (2 sigma_S^2) - ||a-a'||^2 / (2 sigma_A^2))`: coordinates
are scaled by 1/sigma first, so the kernel's order is the Euclidean order of a k-d tree
(scipy.spatial.cKDTree), and `R(x) = sum_j K(x, x_j) R_j / sum_j K(x, x_j)` over the k nearest
support points.

Four rooms (tabular): each option's reward R_w(s, a) is known at its visited points; the rest is
filled below every visited value (`--fill min`, the default: `fill_below`), with zero
(`--fill zero`) or by kernel k-NN over (row, column, one-hot action) within the option
(`--fill knn`). The merged reward is `R(s, a) = sum_w pi_Omega(w|s) R_w(s, a)` (paper section 6).
With a near-deterministic expert the reward features cannot contrast the demonstrated action with
the others (SPEC section 6): that contrast comes from the fill alone, so a fill of 0 (or a value
borrowed from elsewhere) ranks the demonstrated action first at chance level.

`optimal_value_completion` shapes a tabular reward by its own optimal value where the model is
known (R -> Q*_R - V*_R, the same optimal policies); `demonstrated_ranking` is the diagnostic that
says whether the extended reward prefers what the expert did.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from stages.method.support import state_only, terminal_values


def kernel_knn(support: np.ndarray, values: np.ndarray, query: np.ndarray, *, k: int) -> np.ndarray:
    """Kernel k-NN regression on pre-scaled coordinates.

    support (m, d), values (m,), query (q, d) -> (q,). The weights exp(-||x - x_j||^2 / 2) are taken
    relative to the nearest neighbour so that far queries do not underflow to 0/0.
    """
    if support.shape[1] != query.shape[1]:
        raise ValueError(f"query has dimension {query.shape[1]}, the model {support.shape[1]}")
    return _kernel_average(cKDTree(support), values, query, k)


def _kernel_average(tree: cKDTree, values: np.ndarray, query: np.ndarray, k: int) -> np.ndarray:
    k = min(k, len(values))
    dist, idx = tree.query(query, k=k)
    dist, idx = dist.reshape(len(query), k), idx.reshape(len(query), k)
    weight = np.exp(-0.5 * (dist**2 - dist[:, :1] ** 2))
    return (weight * values[idx]).sum(axis=1) / weight.sum(axis=1)


def fill_below(values: np.ndarray) -> float:
    """The value of unvisited (or off-support) pairs: one visited range below the least visited
    value, `min(values) - (max(values) - min(values))`, or `min(values) - 1` when every visited
    value is the same (so the support indicator is 0 on the points and -1 elsewhere).

    values (n,) -> float. Below every visited value, so the demonstrated action ranks first
    wherever it is the only one demonstrated; the visited values keep their own order above it.
    """
    lo, hi = float(np.min(values)), float(np.max(values))
    span = hi - lo
    return lo - (span if span > 1e-12 * max(1.0, abs(lo), abs(hi)) else 1.0)


def tabular_coordinates(
    cells: np.ndarray, actions: np.ndarray, *, n_actions: int, sigma_s: float, sigma_a: float
) -> np.ndarray:
    """(n, 2 + A) scaled coordinates (row, column) / sigma_S and one-hot(a) / sigma_A."""
    return np.hstack([cells / sigma_s, np.eye(n_actions)[actions] / sigma_a])


def extend_tabular(
    *,
    option: np.ndarray,
    state: np.ndarray,
    action: np.ndarray,
    reward: np.ndarray,
    cells: np.ndarray,
    n_options: int,
    n_actions: int,
    fill: str,
    k: int,
    sigma_s: float,
    sigma_a: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Option-wise reward tables (K, S, A) and the visited mask (K, S, A) from point rewards (n,).

    fill: "min" (unvisited get `fill_below(reward)`), "zero" or "knn" (see the module docstring).
    """
    S = len(cells)
    table = np.zeros((n_options, S, n_actions))
    visited = np.zeros((n_options, S, n_actions), dtype=bool)
    table[option, state, action] = reward
    visited[option, state, action] = True
    if fill == "zero":
        return table, visited
    if fill == "min":
        table[~visited] = fill_below(reward)
        return table, visited
    if fill != "knn":
        raise ValueError(f"unknown fill '{fill}': choose min, zero or knn")
    all_s = np.repeat(np.arange(S), n_actions)
    all_a = np.tile(np.arange(n_actions), S)
    for w in range(n_options):
        mine = option == w
        if not mine.any():
            continue
        support = tabular_coordinates(
            cells[state[mine]], action[mine], n_actions=n_actions, sigma_s=sigma_s, sigma_a=sigma_a
        )
        todo = ~visited[w, all_s, all_a]
        query = tabular_coordinates(
            cells[all_s[todo]], all_a[todo], n_actions=n_actions, sigma_s=sigma_s, sigma_a=sigma_a
        )
        table[w, all_s[todo], all_a[todo]] = kernel_knn(support, reward[mine], query, k=k)
    return table, visited


def merge_options(table: np.ndarray, pi_omega: np.ndarray) -> np.ndarray:
    """R(s, a) = sum_w pi_Omega(w|s) R_w(s, a): table (K, S, A), pi_omega (S, K) -> (S, A)."""
    return np.einsum("sw,wsa->sa", pi_omega, table)


def option_tables_merging_to(
    reward_option: np.ndarray,
    pi_omega: np.ndarray,
    reward: np.ndarray,
    *,
    part: np.ndarray,
    rows: np.ndarray,
    affine: bool = True,
) -> np.ndarray:
    """Option tables R'_w (K, S, A) whose merge `sum_w pi_Omega(w|s) R'_w(s, a)` is `reward` (S, A),
    from the option tables `reward_option` (K, S, A) the merged reward was made from (pi_omega
    (S, K), rows summing to 1) by a map that is affine on each part (`part` (S, A) bool: two
    parts) at the states `rows` (S,) bool, and anything elsewhere (rows of undemonstrated
    states taken from their neighbours).

    `R'_w = reward + alpha_u (R_w - M)`, M = merge(reward_option), alpha_u the slope of the map on
    part u (least squares of reward against M over the part's entries at `rows`; 0 where M is
    constant there): at `rows` R'_w is the map applied to R_w itself, elsewhere each option keeps
    its difference from M at that scale, and the merge is `reward` everywhere (the differences
    average to 0). `affine=False` (a reward that is no affine image of M: the optimal-value
    completion) takes alpha = 0: every option's table is the merged reward."""
    merged = merge_options(reward_option, pi_omega)
    alpha = np.zeros(reward.shape)
    for u in (part, ~part) if affine else ():
        x, y = merged[u & rows[:, None]], reward[u & rows[:, None]]
        dx = x - x.mean() if len(x) else x
        var = float(dx @ dx)
        if var > 1e-24 * max(1.0, float(np.abs(x).max(initial=0.0))) ** 2:
            alpha[u] = float(dx @ (y - y.mean())) / var
    return reward[None] + alpha[None] * (reward_option - merged[None])


def optimal_value_completion(
    reward: np.ndarray, transitions: np.ndarray, *, gamma: float, terminal: np.ndarray, tol: float = 1e-12
) -> np.ndarray:
    """R -> Q*_R - V*_R: the reward shaped by its own optimal value (potential V*_R).

    reward (S, A), transitions P[s, a, s'] (S, A, S), terminal (S,) bool (states that end the
    episode: value 0, never left) -> (S, A). In expectation over s' this is potential-based
    shaping `R + gamma E[V*(s')] - V*(s)` (Ng, Harada & Russell 1999), so it has the same optimal
    policies as R, and its optimal values are Q*_R - V*_R: 0 at every optimal action, negative
    elsewhere — dense guidance for a learner. V*_R by value iteration until the sup-norm change
    is below `tol` times the reward's scale.
    """
    P = transitions * ~terminal[None, None, :]  # arrivals at a terminal state end the episode
    scale = max(1.0, float(np.abs(reward).max()))
    v = np.zeros(len(reward))
    while True:
        q = reward + gamma * P @ v
        v_new = np.where(terminal, 0.0, q.max(axis=1))
        if np.abs(v_new - v).max() <= tol * scale:
            break
        v = v_new
    q = reward + gamma * P @ v_new
    return q - v_new[:, None]


def demonstrated_ranking(reward: np.ndarray, demonstrated: np.ndarray) -> tuple[float, float]:
    """At the demonstrated states, how often the extended reward prefers a demonstrated action.

    reward (S, A), demonstrated (S, A) bool (the (s, a) pairs of the demonstrations) ->
    (strict, tie): the fraction of demonstrated states where a demonstrated action has the
    largest reward and no other action shares it, and where a demonstrated action shares the
    largest reward with another action. Values within 1e-12 of the maximum (relative) tie.
    """
    states = np.flatnonzero(demonstrated.any(axis=1))
    if len(states) == 0:
        return 0.0, 0.0
    r = reward[states]
    top = r.max(axis=1, keepdims=True)
    best = r >= top - 1e-12 * np.maximum(1.0, np.abs(top))
    hit = (best & demonstrated[states]).any(axis=1)
    alone = best.sum(axis=1) == 1
    return float((hit & alone).mean()), float((hit & ~alone).mean())


def with_ending(
    reward: np.ndarray, model: TabularReward | RewardModel, next_states, absorbing, gamma: float
) -> np.ndarray:
    """`reward` (m,), a fresh array of R(s, a), with `gamma * model.terminal_value(s')` added
    where the step is absorbing (next_states (m,) or (m, d), absorbing (m,) bool): the one
    `transition_reward` of every reward model."""
    done = np.asarray(absorbing, dtype=bool)
    if done.any():
        reward[done] += gamma * model.terminal_value(np.asarray(next_states)[done], gamma=gamma)
    return reward


class TabularReward:
    """A tabular extended reward (four rooms' merged R(s, a), shape (S, A)) as a callable
    `R(states (m,), actions (m,)) -> (m,)` that refuses indices outside the table. An imported
    table is placed against the absorbing value 0 already (`stages.method.support.termination_scaled`);
    with `ends` (S,) bool, the absorbing states the demonstrations ended in
    (`stages.method.support.demonstrated_ends`), `terminal_value` gives an arrival elsewhere the
    cost of an undemonstrated ending (`stages.method.support.terminal_values`) and
    `transition_reward` adds gamma times it at a step into an absorbing state: what evaluate's
    SARSA trains on. Without `ends` (four rooms, files written before them) every ending is
    worth 0. `gamma`: the demonstrations' discount where the loader knows it
    (`schemas.load_reward_models`), else None."""

    def __init__(self, table: np.ndarray, gamma: float | None = None, ends: np.ndarray | None = None) -> None:
        self.table = np.asarray(table, float)
        self.gamma = gamma
        self.ends = None if ends is None else np.asarray(ends, bool)
        if self.ends is not None and self.ends.shape != (self.table.shape[0],):
            raise ValueError(f"ends must have shape ({self.table.shape[0]},), got {self.ends.shape}")

    def _indices(self, name: str, x: np.ndarray, size: int) -> np.ndarray:
        bad = (x != np.round(x)) | (x < 0) | (x >= size)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{name}[{i}] = {x[i]} is not an index in 0..{size - 1}")
        return x.astype(np.int64)

    def __call__(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        s, a = np.asarray(states), np.asarray(actions)
        if s.shape != a.shape or s.ndim != 1:
            raise ValueError(
                f"states and actions must be two arrays of shape (m,), got {s.shape} and {a.shape}"
            )
        s = self._indices("states", s, self.table.shape[0])
        a = self._indices("actions", a, self.table.shape[1])
        return self.table[s, a]

    def terminal_value(self, states: np.ndarray, *, gamma: float) -> np.ndarray:
        """(m,) the value of arriving in the absorbing states (m,) indices: 0 at a demonstrated
        ending, `-UNDEMONSTRATED_END * m / (1 - gamma)` elsewhere; 0 everywhere without `ends`."""
        s = self._indices("states", np.asarray(states), self.table.shape[0])
        if self.ends is None:
            return np.zeros(len(s))
        return terminal_values(self.ends, gamma)[s]

    def terminal_values(self, gamma: float) -> np.ndarray | None:
        """(S,) `terminal_value` of every state, None without `ends`: what a learner on the
        table adds at a step into an absorbing state."""
        return None if self.ends is None else terminal_values(self.ends, gamma)

    def transition_reward(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        next_states: np.ndarray,
        absorbing: np.ndarray,
        *,
        gamma: float,
    ) -> np.ndarray:
        """(m,) R(s, a), plus `gamma * terminal_value(s')` where s' is absorbing (states, actions,
        next_states (m,) indices, absorbing (m,) bool; a truncation is no ending): the reward
        evaluate's SARSA and `stages.domains.envs.RecoveredReward` give a step. Without `ends`
        R(s, a) alone, whatever gamma (None included)."""
        reward = self(states, actions)
        return reward if self.ends is None else with_ending(reward, self, next_states, absorbing, gamma)

    def state_only(self) -> TabularReward:
        """The state-only form r(s) = max_a R(s, a) for every action (the form AIRL argues
        transfers across dynamics; `stages.method.support.state_only`), the same gamma and ends."""
        return TabularReward(state_only(self.table), self.gamma, self.ends)


def median_neighbour_distance(states: np.ndarray, actions: np.ndarray) -> float:
    """The median, over support points, of the distance to the nearest other support point of the
    same action: states (n, d) already scaled, actions (n,) -> float (0 when no action has two)."""
    dists = []
    for u in np.unique(actions):
        x = states[actions == u]
        if len(x) > 1:
            dists.append(cKDTree(x).query(x, k=2)[0][:, 1])
    return float(np.median(np.concatenate(dists))) if dists else 0.0


class RewardModel:
    """The extended continuous reward R(s, a) of `/extend` (car on the hill).

    Support points: states (n, d), actions (n,), values (n,). Coordinates are scaled per dimension
    by `state_scale` (d,) and `action_scale`, then by 1/sigma_S and 1/sigma_A, so the kernel's
    order is the k-d tree's Euclidean order. Call it on states (m, d) and actions (m,).

    With `support_radius` (in state units scaled by `state_scale`, before 1/sigma_S), a query
    (s, a) whose nearest support point of the same action lies farther away is off the support
    and gets `fill_below(values)` instead of the kernel average; so does a state outside
    `state_bounds` (the box scales the features, it does not limit the queries). With
    `support_share` as well, a query is also off the support when action a holds less than that
    share of the `support_k` nearest support points of s (any action): an action the expert took
    there less often than the share (by default 1/|A|, as often as a uniformly random policy
    would) is a noisy one.
    With `terminal_states` (the absorbing states the demonstrations ended in that another
    demonstration's ending confirms: `stages.method.extend_stage.confirmed_endings`) and
    `terminal_radius`, `terminal_value` gives an absorbing next state that no demonstration
    reached the value of staying off the support for ever, `fill / (1 - gamma)`, and 0 to the
    demonstrated ones; `transition_reward` adds gamma times it to R(s, a) at a step into an
    absorbing state, the reward FQI trains on. `gamma`: the demonstrations' discount, which
    `schemas.load_reward_models` sets (None for a model built by hand).
    """

    gamma: float | None = None

    def __init__(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        values: np.ndarray,
        *,
        state_scale: np.ndarray,
        action_scale: float,
        sigma_s: float,
        sigma_a: float,
        k: int,
        support_radius: float | None = None,
        support_share: float | None = None,
        support_k: int | None = None,
        terminal_states: np.ndarray | None = None,
        terminal_radius: float | None = None,
        admissible_actions: np.ndarray | None = None,
        state_bounds: np.ndarray | None = None,
    ) -> None:
        self.admissible_actions = (
            None if admissible_actions is None else np.asarray(admissible_actions, float)
        )
        self.state_bounds = None if state_bounds is None else np.asarray(state_bounds, float)
        self.state_scale = np.asarray(state_scale, float)
        self.action_scale, self.sigma_s, self.sigma_a, self.k = float(action_scale), sigma_s, sigma_a, k
        self.values = np.asarray(values, float)
        self._support = self.coordinates(states, actions)
        self._tree = cKDTree(self._support)
        self.support_radius = support_radius
        self.fill = fill_below(self.values)
        scaled, actions = np.asarray(states, float) / self.state_scale, np.asarray(actions, float)
        self._by_action = {float(u): cKDTree(scaled[actions == u]) for u in np.unique(actions)}
        self.support_share, self.support_k = support_share, support_k
        self._scaled_tree, self._support_actions = cKDTree(scaled), actions
        self.terminal_radius = terminal_radius
        self._terminal: cKDTree | None = None
        self._none_reached = terminal_states is not None and len(terminal_states) == 0
        if terminal_states is not None and len(terminal_states):
            self._terminal = cKDTree(np.asarray(terminal_states, float) / self.state_scale)

    @property
    def state_dim(self) -> int:
        return len(self.state_scale)

    def coordinates(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        states = np.asarray(states, float)
        actions = np.asarray(actions, float)
        if states.ndim != 2 or states.shape[1] != self.state_dim:
            raise ValueError(
                f"the reward model takes states of shape (m, {self.state_dim}), got {states.shape}"
            )
        if actions.shape != (len(states),):
            raise ValueError(f"the reward model takes actions of shape ({len(states)},), got {actions.shape}")
        s = states / self.state_scale / self.sigma_s
        a = actions[:, None] / self.action_scale / self.sigma_a
        return np.hstack([s, a])

    def on_support(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(m,) bool: a support point of the same action within `support_radius` and, with
        `support_share`, the action's share of the state's nearest support points at least that
        (all True without a radius; False for an action no demonstration took)."""
        actions = np.asarray(actions, float)
        if self.support_radius is None:
            return np.ones(len(actions), dtype=bool)
        scaled = np.asarray(states, float) / self.state_scale
        inside = np.zeros(len(actions), dtype=bool)
        for u, tree in self._by_action.items():
            mine = actions == u
            if mine.any():
                # cKDTree's bound is strict: one float above it, so that a point at the radius is found
                bound = np.nextafter(self.support_radius, np.inf)
                inside[mine] = tree.query(scaled[mine], distance_upper_bound=bound)[0] <= self.support_radius
        if self.support_share:
            inside &= self.action_share(states, actions) >= self.support_share - 1e-12
        return inside

    def action_share(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(m,) the share of action a among the `support_k` support points nearest to s in
        scaled state units (any action): the k-NN estimate of the expert's pi(a | s)."""
        k = min(int(self.support_k or self.k), len(self._support_actions))
        _, idx = self._scaled_tree.query(np.asarray(states, float) / self.state_scale, k=k)
        idx = np.asarray(idx).reshape(len(actions), k)
        return (self._support_actions[idx] == np.asarray(actions, float)[:, None]).mean(axis=1)

    def check(self, actions: np.ndarray) -> None:
        """ValueError for an action outside `admissible_actions`, naming the first bad entry."""
        if self.admissible_actions is not None:
            bad = ~np.isin(np.asarray(actions, float), self.admissible_actions)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"actions[{i}] = {np.asarray(actions)[i]:g} is not an action of the domain "
                    f"({self.admissible_actions.tolist()})"
                )

    def inside_box(self, states: np.ndarray) -> np.ndarray:
        """(m,) bool: the state is finite and lies in `state_bounds` (d, 2), the demonstrations'
        box (finite is enough without bounds). Outside it a state is off the support, not an
        error: the environment goes there (random transitions, FQI's samples) and the reward
        must be defined."""
        s = np.asarray(states, float)
        inside = np.isfinite(s).all(axis=1)
        if self.state_bounds is not None:
            inside &= ((s >= self.state_bounds[:, 0]) & (s <= self.state_bounds[:, 1])).all(axis=1)
        return inside

    def __call__(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(m,) R(s, a): the kernel average on the support, `fill` off it, a state outside the
        box included (only the states inside are queried)."""
        coordinates = self.coordinates(states, actions)
        self.check(actions)
        out = np.full(len(coordinates), self.fill)
        keep = np.flatnonzero(self.inside_box(states))
        if len(keep):
            r = _kernel_average(self._tree, self.values, coordinates[keep], self.k)
            s, a = np.asarray(states, float)[keep], np.asarray(actions, float)[keep]
            out[keep] = np.where(self.on_support(s, a), r, self.fill)
        return out

    def transition_reward(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        next_states: np.ndarray,
        absorbing: np.ndarray,
        *,
        gamma: float,
    ) -> np.ndarray:
        """(m,) the reward of the transitions (s, a, s'): R(s, a), plus `gamma * terminal_value(s')`
        where s' is absorbing (the episode ends there, so a learner's bootstrap from s' is 0 and
        the model's value of ending there must come with the step). states and next_states
        (m, d), actions (m,), absorbing (m,) bool. What `evaluate --env`'s and car's FQI train on
        and what the gymnasium wrappers (`stages.domains.envs`) give: one reward inside and out."""
        return with_ending(self(states, actions), self, next_states, absorbing, gamma)

    def terminal_value(self, states: np.ndarray, *, gamma: float) -> np.ndarray:
        """(m,) the value of arriving in the absorbing states (m, d): 0 within `terminal_radius`
        of a demonstrated absorbing state, `fill / (1 - gamma)` elsewhere — everywhere when no
        demonstration ended in one (an expert that avoids termination: every absorbing state is
        off its support); 0 everywhere without a terminal radius or terminal states."""
        if self.terminal_radius is None:
            return np.zeros(len(states))
        if self._none_reached:
            return np.full(len(states), self.fill / (1.0 - gamma))
        if self._terminal is None:
            return np.zeros(len(states))
        d = self._terminal.query(np.asarray(states, float) / self.state_scale)[0]
        return np.where(d <= self.terminal_radius, 0.0, self.fill / (1.0 - gamma))
