"""Vectorised SARSA against a naive one-run loop that draws the same random numbers, and the
rescaling of recovered rewards."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose
from scipy.special import softmax

from stages.domains.four_rooms.world import FourRooms
from stages.learners.sarsa import SarsaConfig, rescale_to_default, sarsa_learning_curves


def naive_sarsa(env, reward_table, config, rng, goal=None):
    """One run, plain Python, the same sequence of generator calls as the vectorised code."""
    q = np.zeros((env.n_states, env.n_actions))
    cum = lambda p: np.minimum((np.cumsum(p) < rng.random(1)[0]).sum(), len(p) - 1)  # noqa: E731
    returns, steps = [], []
    s = int(env.sample_start(1, rng)[0])
    a = int(cum(softmax(q[s] / config.temperature)))
    ep_ret, ep_len = 0.0, 0
    while len(returns) < config.episodes:
        u = rng.random(1)[0]
        s2 = int(np.sum(env.cumulative_transitions[s, a] < u))
        done = s2 == (env.goal_state if goal is None else goal)
        r_default = 0.0 if done else -1.0
        r = r_default if reward_table is None else reward_table[s, a]
        a2 = int(cum(softmax(q[s2] / config.temperature)))
        target = r + config.gamma * (0.0 if done else q[s2, a2])
        q[s, a] += config.alpha * (target - q[s, a])
        ep_ret += r_default
        ep_len += 1
        s, a = s2, a2
        if done or ep_len >= config.max_steps:
            returns.append(ep_ret)
            steps.append(ep_len)
            ep_ret, ep_len = 0.0, 0
            s = int(env.sample_start(1, rng)[0])
            a = int(cum(softmax(q[s] / config.temperature)))
    return np.array(returns), np.array(steps)


def test_vectorised_sarsa_equals_naive_loop():
    env = FourRooms()
    config = SarsaConfig(runs=1, episodes=8, max_steps=60)
    table = np.random.default_rng(3).uniform(-1, 0, size=(env.n_states, 4))
    for reward in (None, table):
        r1, s1 = sarsa_learning_curves(env, reward, config, np.random.default_rng(11))
        r2, s2 = naive_sarsa(env, reward, config, np.random.default_rng(11))
        assert_allclose(r1[0], r2)
        np.testing.assert_array_equal(s1[0], s2)
    goal = int(env.transfer_goals[3])  # the transfer task: a goal of its own
    r1, s1 = sarsa_learning_curves(env, table[None], config, np.random.default_rng(5), goals=np.array([goal]))
    r2, s2 = naive_sarsa(env, table, config, np.random.default_rng(5), goal=goal)
    assert_allclose(r1[0], r2)
    np.testing.assert_array_equal(s1[0], s2)


def test_returns_are_default_reward_returns_and_learning_helps():
    env = FourRooms()
    config = SarsaConfig(runs=8, episodes=60)
    ret, steps = sarsa_learning_curves(env, None, config, np.random.default_rng(0))
    reached = steps < config.max_steps
    assert_allclose(ret[reached], -(steps[reached] - 1.0))  # -1 a step, 0 for the goal step
    assert ret[:, -10:].mean() > ret[:, :10].mean() + 50


def test_rescale_to_default():
    r = np.array([[2.0, -1.0], [0.5, 3.0]])
    out, lo, hi = rescale_to_default(r)
    assert (lo, hi) == (-1.0, 3.0)
    assert_allclose(out, -1.0 + (r + 1.0) / 4.0)
    const, _, _ = rescale_to_default(np.full((2, 2), 0.3))
    assert_allclose(const, -1.0)


def test_softmax_rows_is_scipys_softmax_bit_for_bit():
    from scipy.special import softmax

    from stages.learners.sarsa import softmax_rows

    rng = np.random.default_rng(0)
    for scale in (0.01, 1.0, 30.0, 1e3):
        x = rng.normal(size=(57, 4)) * scale
        np.testing.assert_array_equal(softmax_rows(x), softmax(x, axis=1))


def test_conditions_run_together_return_what_each_returns_alone():
    """sarsa_conditions batches the runs of several conditions (a table reward, the default
    reward, per-run tables with moved goals, a policy followed with step size 0) while each
    draws from its own generator: bitwise the arrays of one condition at a time."""
    from stages.learners.sarsa import Condition, sarsa_conditions

    env = FourRooms()
    rng = np.random.default_rng(2)
    table = -rng.random((env.n_states, env.n_actions))
    goals = rng.choice(env.transfer_goals, size=3)
    per_run = np.stack([env.default_reward_for(int(g)) for g in goals])
    learn = SarsaConfig(runs=3, episodes=6, max_steps=300)
    follow = SarsaConfig(runs=3, episodes=6, alpha=0.0, temperature=1.0, max_steps=300)
    pi = rng.dirichlet(np.ones(env.n_actions), size=env.n_states)
    specs = [
        (table, learn, None, None),
        (None, learn, None, None),
        (per_run, learn, goals, None),
        (None, follow, None, np.log(pi)),
    ]
    conditions = [
        Condition(t, c, np.random.default_rng(10 + i), g, q0) for i, (t, c, g, q0) in enumerate(specs)
    ]
    together = sarsa_conditions(env, conditions)
    for i, (t, c, g, q0) in enumerate(specs):
        alone = sarsa_learning_curves(env, t, c, np.random.default_rng(10 + i), goals=g, q0=q0)
        np.testing.assert_array_equal(together[i][0], alone[0])
        np.testing.assert_array_equal(together[i][1], alone[1])
    assert len({float(r.mean()) for r, _ in together}) == 4  # the conditions differ


def test_condition_streams_draw_each_conditions_own_numbers_and_refuse_a_wrong_size():
    """at(runs) draws, in condition order, as many numbers from each condition's generator as
    runs holds runs of it: the same numbers as each generator alone; a draw of another size is
    refused (a ValueError, which `python -O` keeps)."""
    import pytest

    from stages.learners.sarsa import ConditionStreams

    streams = ConditionStreams(
        [np.random.default_rng(1), np.random.default_rng(2)], np.array([0, 0, 1, 1, 1])
    )
    drawn = streams.at(np.array([0, 1, 3])).random(3)
    alone = [np.random.default_rng(1).random(2), np.random.default_rng(2).random(1)]
    assert np.array_equal(drawn, np.concatenate(alone))
    with pytest.raises(ValueError, match="draw of 4 numbers for 3 runs"):
        streams.at(np.array([0, 1, 3])).random(4)
    with pytest.raises(ValueError, match="draw of 2 numbers for 1 runs"):
        streams.at(np.array([2])).choice(np.arange(4), 2)


def _lava_chain(n: int = 5, slip: float = 0.2):
    """A corridor of n cells as a toy-text table: action 1 moves right, 0 left, each failing with
    probability `slip` (the agent stays); left of cell 0 is lava, right of cell n-1 the goal
    (both absorbing: the lava is state n, the goal n + 1, reward 1 for the goal)."""
    from stages.domains.envs import ToyTextTable

    S = n + 2
    nxt, prob = np.zeros((S, 2, 2), np.int64), np.zeros((S, 2, 2))
    rew, term = np.zeros((S, 2, 2)), np.zeros((S, 2, 2), bool)
    for s in range(S):
        for a in (0, 1):
            if s >= n:
                nxt[s, a], prob[s, a], term[s, a] = s, (1.0, 0.0), True
                continue
            to = (n if s == 0 else s - 1) if a == 0 else (n + 1 if s == n - 1 else s + 1)
            nxt[s, a], prob[s, a] = (to, s), (1.0 - slip, slip)
            term[s, a, 0], rew[s, a, 0] = to >= n, float(to == n + 1)
    start = np.array([1])
    return ToyTextTable(nxt, prob, rew, term, start, np.ones(1), None)


def naive_table_sarsa(table, reward, config, rng):
    """One run of SARSA on a ToyTextTable, plain Python, the generator calls of the vectorised
    code, each step's reward `reward.transition_reward` of the `TabularReward` (R(s, a), plus
    gamma times the terminal value where the step terminates)."""
    q = np.zeros((table.n_states, table.n_actions))
    cum = lambda p: np.minimum((np.cumsum(p) < rng.random(1)[0]).sum(), len(p) - 1)  # noqa: E731
    start = lambda: int(table.start_states[0]) + 0 * rng.random(1)[0]  # noqa: E731  (one draw, one start)
    returns = []
    s = int(start())
    a = int(cum(softmax(q[s] / config.temperature)))
    ep_ret, ep_len = 0.0, 0
    while len(returns) < config.episodes:
        u = rng.random(1)[0]
        k = min(int(np.count_nonzero(table.cumulative[s, a] <= u)), table.next_state.shape[2] - 1)
        s2, r_env, done = (
            int(table.next_state[s, a, k]),
            table.reward[s, a, k],
            bool(table.terminated[s, a, k]),
        )
        r = reward.transition_reward(
            np.array([s]), np.array([a]), np.array([s2]), np.array([done]), gamma=config.gamma
        )[0]
        a2 = int(cum(softmax(q[s2] / config.temperature)))
        q[s, a] += config.alpha * (r + config.gamma * (0.0 if done else q[s2, a2]) - q[s, a])
        ep_ret, ep_len = ep_ret + r_env, ep_len + 1
        s, a = s2, a2
        if done or ep_len >= config.max_steps:
            returns.append(ep_ret)
            ep_ret, ep_len = 0.0, 0
            s = int(start())
            a = int(cum(softmax(q[s] / config.temperature)))
    return np.array(returns), q


def test_sarsa_pays_the_terminal_value_of_the_state_a_step_ends_in():
    """`Condition.terminal`: at a step that terminates in s', SARSA's reward is R(s, a) plus
    gamma times the terminal value of s' — `TabularReward.transition_reward`, step by step in a
    naive loop drawing the same numbers; without it the lava beside the start is the cheaper
    ending of a table that costs every step the same, and the learner ends there far more often."""
    from stages.learners.sarsa import Condition, sarsa_conditions
    from stages.method.extend import TabularReward

    table = _lava_chain()
    config = SarsaConfig(runs=1, episodes=40, max_steps=50, temperature=0.05)
    ends = np.zeros(table.n_states, bool)
    ends[-1] = True  # the goal was demonstrated, the lava never
    reward = TabularReward(np.full((table.n_states, 2), -0.03), ends=ends)
    terminal = reward.terminal_values(config.gamma)
    [(ret, _, finished)] = sarsa_conditions(
        table,
        [Condition(reward.table, config, np.random.default_rng(4), terminal=terminal)],
        terminations=True,
    )
    naive, _ = naive_table_sarsa(table, reward, config, np.random.default_rng(4))
    np.testing.assert_allclose(ret[0], naive, rtol=0, atol=1e-12)
    [(ret0, _, _)] = sarsa_conditions(
        table, [Condition(reward.table, config, np.random.default_rng(4))], terminations=True
    )
    plain, _ = naive_table_sarsa(table, TabularReward(reward.table), config, np.random.default_rng(4))
    np.testing.assert_allclose(ret0[0], plain, rtol=0, atol=1e-12)
    assert finished.all()
    assert ret[0, -20:].mean() >= 0.9 and ret0[0, -20:].mean() <= 0.2  # the goal, against the lava
