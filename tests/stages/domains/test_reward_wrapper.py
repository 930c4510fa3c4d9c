"""The recovered reward outside ocrirl: the gymnasium wrappers give what `evaluate --env`'s FQI
trains on (the terminal value at a terminating step included), the vector form the single one's
rewards step for step, in every autoreset mode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import stages.domains.envs as envs
import stages.learners.fqi as fqi
from stages.domains.envs import RecoveredReward, RecoveredRewardVector
from stages.domains.imported.continuous_env import env_fqi_evaluation
from stages.learners.rollouts import Demonstrations
from stages.method.extend import RewardModel, TabularReward

GAMMA = 0.9
BOUNDS = np.array([[-2.4, 2.4], [-3.0, 3.0], [-0.21, 0.21], [-3.0, 3.0]])  # CartPole's box, velocities cut


def cart_pole_model(rng: np.random.Generator, n: int = 400, ends: np.ndarray | None = None) -> RewardModel:
    """A kernel model on CartPole's 4-d states as imported continuous data's extend builds one
    (action index over a tiny sigma_A, support radius and share tests). Its demonstrations ended
    in the absorbing states `ends`, where arriving is worth 0 (within 0.3 scaled units); by
    default none: every absorbing arrival is worth fill / (1 - gamma) < 0."""
    states = rng.uniform(BOUNDS[:, 0] / 4, BOUNDS[:, 1] / 4, size=(n, 4))
    actions = (states[:, 2] > 0).astype(float)
    return RewardModel(
        states,
        actions,
        rng.uniform(-0.5, -0.01, size=n),
        state_scale=(BOUNDS[:, 1] - BOUNDS[:, 0]) / 2,
        action_scale=1.0,
        sigma_s=0.05,
        sigma_a=1e-3,
        k=10,
        support_radius=0.2,
        support_share=0.5,
        support_k=10,
        terminal_states=np.zeros((0, 4)) if ends is None else ends,
        terminal_radius=0.3,
        admissible_actions=np.array([0.0, 1.0]),
        state_bounds=BOUNDS,
    )


def wrapped_episode(model: RewardModel, seed: int) -> dict[str, np.ndarray]:
    """One CartPole episode under random actions (it terminates: the pole falls) through
    `RecoveredReward`: its states, actions, next states, terminations and the wrapper's rewards."""
    env = RecoveredReward(gym.make("CartPole-v1"), model, gamma=GAMMA)
    rng = np.random.default_rng(seed)
    s, _ = env.reset(seed=seed)
    out = {k: [] for k in ("s", "a", "s2", "terminated", "r")}
    terminated = truncated = False
    while not (terminated or truncated):
        a = int(rng.integers(2))
        s2, r, terminated, truncated, info = env.step(a)
        for k, v in zip(out, (s, a, s2, terminated, r), strict=True):
            out[k].append(v)
        s = s2
    assert terminated, "a random CartPole episode ends with the pole down"
    return {k: np.asarray(v) for k, v in out.items()}


def test_the_wrapper_gives_what_fqi_trains_on_along_a_terminating_episode(monkeypatch):
    model = cart_pole_model(np.random.default_rng(0))
    ep = wrapped_episode(model, seed=3)
    T = len(ep["a"])
    # by hand: R(s, a) at every step, gamma fill / (1 - gamma) more at the last (the fall)
    by_hand = model(ep["s"], ep["a"].astype(float))
    by_hand[-1] += GAMMA * model.fill / (1.0 - GAMMA)
    np.testing.assert_allclose(ep["r"], by_hand, rtol=1e-12, atol=1e-12)
    assert ep["r"][-1] < model(ep["s"][-1:], ep["a"][-1:].astype(float))[0] - 1.0  # the end is valued

    # what env_fqi_evaluation feeds FQI for these transitions, as demonstrations ending absorbed
    demos = Demonstrations(
        offsets=np.array([0, T]),
        option=np.zeros(T, np.int64),
        state=ep["s"],
        action=ep["a"],
        termination=np.r_[True, np.zeros(T - 1, bool)],
        reward=np.ones(T),
        final_state=ep["s2"][-1:],
        absorbed=np.array([True]),
    )
    fed = {}

    def capture(states, actions, rewards, next_states, absorbing, **kwargs):
        fed.setdefault(len(fed), (states, actions, rewards, next_states, absorbing))

    def no_samples(make_env, samples, rng):
        return np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 4)), np.zeros(0, bool)

    monkeypatch.setattr(fqi, "fitted_q_iteration", capture)
    monkeypatch.setattr(envs, "random_transitions", no_samples)
    env_fqi_evaluation(
        "CartPole-v1",
        demos,
        {"ocr-irl": model},
        gamma=GAMMA,
        runs=1,
        iterations=1,
        samples=1,
        rollouts=1,
        max_steps=10,
        n_jobs=1,
        seed=0,
        progress=lambda *a: None,
    )
    states, actions, rewards, next_states, absorbing = fed[1]  # fed[0]: the environment's reward
    np.testing.assert_array_equal(states, ep["s"])
    np.testing.assert_array_equal(next_states, ep["s2"])
    np.testing.assert_array_equal(absorbing, ep["terminated"])
    np.testing.assert_allclose(ep["r"], rewards, rtol=1e-12, atol=1e-12)


