"""Kernel k-NN extension against a naive all-pairs kernel loop."""

from __future__ import annotations

import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from stages.domains.four_rooms.world import FourRooms
from stages.method.extend import (
    RewardModel,
    demonstrated_ranking,
    extend_tabular,
    fill_below,
    kernel_knn,
    median_neighbour_distance,
    merge_options,
    optimal_value_completion,
    tabular_coordinates,
)


def naive_kernel_knn(support, values, query, k):
    out = np.zeros(len(query))
    for q, x in enumerate(query):
        d2 = np.array([np.sum((x - y) ** 2) for y in support])
        nearest = np.argsort(d2, kind="stable")[:k]
        weights = np.exp(-0.5 * d2[nearest])
        out[q] = weights @ values[nearest] / weights.sum()
    return out


def test_kernel_knn_against_all_pairs_loop():
    rng = np.random.default_rng(0)
    support, values, query = rng.normal(size=(40, 3)), rng.normal(size=40), rng.normal(size=(15, 3))
    for k in (1, 5, 40):
        assert_allclose(
            kernel_knn(support, values, query, k=k), naive_kernel_knn(support, values, query, k), rtol=1e-10
        )


def test_kernel_knn_far_queries_do_not_underflow():
    support, values = np.array([[0.0], [1.0]]), np.array([2.0, 4.0])
    out = kernel_knn(support, values, np.array([[1e3]]), k=2)
    assert np.isfinite(out).all()
    assert_allclose(out, [4.0], rtol=1e-12)


def random_points(seed: int, n: int) -> tuple[np.ndarray, ...]:
    """n distinct-state points of two options on four rooms and their rewards: option, state,
    action, reward (n,) each."""
    rng = np.random.default_rng(seed)
    option = rng.integers(2, size=n)
    state = rng.choice(FourRooms().n_states, size=n, replace=False)
    return option, state, rng.integers(4, size=n), rng.normal(size=n)


def extend_points(points, fill: str, *, sigma_s: float = 1.0, sigma_a: float = 1.0):
    option, state, action, reward = points
    return extend_tabular(
        option=option,
        state=state,
        action=action,
        reward=reward,
        cells=FourRooms().cells,
        n_options=2,
        n_actions=4,
        fill=fill,
        k=3,
        sigma_s=sigma_s,
        sigma_a=sigma_a,
    )


def test_tabular_extension_keeps_visited_and_fills_the_rest():
    env = FourRooms()
    n = 30
    points = random_points(1, n)
    option, state, action, reward = points
    zero, visited = extend_points(points, "zero")
    assert_allclose(zero[option, state, action], reward)
    assert visited.sum() == n and zero[~visited].tolist() == [0.0] * int((~visited).sum())
    knn, _ = extend_points(points, "knn", sigma_s=2.0, sigma_a=0.5)
    assert_allclose(knn[option, state, action], reward)
    w, s, a = 0, 5, 2
    if not visited[w, s, a]:
        mine = option == w
        sup = tabular_coordinates(env.cells[state[mine]], action[mine], n_actions=4, sigma_s=2.0, sigma_a=0.5)
        q = tabular_coordinates(env.cells[[s]], np.array([a]), n_actions=4, sigma_s=2.0, sigma_a=0.5)
        assert_allclose(knn[w, s, a], naive_kernel_knn(sup, reward[mine], q, 3)[0], rtol=1e-10)


def test_merge_options_is_the_policy_over_options_average():
    rng = np.random.default_rng(2)
    table = rng.normal(size=(3, 5, 4))
    pi_omega = rng.dirichlet(np.ones(3), size=5)
    merged = merge_options(table, pi_omega)
    for s in range(5):
        for a in range(4):
            assert_allclose(merged[s, a], sum(pi_omega[s, w] * table[w, s, a] for w in range(3)))


def test_min_fill_lies_below_every_visited_value():
    points = random_points(3, 25)
    option, state, action, reward = points
    table, visited = extend_points(points, "min")
    assert_allclose(table[option, state, action], reward)
    expected = reward.min() - (reward.max() - reward.min())
    assert np.all(table[~visited] == expected) and expected < reward.min()
    assert fill_below(np.zeros(4)) == -1.0  # the support indicator: 0 on the points, -1 elsewhere


def naive_ranking(reward, demonstrated):
    strict = tie = count = 0
    for s in range(reward.shape[0]):
        if not demonstrated[s].any():
            continue
        count += 1
        top = max(reward[s])
        best = [a for a in range(reward.shape[1]) if reward[s, a] == top]
        if any(demonstrated[s, a] for a in best):
            strict += len(best) == 1
            tie += len(best) > 1
    return strict / count, tie / count


def test_demonstrated_ranking_against_a_loop():
    rng = np.random.default_rng(4)
    for _ in range(20):
        reward = rng.integers(3, size=(12, 4)).astype(float)  # many ties
        demonstrated = rng.random((12, 4)) < 0.3
        assert demonstrated_ranking(reward, demonstrated) == naive_ranking(reward, demonstrated)


