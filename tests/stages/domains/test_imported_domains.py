"""The imported domains' kernels against independent computations: the fitted continuous expert
(empirical frequencies), the FQI samples of the demonstrations (a loop), the ranking over several
actions (a loop), and the gymnasium learners' reproducibility."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from numpy.testing import assert_allclose

from stages.domains.envs import RecoveredReward, random_transitions, sarsa_on_env
from stages.domains.imported.continuous import fit_continuous_expert, scale_states
from stages.domains.imported.continuous_env import demonstrated_transitions
from stages.learners.rollouts import Demonstrations
from stages.learners.sarsa import SarsaConfig
from stages.method.extend import RewardModel, TabularReward
from stages.method.extend_stage import continuous_ranking


def demos_of(states, actions, offsets, option=None) -> Demonstrations:
    T, N = len(actions), len(offsets) - 1
    option = np.zeros(T, np.int64) if option is None else option
    first = np.zeros(T, bool)
    first[offsets[:-1]] = True
    return Demonstrations(
        offsets=np.asarray(offsets),
        option=option,
        state=states,
        action=actions,
        termination=first | np.concatenate([[True], option[1:] != option[:-1]]),
        reward=np.arange(T, dtype=float),
        final_state=states[np.asarray(offsets[1:]) - 1] + 10.0,
        absorbed=np.arange(N) % 2 == 0,
    )


def test_a_constant_feature_fits_the_empirical_action_frequencies():
    rng = np.random.default_rng(0)
    actions = rng.choice(3, size=500, p=[0.5, 0.3, 0.2])
    demos = demos_of(rng.normal(size=(500, 2)), actions, [0, 250, 500])
    fit = fit_continuous_expert(demos, np.ones((500, 1)), n_options=1, n_actions=3, l2=1e-8)
    logits = fit["expert/theta"][0, 0]
    probs = np.exp(logits - logits.max()) / np.exp(logits - logits.max()).sum()
    assert_allclose(probs, np.bincount(actions, minlength=3) / 500, atol=1e-4)
    assert_allclose(fit["expert/pi_omega"], 1.0)


def test_demonstrated_transitions_against_a_loop():
    rng = np.random.default_rng(1)
    states, offsets = rng.normal(size=(9, 2)), [0, 4, 9]
    demos = demos_of(states, rng.integers(0, 3, size=9), offsets)
    s, a, r, s2, done = demonstrated_transitions(demos)
    assert s.shape == s2.shape == (9, 2) and a.shape == r.shape == done.shape == (9,)
    for t in range(9):
        episode = 0 if t < 4 else 1
        last = t == offsets[episode + 1] - 1
        expected = demos.final_state[episode] if last else states[t + 1]
        assert_allclose(s2[t], expected)
        assert done[t] == (last and bool(demos.absorbed[episode]))
        assert_allclose(s[t], states[t])
        assert a[t] == demos.action[t] and r[t] == demos.reward[t]


def test_ranking_over_three_actions_against_a_loop():
    rng = np.random.default_rng(2)
    states, actions = rng.uniform(-1, 1, size=(120, 2)), rng.integers(0, 3, size=120).astype(float)
    model = RewardModel(
        states,
        actions,
        rng.normal(size=120),
        state_scale=np.ones(2),
        action_scale=1.0,
        sigma_s=0.3,
        sigma_a=1e-3,
        k=4,
        support_radius=0.2,
        support_share=1 / 3,
        support_k=4,
    )
    strict = tie = 0
    for x, u in zip(states, actions, strict=True):
        mine = model(x[None], np.array([u]))[0]
        best_other = max(model(x[None], np.array([b]))[0] for b in (0.0, 1.0, 2.0) if b != u)
        strict += mine > best_other
        tie += mine == best_other
    r = continuous_ranking(model, states, actions, np.array([0.0, 1.0, 2.0]))
    assert r == {"strict": strict / 120, "tie": tie / 120}
    assert 0 < strict < 120


def test_scaled_states_span_the_box():
    bounds = np.array([[-1.2, 0.6], [-0.07, 0.07]])
    assert_allclose(scale_states(bounds.T, bounds), [[-1, -1], [1, 1]])


def test_gymnasium_learners_are_reproducible_and_the_wrapper_gives_the_table():
    a = random_transitions(lambda: gym.make("MountainCar-v0"), 50, np.random.default_rng(3))
    b = random_transitions(lambda: gym.make("MountainCar-v0"), 50, np.random.default_rng(3))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    table = np.random.default_rng(4).normal(size=(16, 4))
    config = SarsaConfig(runs=2, episodes=5, max_steps=50)

    def make():
        return RecoveredReward(gym.make("FrozenLake-v1"), TabularReward(table))

    r1 = sarsa_on_env(make, config, np.random.SeedSequence(5))
    r2 = sarsa_on_env(make, config, np.random.SeedSequence(5))
    np.testing.assert_array_equal(r1, r2)
    assert set(np.unique(r1)) <= {0.0, 1.0}  # scored by FrozenLake's own reward, not the table
    env = make()
    s, _ = env.reset(seed=0)
    s2, r, *_ = env.step(2)
    assert r == table[s, 2]