def test_a_kernel_model_without_a_discount_is_refused_and_a_table_needs_none():
    model = cart_pole_model(np.random.default_rng(1))
    with pytest.raises(ValueError, match="pass gamma="):
        RecoveredReward(gym.make("CartPole-v1"), model)
    model.gamma = GAMMA  # what schemas.load_reward_model records
    assert RecoveredReward(gym.make("CartPole-v1"), model).gamma == GAMMA
    env = RecoveredReward(gym.make("FrozenLake-v1"), TabularReward(np.arange(64.0).reshape(16, 4)))
    s, _ = env.reset(seed=0)
    s2, r, terminated, *_ = env.step(2)
    assert env.gamma is None and r == 4 * s + 2  # the table's entry, no terminal value


def single_rewards_as_the_vector_steps(
    model, seeds: list[int], actions: np.ndarray, autoreset: str
) -> tuple[np.ndarray, np.ndarray]:
    """(steps, n) rewards and observations of n single `RecoveredReward`s, each reset with its
    seed, stepped with actions (steps, n) and restarted the way the vector environment's
    autoreset mode does it (NEXT_STEP: the step after an end only resets, reward 0; SAME_STEP: the
    end's step also resets and shows the new first observation; DISABLED: the caller resets the
    ended ones after the step, which shows the end's own observation)."""
    singles = [RecoveredReward(gym.make("CartPole-v1"), model, gamma=GAMMA) for _ in seeds]
    obs = [env.reset(seed=s)[0] for env, s in zip(singles, seeds, strict=True)]
    ended = [False] * len(seeds)
    rewards, observations = np.zeros(actions.shape), np.zeros((*actions.shape, 4))
    for t, row in enumerate(actions):
        for i, env in enumerate(singles):
            if ended[i] and autoreset == "next":
                obs[i], _ = env.reset()
                ended[i] = False
                continue
            obs[i], rewards[t, i], terminated, truncated, _ = env.step(int(row[i]))
            observations[t, i] = obs[i]
            ended[i] = terminated or truncated
            if ended[i] and autoreset in ("same", "disabled"):
                obs[i], _ = env.reset()
                ended[i] = False
                if autoreset == "same":
                    observations[t, i] = obs[i]
        if autoreset == "next":
            observations[t] = obs
    return rewards, observations


@pytest.mark.parametrize("autoreset", ["next", "same", "disabled"])
def test_the_vector_wrapper_gives_the_single_wrappers_rewards(autoreset):
    # an arrival near the upright start would be worth 0, a fall is not: the end's own state counts
    model = cart_pole_model(np.random.default_rng(2), ends=np.zeros((1, 4)))
    seeds, steps = [11, 12, 13, 14, 15], 120  # several episodes end (random actions: ~20 steps each)
    actions = np.random.default_rng(4).integers(2, size=(steps, len(seeds)))
    modes = gym.vector.AutoresetMode
    mode = {"next": modes.NEXT_STEP, "same": modes.SAME_STEP, "disabled": modes.DISABLED}[autoreset]
    vector = RecoveredRewardVector(
        gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * len(seeds), autoreset_mode=mode),
        model,
        gamma=GAMMA,
    )
    vector.reset(seed=seeds)
    got, seen, ends = np.zeros(actions.shape), np.zeros((*actions.shape, 4)), 0
    for t, row in enumerate(actions):
        seen[t], got[t], terminated, truncated, infos = vector.step(row)
        ends += int(terminated.sum())
        assert infos["env_reward"].shape == (len(seeds),)
        if autoreset == "disabled" and (terminated | truncated).any():
            vector.reset(options={"reset_mask": terminated | truncated})
    want, observed = single_rewards_as_the_vector_steps(model, seeds, actions, autoreset)
    assert ends >= 10
    np.testing.assert_array_equal(seen, observed)  # the same transitions
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert (got < model.fill - 1.0).sum() == ends  # every end valued, as the single wrapper does


def test_the_vector_wrapper_scores_every_sub_environment_in_one_query():
    calls = []

    class Counting(TabularReward):
        def __call__(self, states, actions):
            calls.append(len(states))
            return super().__call__(states, actions)

    vector = RecoveredRewardVector(
        gym.vector.SyncVectorEnv([lambda: gym.make("FrozenLake-v1")] * 6), Counting(np.zeros((16, 4)))
    )
    vector.reset(seed=0)
    for _ in range(5):
        vector.step(np.zeros(6, np.int64))
    assert calls[0] == 6 and len(calls) == 5  # one call a step (fewer rows after an end)