def policy_iteration(reward, P, gamma, terminal):
    """Optimal values by exact policy evaluation (linear solves): an independent reference."""
    S, A = reward.shape
    Pt = P * ~terminal[None, None, :]
    pi = np.zeros(S, dtype=int)
    while True:
        M = np.eye(S) - gamma * Pt[np.arange(S), pi]
        v = np.linalg.solve(M, reward[np.arange(S), pi])
        v[terminal] = 0.0
        q = reward + gamma * Pt @ v
        new = np.where(q[np.arange(S), pi] >= q.max(axis=1) - 1e-12, pi, q.argmax(axis=1))
        if np.array_equal(new, pi):
            return q, v
        pi = new


def test_optimal_value_completion_keeps_the_optimal_policies():
    rng = np.random.default_rng(5)
    S, A, gamma = 7, 3, 0.9
    P = rng.dirichlet(np.ones(S), size=(S, A))
    terminal = np.zeros(S, dtype=bool)
    terminal[-1] = True
    reward = rng.normal(size=(S, A))
    completed = optimal_value_completion(reward, P, gamma=gamma, terminal=terminal)
    q, v = policy_iteration(reward, P, gamma, terminal)
    assert_allclose(completed, q - v[:, None], atol=1e-9)
    q2, v2 = policy_iteration(completed, P, gamma, terminal)
    live = ~terminal
    assert_allclose(v2[live], 0.0, atol=1e-9)  # shaped by V*: every optimal action is worth 0
    assert np.array_equal(q2[live].argmax(axis=1), q[live].argmax(axis=1))
    assert_allclose(q2, completed, atol=1e-9)


def test_share_test_against_brute_force():
    """The noisy-action test: (s, a) is on the support only when a holds at least the share of
    the k support points nearest to s (sorted distances by a loop), besides the radius test."""
    rng = np.random.default_rng(16)
    states = rng.uniform(-1, 1, size=(80, 2))
    actions = np.where(states[:, 0] + 0.3 * rng.normal(size=80) > 0, 4.0, -4.0)  # a noisy boundary
    scale = np.array([1.0, 3.0])
    common = dict(state_scale=scale, action_scale=4.0, sigma_s=0.05, sigma_a=0.25, k=5, support_radius=0.3)
    model = RewardModel(states, actions, rng.normal(size=80), **common, support_share=0.5, support_k=7)
    radius_only = RewardModel(states, actions, rng.normal(size=80), **common)
    query, qa = rng.uniform(-1, 1, size=(300, 2)), rng.choice([-4.0, 4.0], size=300)
    share = []
    for x, b in zip(query, qa, strict=True):
        d = [np.linalg.norm((x - y) / scale) for y in states]
        nearest = np.argsort(d, kind="stable")[:7]
        share.append(np.mean([actions[j] == b for j in nearest]))
    share = np.array(share)
    assert_allclose(model.action_share(query, qa), share)
    expected = radius_only.on_support(query, qa) & (share >= 0.5)
    assert 0 < (radius_only.on_support(query, qa) & ~expected).sum()  # the share test removes some
    assert np.array_equal(model.on_support(query, qa), expected)


def test_support_test_and_terminal_value_against_brute_force():
    rng = np.random.default_rng(6)
    states, actions = rng.uniform(-1, 1, size=(60, 2)), rng.choice([-4.0, 4.0], size=60)
    values = rng.normal(size=60)
    scale = np.array([1.0, 3.0])
    terminal = rng.uniform(-1, 1, size=(5, 2))
    model = RewardModel(
        states,
        actions,
        values,
        state_scale=scale,
        action_scale=4.0,
        sigma_s=0.05,
        sigma_a=0.25,
        k=5,
        support_radius=0.2,
        terminal_states=terminal,
        terminal_radius=0.3,
    )
    plain = RewardModel(
        states, actions, values, state_scale=scale, action_scale=4.0, sigma_s=0.05, sigma_a=0.25, k=5
    )
    query, qa = rng.uniform(-1, 1, size=(200, 2)), rng.choice([-4.0, 4.0], size=200)
    on = np.array(
        [
            any(
                np.linalg.norm((x - y) / scale) <= 0.2 for y, u in zip(states, actions, strict=True) if u == b
            )
            for x, b in zip(query, qa, strict=True)
        ]
    )
    assert 0 < on.sum() < len(on)
    assert np.array_equal(model.on_support(query, qa), on)
    fill = values.min() - (values.max() - values.min())
    assert_allclose(model(query, qa), np.where(on, plain(query, qa), fill))
    near = np.array([min(np.linalg.norm((x - t) / scale) for t in terminal) <= 0.3 for x in query])
    assert_allclose(model.terminal_value(query, gamma=0.95), np.where(near, 0.0, fill / 0.05))
    assert median_neighbour_distance(states / scale, actions) == np.median(
        [
            min(
                np.linalg.norm((x - y) / scale)
                for j, (y, v) in enumerate(zip(states, actions, strict=True))
                if v == u and j != i
            )
            for i, (x, u) in enumerate(zip(states, actions, strict=True))
        ]
    )


