"""The support-aware extension of imported tabular rewards (stages.method.support.py): the share
test against a brute-force count, the feature kernel against a naive loop, the expert's
log-probability against a direct sum, and termination handling on tiny MDPs solved exactly."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from stages.method.support import (
    STEP_MARGIN,
    UNDEMONSTRATED_END,
    demonstrated_counts,
    demonstrated_ends,
    expert_log_probability,
    expert_policy,
    expert_rows,
    expert_termination,
    nearest_distance,
    share_support,
    terminal_values,
    termination_scaled,
)


def test_share_test_against_a_brute_force_count():
    rng = np.random.default_rng(0)
    K, S, A, T = 2, 6, 4, 300
    option, state = rng.integers(0, K, T), rng.integers(0, S, T)
    action = np.where(rng.random(T) < 0.7, state % A, rng.integers(0, A, T))
    counts = demonstrated_counts(option, state, action, n_options=K, n_states=S, n_actions=A)
    steps = Counter(zip(option.tolist(), state.tolist(), action.tolist(), strict=True))
    at = Counter(zip(option.tolist(), state.tolist(), strict=True))
    for share in (0.0, 0.25, 0.4):
        kept = share_support(counts, share)
        for w in range(K):
            for s in range(S):
                for a in range(A):
                    n = steps[(w, s, a)]
                    expected = n > 0 and n / at[(w, s)] >= share
                    assert kept[w, s, a] == expected, (share, w, s, a)
    assert share_support(counts, 0.25).sum() < share_support(counts, 0.0).sum()  # the test drops some
    # at least one action of every visited (w, s) survives 1/|A| (its largest share is at least that)
    assert (share_support(counts, 1 / A).any(axis=2) == (counts.sum(axis=2) > 0)).all()
    # at the boundary: every action taken equally often keeps all of them, at share 1/|A| exactly
    even = np.zeros((1, 2, A), dtype=np.int64)
    even[0, 0] = 3  # each action 3 times: shares 1/A
    even[0, 1, :2] = [1, 3]  # shares 1/4 and 3/4
    kept = share_support(even, 1 / A)
    assert kept[0, 0].all() and kept[0, 1].tolist() == [True, True, False, False]


def test_expert_rows_place_the_fit_below_the_support_at_undemonstrated_states_only():
    rng = np.random.default_rng(1)
    S, A = 30, 3
    log_pi = np.log(rng.dirichlet(np.ones(A), size=S))
    demonstrated = rng.random(S) < 0.5
    out = expert_rows(log_pi, demonstrated)
    assert np.isnan(out[demonstrated]).all()
    rest = out[~demonstrated]
    lo, hi = log_pi[~demonstrated].min(), log_pi[~demonstrated].max()
    np.testing.assert_allclose(rest, -1 + (1 - 3 * STEP_MARGIN) * (log_pi[~demonstrated] - lo) / (hi - lo))
    # the order of the fit within every row is kept: the expert's action is the least costly
    np.testing.assert_array_equal(rest.argmax(axis=1), log_pi[~demonstrated].argmax(axis=1))
    # a uniform (tabular) fit knows nothing there: the fill
    np.testing.assert_array_equal(expert_rows(np.full((S, A), -np.log(A)), demonstrated)[~demonstrated], -1)


def test_nearest_distance_against_a_naive_loop():
    rng = np.random.default_rng(4)
    features, demonstrated = rng.normal(size=(20, 3)), rng.random(20) < 0.4
    d = nearest_distance(features, demonstrated)
    naive = [np.linalg.norm(features[demonstrated] - x, axis=1).min() for x in features]
    np.testing.assert_allclose(d, naive, rtol=1e-12)
    assert (d[demonstrated] == 0).all()


def test_expert_log_probability_against_the_mixture_of_option_policies():
    rng = np.random.default_rng(2)
    K, S, A = 3, 5, 4
    theta, q_omega = rng.normal(size=(K, S, A)) * 30, rng.normal(size=(S, K))
    pi = expert_policy(theta, q_omega, temperature=2.0, temperature_omega=0.5)
    direct = np.zeros((S, A))
    for s in range(S):
        p_omega = np.exp(q_omega[s] / 0.5) / np.exp(q_omega[s] / 0.5).sum()
        for w in range(K):
            p = np.exp(theta[w, s] / 2.0 - (theta[w, s] / 2.0).max())
            direct[s] += p_omega[w] * p / p.sum()
    np.testing.assert_allclose(pi, direct, rtol=1e-12)
    np.testing.assert_allclose(pi.sum(axis=1), 1.0, rtol=1e-12)
    log_pi = expert_log_probability(theta, q_omega, temperature=2.0, temperature_omega=0.5)
    np.testing.assert_allclose(np.exp(log_pi), direct, rtol=1e-10)
    assert np.isfinite(
        expert_log_probability(theta * 1e4, q_omega, temperature=1.0, temperature_omega=1.0)
    ).all()


@pytest.mark.parametrize("n", [1, 2, 19, 20, 21])
def test_the_relation_to_termination_is_the_majority_of_the_demonstrations(n):
    """At its boundaries: none, one, all but one and all of n absorbed, and exactly half."""
    for absorbed in (0, 1, n - 1, n):
        if 0 <= absorbed <= n:
            expected = "seeks" if absorbed >= n / 2 else "avoids"
            assert expert_termination(np.arange(n) < absorbed) == expected
    if n % 2 == 0:
        assert expert_termination(np.arange(n) < n // 2) == "seeks"  # half: seeks
        assert expert_termination(np.arange(n) < n // 2 - 1) == "avoids"


def optimal_policy(reward: np.ndarray, nxt: np.ndarray, absorbing: np.ndarray, gamma: float) -> np.ndarray:
    """Greedy actions (S,) of Q* on a deterministic MDP (next state nxt (S, A)) whose absorbing
    states have value 0, by value iteration to convergence."""
    v = np.zeros(len(reward))
    for _ in range(100_000):
        q = reward + gamma * np.where(absorbing[nxt], 0.0, v[nxt])
        if np.abs(q.max(axis=1) - v).max() < 1e-13:
            break
        v = q.max(axis=1)
    return q, q.argmax(axis=1)


def test_a_goal_seeking_expert_is_followed_to_the_goal_not_around_a_loop():
    # a corridor 0 - 1 - 2 - 3 - goal 4; actions left 0, right 1. The noisy expert goes right but
    # took left at 2 as often as right, so the support holds a loop 1 -> 2 -> 1.
    nxt = np.array([[0, 1], [0, 2], [1, 3], [2, 4], [4, 4]])
    absorbing = np.array([False, False, False, False, True])
    support = np.zeros((5, 2), bool)
    support[[0, 1, 2, 3], 1] = True
    support[2, 0] = True
    indicator = np.where(support, 0.0, -1.0)  # the support indicator's table
    q_raw, _ = optimal_policy(indicator, nxt, absorbing, 0.99)
    assert q_raw[2, 0] == pytest.approx(q_raw[2, 1])  # as is: wandering ties with the goal
    q, greedy = optimal_policy(termination_scaled(indicator, support, "seeks"), nxt, absorbing, 0.99)
    np.testing.assert_array_equal(greedy[:4], 1)
    assert q[2, 1] > q[2, 0] + STEP_MARGIN / 2  # two steps saved, each costing at least the margin


def test_a_termination_avoiding_expert_is_followed_and_the_fall_avoided():
    # states 0..2 and an absorbing fall 3; action 0 moves along the ring 0 -> 1 -> 2 -> 0, action 1
    # falls. The expert never falls; the recovered values on its support are negative, so with
    # every reward below the absorbing value 0 the learner's best is to fall at once.
    nxt = np.array([[1, 3], [2, 3], [0, 3], [3, 3]])
    absorbing = np.array([False, False, False, True])
    support = np.zeros((4, 2), bool)
    support[:3, 0] = True
    recovered = np.array([[-0.2, -1.0], [-0.5, -1.0], [-0.3, -1.0], [-1.0, -1.0]])
    shifted = recovered - recovered.max()  # the [-1, 0] map of the four-rooms evaluation
    _, greedy_raw = optimal_policy(shifted, nxt, absorbing, 0.99)
    assert (greedy_raw[:3] == 1).any()  # as is: the learner falls
    scaled = termination_scaled(recovered, support, "avoids")
    assert (scaled[support] >= STEP_MARGIN).all() and (scaled[~support] <= -STEP_MARGIN).all()
    _, greedy = optimal_policy(scaled, nxt, absorbing, 0.99)
    np.testing.assert_array_equal(greedy[:3], 0)


def test_scaling_keeps_the_order_within_the_support_and_off_it():
    rng = np.random.default_rng(3)
    table = rng.normal(size=(7, 3))
    support = rng.random((7, 3)) < 0.5
    for relation in ("seeks", "avoids"):
        out = termination_scaled(table, support, relation)
        for part in (support, ~support):
            order = np.argsort(table[part], kind="stable")
            assert (np.diff(out[part][order]) >= -1e-15).all()
    seeks = termination_scaled(table, support, "seeks")
    assert seeks.max() == pytest.approx(-STEP_MARGIN) and seeks.min() == pytest.approx(-1.0)


def test_env_epic_measures_against_the_environments_own_expected_reward():
    import gymnasium as gym

    from stages.domains.imported.tabular_env import env_epic, next_states
    from stages.learners.rollouts import Demonstrations

    env = gym.make("FrozenLake-v1")
    P = env.unwrapped.P
    own = np.array([[sum(p * r for p, _, r, _ in P[s][a]) for a in range(4)] for s in range(16)])
    rng = np.random.default_rng(4)
    state = rng.integers(0, 16, 40)
    demos = Demonstrations(
        offsets=np.array([0, 25, 40]),
        option=np.zeros(40, np.int64),
        state=state,
        action=rng.integers(0, 4, 40),
        termination=np.isin(np.arange(40), [0, 25]),
        reward=np.zeros(40),
        final_state=np.array([15, 3]),
        absorbed=np.array([True, False]),
    )
    np.testing.assert_array_equal(next_states(demos)[[23, 24, 39]], [state[24], 15, 3])
    shaped = 3.0 * own + 2.0  # a positive affine copy: distance 0
    other = rng.normal(size=(16, 4))
    rewards = [("copy", shaped), ("negated", -own), ("other", other)]
    found = env_epic("FrozenLake-v1", rewards, demos, gamma=0.99)
    for coverage in ("uniform", "demonstrations"):
        assert found[coverage]["copy"] == pytest.approx(0.0, abs=1e-10)
        assert found[coverage]["negated"] == pytest.approx(1.0, abs=1e-10)
    # the demonstrations' coverage is theirs: their own transitions, not the uniform one
    from stages.common.epic import empirical_coverage, epic_distance

    theirs = empirical_coverage(demos.state, demos.action, next_states(demos), 16, 4)
    expected = epic_distance(other, own, gamma=0.99, coverage=theirs)
    assert found["demonstrations"]["other"] == pytest.approx(expected, rel=1e-12)
    assert abs(found["demonstrations"]["other"] - found["uniform"]["other"]) > 0.01


@pytest.mark.parametrize("relation", ["seeks", "avoids"])
def test_placed_point_values_put_the_kernel_fill_against_the_absorbing_value(relation):
    from stages.method.extend import fill_below
    from stages.method.support import placed_point_values

    values = np.random.default_rng(5).normal(size=50) * 7 + 3
    placed = placed_point_values(values, relation)
    np.testing.assert_array_equal(np.argsort(placed, kind="stable"), np.argsort(values, kind="stable"))
    if relation == "seeks":  # every step below 0, the fill at -1
        assert placed.max() == pytest.approx(-STEP_MARGIN) and fill_below(placed) == pytest.approx(-1.0)
    else:  # the support above 0, the fill below
        assert placed.min() == pytest.approx(STEP_MARGIN) and placed.max() == pytest.approx(1.0)
        assert fill_below(placed) < 0
    constant = placed_point_values(np.zeros(4), relation)  # the support indicator
    assert (constant < 0).all() if relation == "seeks" else (constant > 0).all()
    assert fill_below(constant) < 0


def test_with_no_absorbing_state_demonstrated_every_absorbing_arrival_is_off_the_support():
    from stages.method.extend import RewardModel

    rng = np.random.default_rng(6)
    states, actions = rng.uniform(-1, 1, (40, 2)), rng.integers(0, 2, 40).astype(float)
    common = dict(state_scale=np.ones(2), action_scale=1.0, sigma_s=0.5, sigma_a=1.0, k=4, support_radius=0.5)
    values = rng.normal(size=40)
    none = RewardModel(
        states, actions, values, terminal_states=np.zeros((0, 2)), terminal_radius=0.1, **common
    )
    far = rng.uniform(-1, 1, (5, 2))
    np.testing.assert_allclose(none.terminal_value(far, gamma=0.9), none.fill / 0.1)
    some = RewardModel(states, actions, values, terminal_states=far[:1], terminal_radius=0.1, **common)
    assert some.terminal_value(far[:1], gamma=0.9)[0] == 0.0
    unknown = RewardModel(states, actions, values, **common)  # no terminal handling asked for
    np.testing.assert_array_equal(unknown.terminal_value(far, gamma=0.9), 0.0)


def test_env_model_reads_the_toy_text_table():
    import gymnasium as gym

    from stages.domains.imported.tabular_env import env_model

    P, terminal = env_model("FrozenLake-v1", 16, 4)
    table = gym.make("FrozenLake-v1").unwrapped.P
    brute = np.zeros((16, 4, 16))
    ends = np.zeros(16, bool)
    for s in range(16):
        for a in range(4):
            for p, s2, _, done in table[s][a]:
                brute[s, a, s2] += p
                ends[s2] |= bool(done) and p > 0
    np.testing.assert_allclose(P, brute, atol=1e-15)
    np.testing.assert_array_equal(terminal, ends)
    np.testing.assert_array_equal(np.flatnonzero(terminal), [5, 7, 11, 12, 15])  # the holes and the goal


@pytest.mark.parametrize("relation, edge", [("seeks", -STEP_MARGIN), ("avoids", STEP_MARGIN)])
def test_a_constant_support_goes_to_the_bands_edge_next_to_zero_in_tables_and_kernels(relation, edge):
    from stages.method.support import placed_point_values

    support = np.zeros((3, 2), bool)
    support[:, 0] = True
    table = termination_scaled(np.zeros((3, 2)), support, relation)  # the support indicator's
    np.testing.assert_array_equal(table[:, 0], edge)
    np.testing.assert_array_equal(table[:, 1], -1.0)
    np.testing.assert_array_equal(placed_point_values(np.zeros(5), relation), edge)


def test_a_span_within_the_tolerance_is_constant_and_one_beyond_it_is_spread():
    """`_onto`'s constant test: a span of at most 1e-12 of max(1, |values|) maps to the constant, a
    larger one onto [lo, hi] — at scale 1 (1e-12 exactly is constant, 1.5e-12 is not; 5e-13 is
    constant however small the values are) and at scale 10 (5e-12 is within 1e-11)."""
    from stages.method.support import _onto

    for values, constant in (
        ([0.0, 1e-12], True),
        ([0.0, 5e-13], True),
        ([0.0, 1.5e-12], False),
        ([10.0, 10.0 + 5e-12], True),
        ([0.0, 2.0], False),
    ):
        out = _onto(np.array(values), -1.0, -0.5)
        expected = [-1.0, -1.0] if constant else [-1.0, -0.5]
        np.testing.assert_array_equal(out, expected, err_msg=str(values), strict=True)
    np.testing.assert_array_equal(
        _onto(np.zeros(3), -1.0, -0.5, constant=-0.7), np.full(3, -0.7), strict=True
    )


@pytest.mark.parametrize("relation", ["seeks", "mixed", "avoids"])
def test_placed_constant_values_sit_at_the_band_next_to_the_absorbing_value(relation):
    """The support indicator (every point value equal) lands at -m for a seeker (and a 0.2.0 file's
    "mixed", read as seeking) and at m for an avoider, one value per point; an unknown relation is
    refused."""
    from stages.method.support import placed_point_values

    m = STEP_MARGIN
    expected = m if relation == "avoids" else -m
    placed = placed_point_values(np.full(4, 3.0), relation)
    np.testing.assert_array_equal(placed, np.full(4, expected), strict=True)
    values = np.array([2.0, -1.0, 0.5])
    lo, hi = (m, 1.0) if relation == "avoids" else (-(1 + m) / 2, -m)
    np.testing.assert_allclose(
        placed_point_values(values, relation), lo + (hi - lo) * (values + 1.0) / 3.0, rtol=1e-14, atol=1e-15
    )
    with pytest.raises(ValueError, match="unknown relation to termination 'never': seeks or avoids"):
        placed_point_values(values, "never")


@pytest.mark.parametrize("relation", ["seeks", "mixed", "avoids"])
def test_termination_scaled_puts_the_support_in_its_band_and_the_rest_below(relation):
    """Exact bands against a direct affine map: the support onto [-2m, -m] (seeks, mixed) or
    [m, 2m] (avoids), the rest onto [-1, -3m]; a table all on the support, or all off it, is
    placed the same way (no empty part is mapped)."""
    m = STEP_MARGIN
    table = np.array([[0.3, -2.0, 1.0], [0.1, 4.0, -1.0]])
    support = np.array([[True, False, True], [True, False, False]])
    band = (m, 2 * m) if relation == "avoids" else (-2 * m, -m)

    def onto(x, lo, hi):
        return lo + (hi - lo) * (x - x.min()) / (x.max() - x.min())

    expected = np.empty_like(table)
    expected[support] = onto(table[support], *band)
    expected[~support] = onto(table[~support], -1.0, -3 * m)
    np.testing.assert_allclose(termination_scaled(table, support, relation), expected, rtol=1e-14, atol=1e-15)
    everywhere = np.ones_like(support)
    np.testing.assert_allclose(
        termination_scaled(table, everywhere, relation), onto(table, *band), rtol=1e-14, atol=1e-15
    )
    nowhere = np.zeros_like(support)
    np.testing.assert_allclose(
        termination_scaled(table, nowhere, relation), onto(table, -1.0, -3 * m), rtol=1e-14, atol=1e-15
    )
    with pytest.raises(ValueError, match="unknown relation to termination 'never': seeks or avoids"):
        termination_scaled(table, support, "never")


def test_counts_and_shares_at_sparse_visits():
    """The last (option, state, action) never demonstrated (the count table keeps its shape), a
    state visited once (its one action has share 1), states never visited (no share, and no
    warning of a division by zero)."""
    import warnings

    option, state, action = np.array([0, 0, 1, 1, 1]), np.array([0, 1, 1, 1, 0]), np.array([2, 0, 1, 1, 0])
    counts = demonstrated_counts(option, state, action, n_options=2, n_states=3, n_actions=3)
    expected = np.zeros((2, 3, 3), np.int64)
    for w, s, a in zip(option, state, action, strict=True):
        expected[w, s, a] += 1
    np.testing.assert_array_equal(counts, expected, strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        kept = share_support(counts, 1 / 3)
    np.testing.assert_array_equal(kept, counts > 0)  # every visited pair holds its state's whole share
    assert kept[0, 0, 2] and kept[0, 1, 0] and kept[1, 0, 0]  # the states visited once keep their action


def test_no_demonstration_tells_nothing_of_termination_or_distance():
    """An empty set of demonstrations avoids termination (no absorbed share, no warning of an empty
    mean), and with no demonstrated state every distance is infinite."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert expert_termination(np.zeros(0, bool)) == "avoids"
    np.testing.assert_array_equal(
        nearest_distance(np.zeros((3, 2)), np.zeros(3, bool)), np.full(3, np.inf), strict=True
    )


