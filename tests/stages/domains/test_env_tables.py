"""SARSA on a toy-text environment's transition table (`stages.domains.envs.toy_text_table`): the table is
a reading of P, one run on it equals the environment stepped by gymnasium's own code with the same
uniforms, and the table path and the stepped path agree in distribution."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.special import softmax

from stages.domains.envs import RecoveredReward, sarsa_rewards_on_env, toy_text_table
from stages.domains.imported.tabular_env import env_evaluation
from stages.learners.sarsa import SarsaConfig
from stages.method.extend import TabularReward


def brute_force(env_id: str) -> tuple[np.ndarray, np.ndarray, dict, np.ndarray]:
    """P (S, A, S), expected reward (S, A), the outcomes {(s, a): sorted [(p, s', r, t)]} of
    positive probability and the start distribution (S,), read entry by entry from the env."""
    base = gym.make(env_id).unwrapped
    S, A = base.observation_space.n, base.action_space.n
    P, R, outcomes = np.zeros((S, A, S)), np.zeros((S, A)), {}
    for s in range(S):
        for a in range(A):
            outcomes[s, a] = []
            for p, s2, r, t in base.P[s][a]:
                P[s, a, s2] += p
                R[s, a] += p * r
                if p > 0:
                    outcomes[s, a].append((p, int(s2), float(r), bool(t)))
            outcomes[s, a].sort()
    return P, R, outcomes, np.asarray(base.initial_state_distrib, float)


@pytest.mark.parametrize(
    ("env_id", "cap"), [("FrozenLake-v1", 100), ("Taxi-v4", 200), ("CliffWalking-v1", None)]
)
def test_the_table_is_a_reading_of_P(env_id, cap):
    table = toy_text_table(gym.make(env_id))
    P, R, outcomes, isd = brute_force(env_id)
    assert_allclose(table.transitions(), P, rtol=0, atol=1e-15)
    assert_allclose(table.expected_reward(), R, rtol=0, atol=1e-12)
    S, A, K = table.next_state.shape
    for s in range(S):
        for a in range(A):
            n = int((table.probability[s, a] > 0).sum())
            mine = sorted(
                (float(table.probability[s, a, k]), int(table.next_state[s, a, k]))
                + (float(table.reward[s, a, k]), bool(table.terminated[s, a, k]))
                for k in range(n)
            )
            assert mine == outcomes[s, a]
            assert np.isinf(table.cumulative[s, a, n:]).all()
    assert K == max(len(o) for o in outcomes.values())
    start = np.zeros(S)
    start[table.start_states] = table.start_probability
    assert_array_equal(start, isd)
    assert table.max_episode_steps == cap


def test_slippery_frozen_lake_keeps_rewards_by_outcome():
    table = toy_text_table(gym.make("FrozenLake-v1"))
    assert table.next_state.shape == (16, 4, 3)
    # from 14 (left of the goal 15), "right" reaches the goal with 1/3 and reward 1 only there
    rewards = {int(s2): float(r) for s2, r in zip(table.next_state[14, 2], table.reward[14, 2], strict=True)}
    assert rewards[15] == 1.0 and all(r == 0.0 for s2, r in rewards.items() if s2 != 15)
    assert table.terminated[14, 2][table.next_state[14, 2] == 15].all()
    assert_allclose(table.expected_reward()[14, 2], 1 / 3)


def test_draws_land_where_gymnasiums_categorical_sample_lands():
    from gymnasium.envs.toy_text.utils import categorical_sample

    env = gym.make("FrozenLake-v1")
    table, base = toy_text_table(env), env.unwrapped
    rng = np.random.default_rng(0)
    s, a = rng.integers(16, size=5000), rng.integers(4, size=5000)
    u = np.concatenate([rng.random(4990), [0.0, 1 / 3, 0.33333333333333337, 2 / 3, 0.6666666666666667] * 2])

    class Fixed:  # hands out the uniforms u, as a generator would
        def __init__(self, values):
            self.values, self.i = values, 0

        def random(self, size=None):
            n = 1 if size is None else int(np.prod(size))
            out = self.values[self.i : self.i + n]
            self.i += n
            return out[0] if size is None else out.reshape(size)

    s2, r, t = table.step(s, a, Fixed(u))
    for i in range(len(s)):
        row = base.P[int(s[i])][int(a[i])]
        expected = row[categorical_sample([x[0] for x in row], Fixed(u[i : i + 1]))]
        assert (s2[i], r[i], t[i]) == (expected[1], expected[2], expected[3])
    isd = base.initial_state_distrib
    starts = table.sample_start(len(u), Fixed(u))
    assert all(starts[i] == categorical_sample(isd, Fixed(u[i : i + 1])) for i in range(len(u)))
    with pytest.raises(ValueError, match="no goal"):
        table.step(s, a, Fixed(u), goals=s)


def stepped_with_the_same_draws(
    env_id: str, reward: np.ndarray | None, config: SarsaConfig, seed: np.random.SeedSequence
) -> np.ndarray:
    """(episodes,) one SARSA run as `sarsa_on_env` steps it, but with the environment sampling
    its resets and transitions from the agent's own generator (no reseeding): a naive loop, the
    environment's own code for the dynamics, scipy's softmax and Generator.choice for actions."""
    rng = np.random.default_rng(seed)
    env = gym.make(env_id) if reward is None else RecoveredReward(gym.make(env_id), TabularReward(reward))
    env.unwrapped.np_random = rng
    S, A = env.observation_space.n, env.action_space.n
    q = np.zeros((S, A))
    returns = np.zeros(config.episodes)
    for e in range(config.episodes):
        s, _ = env.reset()
        a = int(rng.choice(A, p=softmax(q[s] / config.temperature)))
        for _ in range(config.max_steps):
            s2, r_learn, terminated, truncated, info = env.step(a)
            returns[e] += float(info.get("env_reward", r_learn))
            a2 = int(rng.choice(A, p=softmax(q[s2] / config.temperature)))
            target = r_learn + (0.0 if terminated else config.gamma * q[s2, a2])
            q[s, a] += config.alpha * (target - q[s, a])
            s, a = s2, a2
            if terminated or truncated:
                break
    return returns


@pytest.mark.parametrize(
    ("env_id", "episodes", "max_steps"),
    [
        ("FrozenLake-v1", 300, 1000),  # slippery; the TimeLimit (100) cuts
        ("Taxi-v4", 25, 60),  # max_steps cuts before the TimeLimit (200)
        ("CliffWalkingSlippery-v1", 20, 150),  # no TimeLimit; -100 off the cliff, not terminal
    ],
)
def test_one_run_on_the_table_is_the_environment_stepped_with_the_same_draws(env_id, episodes, max_steps):
    S, A = gym.make(env_id).observation_space.n, gym.make(env_id).action_space.n
    recovered = -1.0 + np.random.default_rng(1).random((S, A))
    config = SarsaConfig(runs=1, episodes=episodes, max_steps=max_steps)
    seeds = np.random.SeedSequence(7).spawn(2)
    table_path, taken = sarsa_rewards_on_env(env_id, [None, recovered], config, seeds)
    assert taken == "transition table"
    for reward, seed, got in zip([None, recovered], seeds, table_path, strict=True):
        expected = stepped_with_the_same_draws(env_id, reward, config, seed)
        assert_array_equal(got, expected[None])
    assert table_path[0].any()  # the runs reach rewards: the comparison is not of zeros


def test_the_table_path_and_the_stepped_path_agree_in_distribution():
    """Slippery cliff walking (-100 off the cliff), 16 runs x 3 episodes of at most 80 steps: for
    each reward, the mean return over runs and episodes (the environment's) on the two paths
    differ by less than 4 standard errors of the difference (the runs independent; fixed seeds,
    so the test is deterministic)."""
    env_id = "CliffWalkingSlippery-v1"
    config = SarsaConfig(runs=16, episodes=3, max_steps=80)
    rewards = [None, -np.random.default_rng(0).random((48, 4))]
    on_table, taken = sarsa_rewards_on_env(env_id, rewards, config, np.random.SeedSequence(11).spawn(2))
    stepped, taken_stepped = sarsa_rewards_on_env(
        env_id, rewards, config, np.random.SeedSequence(11).spawn(2), use_table=False
    )
    assert (taken, taken_stepped) == ("transition table", "stepped")
    for x, y in zip(on_table, stepped, strict=True):
        a, b = x.mean(axis=1), y.mean(axis=1)
        se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
        assert se > 0 and abs(a.mean() - b.mean()) < 4 * se
        assert not np.array_equal(x, y)  # the two paths draw differently


def test_environments_without_their_tables_dynamics_are_stepped():
    assert toy_text_table(gym.make("Taxi-v4", fickle_passenger=True)) is None  # fickle: not in P
    assert toy_text_table(gym.wrappers.TransformReward(gym.make("FrozenLake-v1"), lambda r: 2 * r)) is None
    from gymnasium.envs.toy_text import FrozenLakeEnv

    class Mine(FrozenLakeEnv):  # its own step could do anything
        def step(self, a):
            return super().step(a)

    assert toy_text_table(Mine()) is None
    env_id = "ocrirl-test/FickleTaxi-v0"
    if env_id not in gym.registry:
        gym.register(env_id, "gymnasium.envs.toy_text.taxi:TaxiEnv", max_episode_steps=200)
        gym.registry[env_id].kwargs = {"fickle_passenger": True}
    config = SarsaConfig(runs=2, episodes=3, max_steps=40)
    got, taken = sarsa_rewards_on_env(env_id, [None], config, np.random.SeedSequence(3).spawn(1))
    assert taken == "stepped" and got[0].shape == (2, 3) and np.isfinite(got[0]).all()


def test_on_a_deterministic_environment_the_stepped_path_is_the_table_path():
    """FrozenLake without slipping starts in one state and moves deterministically: the agent's
    draws are all the randomness, and the stepped path (one environment per run, `SteppedEnvs`)
    draws them as the table path does, so both give the same returns, run for run; the TimeLimit
    (100 steps) cuts on both."""
    env_id = "ocrirl-test/FrozenLakeIce-v1"
    if env_id not in gym.registry:
        gym.register(env_id, "gymnasium.envs.toy_text:FrozenLakeEnv", max_episode_steps=100)
        gym.registry[env_id].kwargs = {"map_name": "4x4", "is_slippery": False}
    rewards = [None, -np.random.default_rng(3).random((16, 4))]
    config = SarsaConfig(runs=4, episodes=40)
    table, taken = sarsa_rewards_on_env(env_id, rewards, config, np.random.SeedSequence(8).spawn(2))
    stepped, taken_stepped = sarsa_rewards_on_env(
        env_id, rewards, config, np.random.SeedSequence(8).spawn(2), use_table=False
    )
    assert (taken, taken_stepped) == ("transition table", "stepped")
    for x, y in zip(table, stepped, strict=True):
        assert_array_equal(x, y)
    assert table[0].any() and table[1].any()  # some runs reach the goal: not a comparison of zeros


def test_env_evaluation_on_a_toy_text_environment_runs_on_its_table():
    reward = np.random.default_rng(2).normal(size=(16, 4))
    config = SarsaConfig(runs=3, episodes=20)
    calls = []
    arrays, info = env_evaluation(
        "FrozenLake-v1", [("recovered", reward)], config, seed=4, progress=lambda *a: calls.append(a)
    )
    assert info["dynamics"] == "transition table"
    assert arrays["returns"].shape == (2, 3, 20) and calls and calls[-1][0] == 1.0
    seeds = np.random.SeedSequence(4).spawn(2)
    from stages.learners.sarsa import rescale_to_default

    again, _ = sarsa_rewards_on_env("FrozenLake-v1", [None, rescale_to_default(reward)[0]], config, seeds)
    assert_array_equal(arrays["returns"], np.stack(again))


def test_a_table_that_is_not_a_distribution_is_refused():
    from gymnasium.envs.toy_text import FrozenLakeEnv

    for bad in ((0.9, 1, 0.0, False), (1.0, 16, 0.0, False), (-0.5, 1, 0.0, False)):
        env = FrozenLakeEnv()
        env.P[3][1] = [bad] if bad[0] != -0.5 else [bad, (1.5, 2, 0.0, False)]
        with pytest.raises(ValueError, match="is not a transition table of 16 states"):
            toy_text_table(env)