def test_controls_are_extended_like_the_reward():
    from stages.method.extend_stage import extend_tables

    env = FourRooms()
    rng = np.random.default_rng(7)
    n = 40
    phase1 = {
        "points/option": rng.integers(2, size=n),
        "points/state": rng.choice(env.n_states, size=n, replace=False),
        "points/action": rng.integers(4, size=n),
        "pi_omega_table": rng.dirichlet(np.ones(2), size=env.n_states),
    }
    reward = rng.normal(size=n)
    for completion in ("none", "optimal-value"):
        arrays, info = extend_tables(
            env, phase1, reward, n_options=2, fill="min", k=4, sigma_s=1.0, sigma_a=1.0, completion=completion
        )
        for key, values in [
            ("reward", reward),
            ("controls/support", 0 * reward),
            ("controls/negated", -reward),
        ]:
            alone, _ = extend_tables(
                env,
                phase1,
                values,
                n_options=2,
                fill="min",
                k=4,
                sigma_s=1.0,
                sigma_a=1.0,
                completion=completion,
                controls=False,
            )
            assert_allclose(arrays[key], alone["reward"])
        demonstrated = np.zeros((env.n_states, 4), dtype=bool)
        demonstrated[phase1["points/state"], phase1["points/action"]] = True
        strict, tie = naive_ranking(arrays["controls/support"], demonstrated)
        assert info["ranking"]["support"] == {"strict": strict, "tie": tie}


def test_continuous_ranking_against_a_loop():
    from stages.method.extend_stage import continuous_ranking

    rng = np.random.default_rng(8)
    states, actions = rng.uniform(-1, 1, size=(50, 2)), rng.choice([-4.0, 4.0], size=50)
    model = RewardModel(
        states,
        actions,
        rng.normal(size=50),
        state_scale=np.array([1.0, 3.0]),
        action_scale=4.0,
        sigma_s=0.05,
        sigma_a=0.25,
        k=3,
        support_radius=0.1,
    )
    mine = [model(states[i : i + 1], actions[i : i + 1])[0] for i in range(50)]
    other = [model(states[i : i + 1], -actions[i : i + 1])[0] for i in range(50)]
    got = continuous_ranking(model, states, actions, np.array([-4.0, 4.0]))  # car's actions
    assert got["strict"] == np.mean([m > o for m, o in zip(mine, other, strict=True)])
    assert got["tie"] == np.mean([m == o for m, o in zip(mine, other, strict=True)])