def test_termination_info_counts_the_absorbed_demonstrations():
    from stages.method.support import termination_info

    absorbed = np.array([True, False, True, True])
    assert termination_info(absorbed) == {
        "relation": "seeks",
        "absorbed": 3,
        "episodes": 4,
        "step_margin": 0.01,
    }
    assert termination_info(absorbed[1:2])["relation"] == "avoids"


def test_state_only_is_each_states_best_entry_for_every_action():
    from stages.method.support import state_only

    table = np.array([[0.2, -1.0, 0.5], [-3.0, -2.0, -4.0]])
    np.testing.assert_array_equal(state_only(table), [[0.5, 0.5, 0.5], [-2.0, -2.0, -2.0]], strict=True)


def test_a_share_within_rounding_below_the_threshold_passes_the_share_test():
    """`share_support` keeps a share within 1e-12 below `share` (rounding of 1/|A| and the like):
    two actions taken once each hold 1/2, which passes a threshold of 1/2 + 1e-12 and not 1/2 + 1e-9."""
    counts = np.array([[[1, 1, 0]]])
    assert share_support(counts, 0.5 + 1e-12).tolist() == [[[True, True, False]]]
    assert share_support(counts, 0.5 + 1e-9).tolist() == [[[False, False, False]]]


def test_demonstrated_ends_are_a_seekers_absorbed_final_states_and_none_of_an_avoiders():
    final, absorbed = np.array([3, 4, 4, 2, 1]), np.array([True, True, False, True, False])
    want = np.zeros(6, bool)
    want[[2, 3, 4]] = True  # 1 ended truncated only; 4 once truncated, once absorbed
    np.testing.assert_array_equal(demonstrated_ends(final, absorbed, "seeks", 6), want, strict=True)
    np.testing.assert_array_equal(demonstrated_ends(final, absorbed, "avoids", 6), np.zeros(6, bool))
    assert not demonstrated_ends(final[:0], absorbed[:0], "seeks", 6).any()