def test_option_tables_merging_to_a_reward_placed_affinely_per_part():
    """Hand-made: two options, three states, two actions; the merged table M is mapped by
    2 M + 1 on the part `part` and by 0.5 M - 3 off it at the rows 0 and 1, and row 2 (an
    undemonstrated state) is set to anything. At rows 0-1 each option's table is mapped alike;
    the merge is the reward at every state."""
    from stages.method.extend import merge_options, option_tables_merging_to

    raw = np.array(
        [
            [[1.0, 2.0], [3.0, -1.0], [0.0, 0.0]],
            [[4.0, -2.0], [5.0, 0.5], [1.0, 2.0]],
        ]
    )
    pi_omega = np.array([[0.25, 0.75], [0.5, 0.5], [1.0, 0.0]])
    part = np.array([[True, False], [False, True], [False, True]])
    rows = np.array([True, True, False])
    merged = merge_options(raw, pi_omega)
    reward = np.where(part, 2 * merged + 1, 0.5 * merged - 3)
    reward[2] = [7.0, -7.0]
    got = option_tables_merging_to(raw, pi_omega, reward, part=part, rows=rows)
    by_hand = np.where(part[None], 2 * raw + 1, 0.5 * raw - 3)
    np.testing.assert_allclose(got[:, :2], by_hand[:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(merge_options(got, pi_omega), reward, rtol=0, atol=1e-12)
    # row 2: option 0 alone is chosen there, so it carries the reward; option 1 keeps its
    # difference from the merge at each part's slope (off the part 0.5, on it 2)
    np.testing.assert_allclose(got[0, 2], reward[2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        got[1, 2], reward[2] + np.array([0.5, 2.0]) * (raw[1, 2] - raw[0, 2]), atol=1e-12
    )
    # not affine (a completion): every option's table is the merged reward
    flat = option_tables_merging_to(raw, pi_omega, reward, part=part, rows=rows, affine=False)
    np.testing.assert_array_equal(flat, np.broadcast_to(reward, raw.shape))


def test_demonstrated_ranking_ties_within_its_tolerance_and_with_no_or_one_state():
    """Values within 1e-12 of the top (relative beyond 1, absolute below) tie with it; none
    further; one demonstrated state counts alone; none gives (0, 0)."""
    demonstrated = np.array([[True, False, False]])
    for row, expected in (
        ([10.0, 10.0 - 5e-12, 0.0], (0.0, 1.0)),  # within 1e-12 * 10
        ([10.0, 10.0 - 2e-10, 0.0], (1.0, 0.0)),
        ([0.0, -5e-13, -1.0], (0.0, 1.0)),  # within the absolute 1e-12
        ([0.0, -1.5e-12, -1.0], (1.0, 0.0)),
        ([-1.0, 0.0, -2.0], (0.0, 0.0)),
    ):
        assert demonstrated_ranking(np.array([row]), demonstrated) == expected, row
    assert demonstrated_ranking(np.zeros((2, 3)), np.zeros((2, 3), bool)) == (0.0, 0.0)


def test_tabular_extension_refuses_an_unknown_fill_and_fills_every_option_by_kernel():
    """--fill knn fills each option that has points from its own points, whatever the options
    before it hold (option 0 has none here: its table stays 0)."""
    cells = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    args = dict(
        option=np.array([1, 1]),
        state=np.array([0, 2]),
        action=np.array([0, 1]),
        reward=np.array([1.0, -2.0]),
        cells=cells,
        n_options=2,
        n_actions=2,
        k=2,
        sigma_s=1.0,
        sigma_a=1.0,
    )
    table, visited = extend_tabular(fill="knn", **args)
    np.testing.assert_array_equal(table[0], 0.0)
    support = tabular_coordinates(cells[[0, 2]], np.array([0, 1]), n_actions=2, sigma_s=1.0, sigma_a=1.0)
    query = tabular_coordinates(
        cells[[0, 1, 1, 2]], np.array([1, 0, 1, 0]), n_actions=2, sigma_s=1.0, sigma_a=1.0
    )
    assert_allclose(
        table[1][[0, 1, 1, 2], [1, 0, 1, 0]],
        naive_kernel_knn(support, np.array([1.0, -2.0]), query, 2),
        rtol=1e-12,
    )
    assert table[1, 0, 0] == 1.0 and table[1, 2, 1] == -2.0 and visited.sum() == 2
    with pytest.raises(ValueError, match="unknown fill 'mean': choose min, zero or knn"):
        extend_tabular(fill="mean", **args)


def test_kernel_knn_refuses_a_query_of_another_dimension():
    with pytest.raises(ValueError, match="query has dimension 3, the model 2"):
        kernel_knn(np.zeros((4, 2)), np.zeros(4), np.zeros((1, 3)), k=2)


def test_median_neighbour_distance_against_a_loop():
    """Per action, each point's distance to the nearest other point of the same action; an action
    with one point has none; no action with two points gives 0."""
    states = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 1.0], [5.0, 5.0], [5.0, 7.0], [9.0, 9.0], [2.0, 0.0]])
    actions = np.array([0, 0, 0, 1, 1, 2, 1])
    dists = []
    for i, (x, u) in enumerate(zip(states, actions, strict=True)):
        others = [
            np.linalg.norm(x - y)
            for j, (y, v) in enumerate(zip(states, actions, strict=True))
            if v == u and j != i
        ]
        dists += [min(others)] if others else []
    assert median_neighbour_distance(states, actions) == np.median(dists)
    assert median_neighbour_distance(states[[0, 3, 5]], actions[[0, 3, 5]]) == 0.0
    assert median_neighbour_distance(states[[3, 4]], actions[[3, 4]]) == 2.0  # an action with exactly two


def test_optimal_value_completion_at_a_large_reward_scale():
    """Its stopping rule is relative to the reward's scale: a reward of 1e8 completes (to Q* - V*
    from a linear solve of the optimal policy's values) as a reward of 1 does."""
    P = np.zeros((3, 2, 3))
    P[0, 0, 1] = P[0, 1, 2] = P[1, 0, 2] = P[1, 1, 0] = 1.0
    P[2, :, 2] = 1.0
    terminal = np.array([False, False, True])
    for scale in (1.0, 1e8):
        reward = scale * np.array([[0.2, -0.5], [1.0, -1.0], [0.0, 0.0]])
        out = optimal_value_completion(reward, P, gamma=0.9, terminal=terminal)
        policy = np.array([0, 0])  # 0 -> 1 -> goal: 0.2 + 0.9 * 1.0 beats -0.5, 1.0 beats -1 + 0.9 v0
        v = np.zeros(3)
        v[:2] = np.linalg.solve(np.eye(2) - 0.9 * P[[0, 1], policy][:, :2], reward[[0, 1], policy])
        q = reward + 0.9 * P @ np.where(terminal, 0.0, v)
        assert_allclose(out, q - v[:, None], rtol=1e-9, atol=1e-9 * scale)


def test_option_tables_merging_to_at_an_empty_part_and_near_constant_merges():
    """A part with no entry at the rows leaves its slope 0 (no warning of an empty mean); a merge
    constant up to rounding at a scale of 1e6 (spread 3e-8) has no slope, a merge that varies by
    1e-4 there does."""
    import warnings

    pi_omega = np.array([[1.0, 0.0], [1.0, 0.0]])
    rows = np.array([True, True])
    for spread, slope in ((3e-8, 0.0), (1e-4, 2.0)):
        base = 1e6 + spread * np.array([[0.0, 1.0], [2.0, 3.0]])
        raw = np.stack([base, base + 1.0])  # option 1 one above the merge (option 0 alone chosen)
        merged = merge_options(raw, pi_omega)
        reward = 2.0 * (merged - 1e6)
        part = np.ones((2, 2), bool)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            from stages.method.extend import option_tables_merging_to

            got = option_tables_merging_to(raw, pi_omega, reward, part=part, rows=rows)
        assert_allclose(got[1], reward + slope, rtol=0, atol=1e-5, err_msg=str(spread))


def test_tabular_reward_reads_its_table_and_names_the_first_bad_index():
    from stages.method.extend import TabularReward

    R = TabularReward(np.arange(6).reshape(2, 3), gamma=0.9)
    assert R.gamma == 0.9 and TabularReward(np.zeros((2, 3))).gamma is None
    out = R(np.array([1, 0, 1]), np.array([2, 0, 1.0]))
    np.testing.assert_array_equal(out, np.array([5.0, 0.0, 4.0]), strict=True)  # floats from an int table
    for states, actions, message in (
        ([0, 2], [0, 1], "states[1] = 2 is not an index in 0..1"),  # one past the last state
        ([0, -1, 5], [0, 1, 1], "states[1] = -1 is not an index in 0..1"),
        ([0.5, 1], [0, 1], "states[0] = 0.5 is not an index in 0..1"),
        ([0, 1], [1, 3], "actions[1] = 3 is not an index in 0..2"),
        ([1, 1], [1.5, 0], "actions[0] = 1.5 is not an index in 0..2"),
    ):
        with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
            R(np.array(states), np.array(actions))
    for states, actions in (([0, 1], [0]), ([[0]], [[0]])):
        s, a = np.array(states), np.array(actions)
        with pytest.raises(
            ValueError,
            match="^"
            + re.escape(f"states and actions must be two arrays of shape (m,), got {s.shape} and {a.shape}")
            + "$",
        ):
            R(s, a)


def test_transition_reward_adds_the_terminal_value_at_absorbing_steps_only():
    """absorbing as 0/1 integers is a mask, not indices; an absorbing arrival that no demonstration
    reached is worth fill / (1 - gamma), one near a demonstrated end 0; without terminal states
    given, 0 at every state (one value a state)."""
    rng = np.random.default_rng(8)
    states, actions = rng.uniform(-1, 1, (30, 2)), rng.integers(0, 2, 30).astype(float)
    common = dict(state_scale=np.ones(2), action_scale=1.0, sigma_s=0.5, sigma_a=1.0, k=3, support_radius=0.5)
    model = RewardModel(
        states, actions, rng.normal(size=30), terminal_states=states[:1], terminal_radius=0.01, **common
    )
    s, a = states[:4], actions[:4]
    nxt = np.array([states[0], [5.0, 5.0], [5.0, 5.0], [5.0, 5.0]])
    got = model.transition_reward(s, a, nxt, np.array([1, 0, 0, 1]), gamma=0.9)
    base = model(s, a)
    np.testing.assert_allclose(got, base + 0.9 * np.array([0.0, 0.0, 0.0, model.fill / 0.1]), rtol=1e-12)
    loose = RewardModel(states, actions, rng.normal(size=30), terminal_radius=0.01, **common)
    np.testing.assert_array_equal(loose.terminal_value(nxt, gamma=0.9), np.zeros(4), strict=True)


def _chain(n: int, swapped: bool) -> dict:
    """A corridor of n cells as a toy-text model: action 1 moves right (0 when swapped), the other
    left; moving right from the last cell ends the episode with reward 1 (the goal)."""
    model: dict = {}
    for s in range(n):
        moves = {}
        for a in (0, 1):
            right = (a == 1) != swapped
            if right and s == n - 1:
                moves[a] = [(1.0, s, 1.0, True)]
            else:
                moves[a] = [(1.0, min(n - 1, s + 1) if right else max(0, s - 1), 0.0, False)]
        model[s] = moves
    return model


def test_the_state_only_form_reaches_the_goal_where_the_actions_dynamics_changed():
    """A corridor demonstrated going right, its reward placed as for a seeker (-m on the support,
    -1 off it): on the corridor itself both the table and its state-only form (`TabularReward.
    state_only`, max over actions) lead value iteration's policy to the goal from every cell;
    with the actions swapped, the table pays for repeating the demonstrated action, which now
    walks into the wall for ever, while the state-only form, the same for every action, still
    reaches the goal from every cell (AIRL's argument, exactly)."""
    from stages.common.tables import trapped_states
    from stages.method.extend import TabularReward

    n, m = 5, 0.01
    table = np.tile([-1.0, -m], (n, 1))
    R = TabularReward(table, gamma=0.95)
    form = R.state_only()
    np.testing.assert_array_equal(form.table, np.full((n, 2), -m), strict=True)
    assert form.gamma == 0.95 and np.array_equal(R.table, table)  # the original untouched
    for reward in (R.table, form.table):
        reached, trapped = trapped_states(_chain(n, swapped=False), reward, 0.95)
        assert reached.all() and not trapped.any()
    reached, trapped = trapped_states(_chain(n, swapped=True), R.table, 0.95)
    assert reached.all() and trapped.all()  # -m for ever (-0.2 in all) beats a -1 step to the goal
    reached, trapped = trapped_states(_chain(n, swapped=True), form.table, 0.95)
    assert reached.all() and not trapped.any()