@pytest.mark.parametrize("gamma", [0.0, 0.9, 0.99])
def test_an_undemonstrated_ending_costs_nine_tenths_of_the_supports_cheapest_eternity(gamma):
    ends = np.array([False, True, False])
    want = -0.9 * 0.01 / (1.0 - gamma)
    assert UNDEMONSTRATED_END == 0.9 and STEP_MARGIN == 0.01
    np.testing.assert_allclose(terminal_values(ends, gamma), [want, 0.0, want], rtol=1e-15, atol=0)
    for bad in (1.0, -0.1):
        with pytest.raises(ValueError, match=r"^gamma must be in \[0, 1\), got"):
            terminal_values(ends, bad)


def _corridor_with_lava(n: int) -> dict:
    """Cells 0..n-1; action 0 left, 1 right; left of 0 the lava (state n), right of n-1 the goal
    (state n+1, reward 1): both absorbing, both reached by a terminating step."""
    model: dict = {}
    for s in range(n):
        model[s] = {
            0: [(1.0, n, 0.0, True)] if s == 0 else [(1.0, s - 1, 0.0, False)],
            1: [(1.0, n + 1, 1.0, True)] if s == n - 1 else [(1.0, s + 1, 0.0, False)],
        }
    for s in (n, n + 1):
        model[s] = {a: [(1.0, s, 0.0, True)] for a in (0, 1)}
    return model