def test_fill_below_treats_a_span_within_its_tolerance_as_constant():
    """A span of at most 1e-12 of max(1, |values|) is a constant (fill: min - 1), a larger one the
    range below (fill: min - span): 1e-12 exactly and 5e-13 at scale 1, 5e-12 at scale 10 are
    constant; 1.5e-12 at scale 1 is not."""
    assert fill_below(np.array([0.0, 1e-12])) == -1.0
    assert fill_below(np.array([0.0, 5e-13])) == -1.0
    assert fill_below(np.array([10.0, 10.0 + 5e-12])) == 9.0
    assert fill_below(np.array([0.0, 1.5e-12])) == -1.5e-12


def one_dimensional_model(**options):
    """Support points at states 0, 0.25, 1 (one dimension, unit scale) with actions 0, 0, 1."""
    states, actions = np.array([[0.0], [0.25], [1.0]]), np.array([0.0, 0.0, 1.0])
    common = dict(state_scale=np.ones(1), action_scale=1.0, sigma_s=0.1, sigma_a=0.1, k=1)
    return RewardModel(states, actions, options.pop("values", np.array([1.0, 2.0, 3.0])), **common, **options)


def test_the_support_radius_and_share_hold_at_their_bounds():
    """A query within support_radius of a point of its action is on the support (a bool mask, all
    True without a radius); one farther is off it however often its action is taken there; an
    action holding exactly the share of the state's nearest points is on it, and one within 1e-12
    below the share still is."""
    model = one_dimensional_model(support_radius=0.5)
    on = model.on_support(np.array([[0.7], [0.8], [0.6]]), np.array([0.0, 0.0, 1.0]))
    assert on.dtype == bool and on.tolist() == [True, False, True]  # 0.45, 0.55 and 0.4 away
    at = one_dimensional_model(support_radius=0.25)  # exactly at the radius (0.25 - 0 in floats): on it
    assert at.on_support(np.array([[0.5], [0.5000001]]), np.array([0.0, 0.0])).tolist() == [True, False]
    assert one_dimensional_model().on_support(np.array([[9.0]]), np.array([1.0])).dtype == bool
    # state 0.6: its two nearest points (0.25, 1.0) hold actions 0 and 1, each a share of 1/2
    for share in (0.5, 0.5 + 1e-12):
        shared = one_dimensional_model(support_radius=0.5, support_share=share, support_k=2)
        assert shared.on_support(np.array([[0.6], [0.6]]), np.array([0.0, 1.0])).tolist() == [True, True]
    far = one_dimensional_model(support_radius=0.1, support_share=0.5, support_k=2)
    assert far.on_support(np.array([[0.6]]), np.array([0.0])).tolist() == [False]  # 0.35 from 0.25


def test_the_box_bounds_are_inclusive_per_state_and_a_state_must_be_finite():
    model = one_dimensional_model(state_bounds=np.array([[-np.inf, np.inf]]))
    assert model.inside_box(np.array([[0.0], [np.inf], [np.nan]])).tolist() == [True, False, False]
    boxed = one_dimensional_model(state_bounds=np.array([[0.0, 1.0]]))
    assert boxed.inside_box(np.array([[0.0], [1.0], [1.5], [-0.1]])).tolist() == [True, True, False, False]


def test_integer_values_are_averaged_as_floats():
    """Values given as integers: the kernel average of two equidistant points of one action is
    their mean (1.5), not a truncated integer; k = 2, both points at distance 0.125 of 0.125."""
    states, actions = np.array([[0.0], [0.25], [1.0]]), np.array([0.0, 0.0, 1.0])
    common = dict(state_scale=np.ones(1), action_scale=1.0, sigma_s=0.1, sigma_a=0.1, k=2)
    model = RewardModel(states, actions, np.array([1, 2, 3]), **common)
    assert_allclose(model(np.array([[0.125]]), np.array([0.0])), [1.5], rtol=1e-12)
    assert model.fill == 1 - (3 - 1)


def test_an_action_outside_the_domain_is_named_by_its_first_index():
    model = one_dimensional_model(admissible_actions=[0, 1])
    with pytest.raises(ValueError) as e:
        model(np.zeros((4, 1)), np.array([0.0, 5.0, 1.0, 7.0]))
    assert str(e.value) == "actions[1] = 5 is not an action of the domain ([0.0, 1.0])"
    model(np.zeros((2, 1)), np.array([0.0, 1.0]))  # admissible: no error


def test_a_terminal_arrival_exactly_at_the_radius_is_a_demonstrated_end():
    model = one_dimensional_model(terminal_states=np.array([[0.0]]), terminal_radius=0.5)
    fill = model.fill  # 1 - 2 = -1
    got = model.terminal_value(np.array([[0.5], [-0.5], [0.6]]), gamma=0.5)
    np.testing.assert_array_equal(got, [0.0, 0.0, fill / 0.5])