def test_beside_an_undemonstrated_ending_the_way_round_to_the_demonstrated_one_wins():
    """A corridor off the support (every step -3m, the fitted expert's cheapest off-support
    step): from the cell beside the lava the lava ends the costs at once, worth -3m, against
    -3m (1 - gamma^n) / (1 - gamma) for the n steps to the goal. With the lava an undemonstrated
    ending (-0.9 m / (1 - gamma) on arrival) the way round wins from every cell; the values of
    both policies by hand, and the no-trap check, agree."""
    from stages.common.tables import optimal_q, table_arrays, trapped_states, with_terminal_value

    n, gamma, c = 6, 0.99, 3 * STEP_MARGIN
    model = _corridor_with_lava(n)
    reward = np.full((n + 2, 2), -c)
    ends = np.zeros(n + 2, bool)
    ends[n + 1] = True
    terminal = terminal_values(ends, gamma)
    _, moves, going_on = table_arrays(model, n + 2, 2)
    q = optimal_q(with_terminal_value(reward, moves, going_on, terminal, gamma), going_on, gamma)
    route = -c * (1 - gamma**n) / (1 - gamma)
    assert q[0, 1] == pytest.approx(route, rel=1e-9)
    assert q[0, 0] == pytest.approx(-c - gamma * UNDEMONSTRATED_END * STEP_MARGIN / (1 - gamma), rel=1e-12)
    np.testing.assert_array_equal(q[:n].argmax(axis=1), 1)
    reached, trapped = trapped_states(model, reward, gamma, terminal=terminal)
    assert reached[:n].all() and not trapped.any()
    q0 = optimal_q(reward, going_on, gamma)  # every ending worth 0
    assert q0[0, 0] == pytest.approx(-c) and q0[0, 0] > q0[0, 1]
    _, trapped = trapped_states(model, reward, gamma)
    assert trapped[0] and not trapped[n - 1]