def test_demonstrated_ranking_ties_at_the_edge_of_its_tolerance():
    """A value exactly 1e-12 (relative) below the maximum ties with it: the demonstrated action 1
    of [1, 1 - 1e-12] shares the largest reward."""
    reward = np.array([[1.0, 1.0 - 1e-12 * max(1.0, abs(1.0))]])
    assert demonstrated_ranking(reward, np.array([[False, True]])) == (0.0, 1.0)


def test_option_tables_merge_with_the_slope_of_a_part_just_above_its_tolerance():
    """A part whose merged values spread by 2e-12 (variance 2e-24, above the tolerance 1e-24 at
    scale 1) has a slope: the reward spreads 3 times as much, so each option keeps 3 times its
    difference from the merge (+-1 -> +-3)."""
    from stages.method.extend import option_tables_merging_to

    merged = np.array([[0.0], [2e-12]])  # (S, A) = (2, 1)
    reward_option = np.stack([merged + 1.0, merged - 1.0])  # (K, S, A): differences +-1 from the merge
    reward = np.array([[5.0], [5.0 + 6e-12]])
    pi_omega = np.full((2, 2), 0.5)
    got = option_tables_merging_to(
        reward_option, pi_omega, reward, part=np.ones((2, 1), bool), rows=np.ones(2, bool)
    )
    assert_allclose(got[0], reward + 3.0, atol=1e-3)
    assert_allclose(got[1], reward - 3.0, atol=1e-3)


def test_tabular_reward_pays_an_undemonstrated_ending_at_terminating_steps_only():
    """`TabularReward` with `ends`: terminal_value 0 at a demonstrated ending and
    `terminal_values` elsewhere; transition_reward adds gamma times it where the step terminates,
    nothing where it goes on; without ends every ending is worth 0; the state-only form keeps
    the ends; ends of another length are refused."""
    from stages.method.extend import TabularReward
    from stages.method.support import terminal_values

    table = np.arange(8.0).reshape(4, 2) / -10
    ends = np.array([False, False, True, False])
    R = TabularReward(table, gamma=0.9, ends=ends)
    cost = terminal_values(np.zeros(1, bool), 0.9)[0]
    np.testing.assert_array_equal(R.terminal_value(np.array([2, 3, 0]), gamma=0.9), [0.0, cost, cost])
    np.testing.assert_array_equal(R.terminal_values(0.9), terminal_values(ends, 0.9))
    s, a, s2 = np.array([0, 1, 1, 3]), np.array([1, 0, 0, 1]), np.array([2, 3, 3, 0])
    done = np.array([True, True, False, False])
    want = table[s, a] + np.array([0.0, 0.9 * cost, 0.0, 0.0])
    np.testing.assert_allclose(R.transition_reward(s, a, s2, done, gamma=0.9), want, rtol=1e-15)
    np.testing.assert_array_equal(R(s, a), table[s, a])  # the call itself: R(s, a) alone
    plain = TabularReward(table)
    assert plain.terminal_values(0.9) is None
    np.testing.assert_array_equal(plain.transition_reward(s, a, s2, done, gamma=0.9), table[s, a])
    np.testing.assert_array_equal(R.state_only().ends, ends)
    with pytest.raises(ValueError, match=r"^ends must have shape \(4,\), got \(3,\)$"):
        TabularReward(table, ends=ends[:3])
    with pytest.raises(ValueError, match=r"^states\[0\] = 4 is not an index in 0..3$"):
        R.terminal_value(np.array([4]), gamma=0.9)


def test_confirmed_endings_against_pairwise_distances():
    """An ending counts where at least ENDING_CONFIRMATIONS endings (itself included) lie within
    the radius in scaled units, counted here by brute force over all pairs; one exactly at the
    radius counts (as `terminal_value` measures), and with none confirmed every ending is kept."""
    from stages.method.extend_stage import ENDING_CONFIRMATIONS, confirmed_endings

    rng = np.random.default_rng(5)
    scale = np.array([2.0, 0.5, 10.0])
    ends = rng.uniform(-1, 1, size=(40, 3)) * scale
    for radius in (0.2, 0.3, 0.45):
        x = ends / scale
        counts = [sum(np.linalg.norm(x[i] - x[j]) <= radius for j in range(len(x))) for i in range(len(x))]
        expected = np.array(counts) >= ENDING_CONFIRMATIONS
        assert 0 < expected.sum() < len(ends)  # the radii split them
        got = confirmed_endings(ends, state_scale=scale, radius=radius)
        np.testing.assert_array_equal(got, expected)
    pair = np.array([[0.0], [0.5], [3.0]])
    np.testing.assert_array_equal(confirmed_endings(pair, state_scale=np.ones(1), radius=0.5), [1, 1, 0])
    apart = np.array([[0.0], [1.0], [2.0]])
    np.testing.assert_array_equal(confirmed_endings(apart, state_scale=np.ones(1), radius=0.5), [1, 1, 1])
    assert confirmed_endings(np.zeros((0, 2)), state_scale=np.ones(2), radius=1.0).shape == (0,)


def line_demonstrations(n_right: int, start_left: int):
    """Demonstrations on the line x = i / 20 (i = 0..20), action 0 steps left and 1 right, the
    episode absorbed at x = 0 or x = 1: n_right episodes from x = 0.5 walking right to x = 1, and
    one from x = start_left / 20 walking left to x = 0 (a noisy expert's accident)."""
    from stages.learners.rollouts import Demonstrations

    episodes = [(list(range(10, 20)), 1, 20)] * n_right + [(list(range(start_left, 0, -1)), 0, 0)]
    states, actions, finals, offsets = [], [], [], [0]
    for cells, action, final in episodes:
        states += [[c / 20] for c in cells]
        actions += [action] * len(cells)
        finals.append([final / 20])
        offsets.append(offsets[-1] + len(cells))
    T = len(actions)
    return Demonstrations(
        offsets=np.array(offsets),
        option=np.zeros(T, np.int64),
        state=np.array(states),
        action=np.array(actions),
        termination=np.zeros(T, bool),
        reward=np.zeros(T),
        final_state=np.array(finals),
        absorbed=np.ones(len(episodes), bool),
    )


def line_optimal_actions(model, gamma: float) -> np.ndarray:
    """(21,) the optimal action at each x = i / 20 under the model's transition reward, by value
    iteration on the deterministic line (the steps into x = 0 and x = 1 absorbing)."""
    x = np.arange(21)[:, None] / 20.0
    V = np.zeros(21)
    for _ in range(2000):
        Q = np.empty((21, 2))
        for a, step in ((0, -1), (1, 1)):
            nxt = np.clip(np.arange(21) + step, 0, 20)
            ends = (nxt == 0) | (nxt == 20)
            r = model.transition_reward(x, np.full(21, float(a)), nxt[:, None] / 20.0, ends, gamma=gamma)
            Q[:, a] = r + gamma * np.where(ends, 0.0, V[nxt])
        V = Q.max(axis=1)
    return Q.argmax(axis=1)


@pytest.mark.parametrize("confirmations, expected", [(1, 0), (None, 1)])
def test_a_learner_near_an_accident_heads_for_the_confirmed_goal(monkeypatch, confirmations, expected):
    """On the line of `line_demonstrations` (four walks right to the goal at x = 1, one
    accident walking left from x = 0.3 to x = 0), a learner at x = 0.25 under the extended
    reward: with every demonstrated ending counted (ENDING_CONFIRMATIONS = 1) the accident
    is worth the goal's 0 and 5 steps left beat 15, so the optimal policy walks into it; with
    the default, the accident is unconfirmed, worth an off-support eternity, and the optimal
    policy walks to the goal from every state."""
    import stages.method.extend_stage as es

    if confirmations is not None:  # None: the default
        monkeypatch.setattr(es, "ENDING_CONFIRMATIONS", confirmations)
    demos = line_demonstrations(4, start_left=6)
    reward = np.full(len(demos.action), -0.01)
    arrays, info = es.extend_kernel(
        demos,
        reward,
        k=3,
        sigma_s=0.05,
        sigma_a=0.001,
        state_scale=np.ones(1),
        action_scale=1.0,
        actions=np.array([0.0, 1.0]),
        state_bounds=np.array([[0.0, 1.0]]),
    )
    assert info["endings"] == {"demonstrated": 5, "confirmed": 5 if confirmations == 1 else 4}
    model = es.kernel_reward_models(arrays, info, actions=np.array([0.0, 1.0]), bounds=np.array([[0.0, 1.0]]))
    policy = line_optimal_actions(model["ocr-irl"], gamma=0.99)
    assert policy[5] == expected  # x = 0.25: 5 steps from the accident, 15 from the goal
    if expected == 1:
        np.testing.assert_array_equal(policy[1:20], 1)  # to the goal from every inner state


@pytest.mark.parametrize("start_left", [3, 9, 14])
def test_with_the_accident_elsewhere_the_default_reaches_the_goal_from_every_state(start_left):
    """The changed layouts of `line_demonstrations`: the accident's walk starts at x = 0.15, 0.45
    or 0.7 (there it crosses the goal walks' states) and, by default, the optimal policy under the
    extended reward walks to the goal from every inner state; the accident's ending is kept out."""
    import stages.method.extend_stage as es

    demos = line_demonstrations(4, start_left=start_left)
    arrays, info = es.extend_kernel(
        demos,
        np.full(len(demos.action), -0.01),
        k=3,
        sigma_s=0.05,
        sigma_a=0.001,
        state_scale=np.ones(1),
        action_scale=1.0,
        actions=np.array([0.0, 1.0]),
        state_bounds=np.array([[0.0, 1.0]]),
    )
    assert info["endings"] == {"demonstrated": 5, "confirmed": 4}
    model = es.kernel_reward_models(arrays, info, actions=np.array([0.0, 1.0]), bounds=np.array([[0.0, 1.0]]))
    np.testing.assert_array_equal(line_optimal_actions(model["ocr-irl"], gamma=0.99)[1:20], 1)