def _beside_the_lava(route: int, turn: float, forward: float) -> tuple[dict, np.ndarray, np.ndarray]:
    """State 0 faces the lava (state route + 1, absorbing, undemonstrated) off the support:
    action 0 steps in (cost `forward`), action 1 turns (cost `turn`) onto the support, states
    1..route, where action 1 goes on at the band's cheapest step m and the last one enters the
    goal (state route + 2, the demonstrated ending); action 0 there stays put off the support
    (cost 1). Returns (model, reward (S, 2), ends (S,))."""
    lava, goal = route + 1, route + 2
    model: dict = {0: {0: [(1.0, lava, 0.0, True)], 1: [(1.0, 1, 0.0, False)]}}
    for s in range(1, route + 1):
        model[s] = {
            0: [(1.0, s, 0.0, False)],
            1: [(1.0, s + 1, 0.0, False) if s < route else (1.0, goal, 1.0, True)],
        }
    for s in (lava, goal):
        model[s] = {a: [(1.0, s, 0.0, True)] for a in (0, 1)}
    reward = np.zeros((route + 3, 2))
    reward[0] = [-forward, -turn]
    reward[1 : route + 1] = [-1.0, -STEP_MARGIN]
    ends = np.zeros(route + 3, bool)
    ends[goal] = True
    return model, reward, ends


def test_beside_the_lava_an_off_support_turn_onto_the_support_beats_the_undemonstrated_ending():
    """LavaCorridor's report seed 15, by hand: facing the lava in the row the expert never
    walked, the fitted expert's rows price stepping in at 0.17 and the turn onto the walked row
    at 0.7; the walked row then costs m a step for 6 steps to the goal. The way round is worth
    -0.7 - gamma m (1 - gamma^6) / (1 - gamma) = -0.80; the lava -0.17 - gamma u m / (1 - gamma):
    -0.67 at u = 0.5 (the lava wins: trapped), -1.06 at the default 0.9 (the way round wins)."""
    from stages.common.tables import optimal_q, table_arrays, trapped_states, with_terminal_value

    gamma, route = 0.99, 6
    model, reward, ends = _beside_the_lava(route, turn=0.7, forward=0.17)
    _, moves, going_on = table_arrays(model, route + 3, 2)
    way_round = -0.7 - gamma * STEP_MARGIN * (1 - gamma**route) / (1 - gamma)
    half = np.where(ends, 0.0, -0.5 * STEP_MARGIN / (1 - gamma))
    for u, terminal, trapped_at_0 in ((0.9, terminal_values(ends, gamma), False), (0.5, half, True)):
        q = optimal_q(with_terminal_value(reward, moves, going_on, terminal, gamma), going_on, gamma)
        assert q[0, 1] == pytest.approx(way_round, rel=1e-9)
        assert q[0, 0] == pytest.approx(-0.17 - gamma * u * STEP_MARGIN / (1 - gamma), rel=1e-12)
        _, trapped = trapped_states(model, reward, gamma, terminal=terminal)
        assert bool(trapped[0]) is trapped_at_0 and not trapped[1 : route + 1].any()


@pytest.mark.parametrize("gamma", [0.9, 0.99])
def test_ending_after_a_cheapest_step_beats_looping_on_cheapest_steps_for_ever(gamma):
    """One state, two actions at the support band's cheapest step m: stay for ever (worth
    -m / (1 - gamma)) or end in an undemonstrated absorbing state (worth -m + gamma terminal).
    Ending wins at the default cost (it is below the bound, 1); at the bound they tie."""
    from stages.common.tables import optimal_q, table_arrays, with_terminal_value

    model = {
        0: {0: [(1.0, 0, 0.0, False)], 1: [(1.0, 1, 0.0, True)]},
        1: {a: [(1.0, 1, 0.0, True)] for a in (0, 1)},
    }
    reward = np.full((2, 2), -STEP_MARGIN)
    _, moves, going_on = table_arrays(model, 2, 2)
    ends = np.zeros(2, bool)
    q = optimal_q(
        with_terminal_value(reward, moves, going_on, terminal_values(ends, gamma), gamma), going_on, gamma
    )
    forever = -STEP_MARGIN / (1 - gamma)  # the value of staying for ever
    assert q[0, 1] == pytest.approx(-STEP_MARGIN * (1 + gamma * UNDEMONSTRATED_END / (1 - gamma)), rel=1e-12)
    assert q[0, 1] > forever + 0.05 * STEP_MARGIN * gamma / (1 - gamma) and q[0].argmax() == 1
    tie = with_terminal_value(reward, moves, going_on, np.full(2, -STEP_MARGIN / (1 - gamma)), gamma)
    q = optimal_q(tie, going_on, gamma)
    assert q[0, 1] == pytest.approx(forever, rel=1e-9) and q[0, 0] == pytest.approx(forever, rel=1e-9)


def test_with_terminal_value_against_a_loop_over_the_outcomes():
    from stages.common.tables import table_arrays, with_terminal_value

    rng = np.random.default_rng(0)
    S, A, gamma = 5, 2, 0.9
    model = {
        s: {
            a: [
                (0.3, int(rng.integers(S)), 0.0, bool(rng.random() < 0.5)),
                (0.7, int(rng.integers(S)), 0.0, bool(rng.random() < 0.5)),
            ]
            for a in range(A)
        }
        for s in range(S)
    }
    reward, terminal = rng.normal(size=(S, A)), rng.normal(size=S)
    _, moves, going_on = table_arrays(model, S, A)
    want = reward.copy()
    for s in range(S):
        for a in range(A):
            for p, s2, _, done in model[s][a]:
                want[s, a] += gamma * p * terminal[s2] * done
    np.testing.assert_allclose(
        with_terminal_value(reward, moves, going_on, terminal, gamma), want, rtol=1e-14
    )
