"""The EPIC distance (Gleave et al. 2021) against a brute-force enumeration of every (s, a, s') by
explicit loops, and its invariances: potential shaping, positive scaling, negation, symmetry and
the triangle inequality."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from stages.common.epic import (
    canonicalise,
    empirical_coverage,
    epic_distance,
    pearson_distance,
    reward_table_of,
    transition_coverage,
    uniform_coverage,
)

S, A, GAMMA = 4, 3, 0.9


def brute_canonical(reward3: np.ndarray, gamma: float, d_s: np.ndarray, d_a: np.ndarray) -> np.ndarray:
    """C(R)(s, a, s') by the definition's expectations written as sums over every (S, A, S')."""
    n_s, n_a = len(d_s), len(d_a)
    out = np.zeros((n_s, n_a, n_s))
    for s, a, s2 in itertools.product(range(n_s), range(n_a), range(n_s)):
        expectation = 0.0
        for big_s, big_a, big_s2 in itertools.product(range(n_s), range(n_a), range(n_s)):
            p = d_s[big_s] * d_a[big_a] * d_s[big_s2]
            expectation += p * (
                gamma * reward3[s2, big_a, big_s2]
                - reward3[s, big_a, big_s2]
                - gamma * reward3[big_s, big_a, big_s2]
            )
        out[s, a, s2] = reward3[s, a, s2] + expectation
    return out


def brute_pearson_distance(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> float:
    """sqrt(1 - rho) / sqrt(2) with rho = cov / (sd sd), every moment a loop over the entries."""
    xs, ys, ws = x.ravel().tolist(), y.ravel().tolist(), w.ravel().tolist()
    mx = sum(wi * xi for wi, xi in zip(ws, xs, strict=True))
    my = sum(wi * yi for wi, yi in zip(ws, ys, strict=True))
    cov = sum(wi * (xi - mx) * (yi - my) for wi, xi, yi in zip(ws, xs, ys, strict=True))
    vx = sum(wi * (xi - mx) ** 2 for wi, xi in zip(ws, xs, strict=True))
    vy = sum(wi * (yi - my) ** 2 for wi, yi in zip(ws, ys, strict=True))
    rho = cov / np.sqrt(vx * vy)
    return float(np.sqrt(max(1.0 - rho, 0.0)) / np.sqrt(2.0))


def as_sas(reward: np.ndarray) -> np.ndarray:
    return reward if reward.ndim == 3 else np.repeat(reward[:, :, None], reward.shape[0], axis=2)


def random_dist(rng: np.random.Generator, shape) -> np.ndarray:
    p = rng.uniform(0.1, 1.0, size=shape)
    return p / p.sum()


def random_transitions(rng: np.random.Generator) -> np.ndarray:
    """(S, A, S) with some impossible next states."""
    P = rng.uniform(size=(S, A, S)) * (rng.uniform(size=(S, A, S)) < 0.6)
    P[..., 0] += 0.05  # every row reaches state 0
    return P / P.sum(axis=2, keepdims=True)


def coverages(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """None (uniform), a dense random one, a sparse random one, and occupancy x dynamics."""
    sparse = rng.uniform(size=(S, A, S)) * (rng.uniform(size=(S, A, S)) < 0.3)
    sparse[0, 0, 1] += 0.5
    sparse[2, 1, 3] += 0.5
    return {
        "uniform": None,
        "random": random_dist(rng, (S, A, S)),
        "sparse": sparse / sparse.sum(),
        "transitions": transition_coverage(random_dist(rng, (S, A)), random_transitions(rng)),
    }


def shaped(reward: np.ndarray, potential: np.ndarray, gamma: float) -> np.ndarray:
    """R(s, a, s') + gamma Phi(s') - Phi(s), (S, A, S)."""
    return as_sas(reward) + gamma * potential[None, None, :] - potential[:, None, None]


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("dists", ["uniform", "random"])
def test_canonicalise_equals_the_definition_enumerated(ndim, dists):
    rng = np.random.default_rng(ndim * 10 + len(dists))
    reward = rng.normal(size=(S, A) if ndim == 2 else (S, A, S))
    if dists == "uniform":
        d_s, d_a = np.full(S, 1 / S), np.full(A, 1 / A)
        got = canonicalise(reward, GAMMA)
    else:
        d_s, d_a = random_dist(rng, S), random_dist(rng, A)
        got = canonicalise(reward, GAMMA, d_s, d_a)
    assert got.shape == (S, A, S)
    np.testing.assert_allclose(got, brute_canonical(as_sas(reward), GAMMA, d_s, d_a), rtol=0, atol=1e-13)


def test_canonical_reward_of_pure_shaping_is_zero():
    rng = np.random.default_rng(1)
    phi = rng.normal(size=S) * 10
    d_s, d_a = random_dist(rng, S), random_dist(rng, A)
    shaping = shaped(np.full((S, A), 3.5), phi, GAMMA)  # a constant plus shaping
    np.testing.assert_allclose(canonicalise(shaping, GAMMA, d_s, d_a), 0.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["uniform", "random", "sparse", "transitions"])
def test_epic_equals_brute_force_on_every_transition(kind):
    rng = np.random.default_rng(7)
    cov = coverages(rng)[kind]
    d_s, d_a = random_dist(rng, S), random_dist(rng, A)
    r_a, r_b = rng.normal(size=(S, A)), rng.normal(size=(S, A, S))
    w = uniform_coverage(S, A) if cov is None else cov
    expected = brute_pearson_distance(
        brute_canonical(as_sas(r_a), GAMMA, d_s, d_a), brute_canonical(r_b, GAMMA, d_s, d_a), w
    )
    got = epic_distance(r_a, r_b, gamma=GAMMA, coverage=cov, state_dist=d_s, action_dist=d_a)
    assert 0.0 < got < 1.0
    assert got == pytest.approx(expected, abs=1e-12)


def test_weighted_pearson_distance_equals_repeated_samples():
    """Integer weights: the weighted distance is np.corrcoef's on the samples repeated that often."""
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=30), rng.normal(size=30)
    y[:10] += 2 * x[:10]
    counts = rng.integers(0, 5, size=30)
    counts[:2] = 3
    rho = np.corrcoef(np.repeat(x, counts), np.repeat(y, counts))[0, 1]
    got = pearson_distance(x, y, counts / counts.sum())
    assert got == pytest.approx(np.sqrt(1 - rho) / np.sqrt(2), abs=1e-13)
    assert pearson_distance(x, y) == pytest.approx(
        np.sqrt(1 - np.corrcoef(x, y)[0, 1]) / np.sqrt(2), abs=1e-13
    )


@pytest.mark.parametrize("ndim", [2, 3])
def test_potential_shaping_is_distance_zero_under_any_coverage(ndim):
    rng = np.random.default_rng(3 + ndim)
    reward = rng.normal(size=(S, A) if ndim == 2 else (S, A, S))
    dist_choices = {"uniform": (None, None), "random": (random_dist(rng, S), random_dist(rng, A))}
    for (_, cov), (d_s, d_a) in itertools.product(coverages(rng).items(), dist_choices.values()):
        for scale in (1.0, 100.0):
            phi = scale * rng.normal(size=S)
            d = epic_distance(
                reward, shaped(reward, phi, GAMMA), gamma=GAMMA, coverage=cov, state_dist=d_s, action_dist=d_a
            )
            assert 0.0 <= d < 1e-10


def test_shaping_with_another_discount_or_a_non_potential_term_is_not_zero():
    """The zero above is not a property of every perturbation: a potential shaped with 0.5 instead
    of gamma, or an action-dependent term, moves the reward."""
    rng = np.random.default_rng(4)
    reward = rng.normal(size=(S, A))
    phi = rng.normal(size=S)
    assert epic_distance(reward, shaped(reward, phi, 0.5), gamma=GAMMA) > 1e-3
    assert epic_distance(reward, reward + 0.5 * rng.normal(size=(S, A)), gamma=GAMMA) > 1e-3


def test_positive_affine_is_zero_and_negation_is_one():
    rng = np.random.default_rng(5)
    reward = rng.normal(size=(S, A, S))
    for cov in coverages(rng).values():
        for scale, shift in ((3.0, 0.0), (0.01, -7.0), (250.0, 4.0)):
            assert epic_distance(reward, scale * reward + shift, gamma=GAMMA, coverage=cov) < 1e-10
        assert epic_distance(reward, -reward, gamma=GAMMA, coverage=cov) == pytest.approx(1.0, abs=1e-12)
        assert epic_distance(reward, reward, gamma=GAMMA, coverage=cov) == 0.0


def test_symmetry_and_triangle_inequality():
    """Random triples, and triples with the middle reward a mixture of the outer two (where 1 - rho,
    the squared distance, breaks the triangle inequality)."""
    rng = np.random.default_rng(6)
    covs = list(coverages(rng).values())
    for i in range(60):
        cov = covs[i % len(covs)]
        r1, r3 = rng.normal(size=(S, A, S)), rng.normal(size=(S, A))
        mix = rng.uniform(0.2, 0.8)
        r2 = rng.normal(size=(S, A, S)) if i % 2 else mix * r1 + (1 - mix) * as_sas(r3)
        d = {
            (a, b): epic_distance(x, y, gamma=GAMMA, coverage=cov)
            for (a, x), (b, y) in itertools.permutations(enumerate((r1, r2, r3)), 2)
        }
        for a, b in d:
            assert d[a, b] == d[b, a]
        for a, b, c in itertools.permutations(range(3)):
            assert d[a, c] <= d[a, b] + d[b, c] + 1e-12


def test_squared_distance_breaks_the_triangle_inequality_the_test_checks():
    """The midpoint triples above discriminate: 1 - rho (no square root) fails them."""
    rng = np.random.default_rng(8)
    r1, r3 = rng.normal(size=(S, A, S)), rng.normal(size=(S, A, S))
    r2 = 0.5 * (r1 + r3)
    sq = {k: 2 * epic_distance(*v, gamma=GAMMA) ** 2 for k, v in {"12": (r1, r2), "23": (r2, r3)}.items()}
    assert 2 * epic_distance(r1, r3, gamma=GAMMA) ** 2 > sq["12"] + sq["23"]


def test_constant_rewards_give_nan_not_a_crash():
    rng = np.random.default_rng(9)
    reward = rng.normal(size=(S, A))
    phi = 50 * rng.normal(size=S)
    for constant in (np.zeros((S, A)), np.full((S, A), -1.0), shaped(np.full((S, A), 2.0), phi, GAMMA)):
        for cov in coverages(rng).values():
            assert np.isnan(epic_distance(reward, constant, gamma=GAMMA, coverage=cov))
            assert np.isnan(epic_distance(constant, constant, gamma=GAMMA, coverage=cov))
    one = np.zeros((S, A, S))
    one[1, 2, 3] = 1.0
    assert np.isnan(epic_distance(reward, rng.normal(size=(S, A)), gamma=GAMMA, coverage=one))
    assert np.isnan(pearson_distance(np.full(5, 0.1), np.arange(5.0), np.array([0.1, 0.2, 0.3, 0.15, 0.25])))


def test_invalid_inputs_are_refused():
    reward = np.zeros((S, A))
    with pytest.raises(ValueError, match="sums to"):
        epic_distance(reward, reward, gamma=GAMMA, coverage=np.ones((S, A, S)))
    with pytest.raises(ValueError, match="shape"):
        epic_distance(reward, reward, gamma=GAMMA, coverage=np.ones((S, A)) / (S * A))
    with pytest.raises(ValueError, match="states, actions"):
        epic_distance(reward, np.zeros((S, A + 1)), gamma=GAMMA)
    with pytest.raises(ValueError, match="gamma"):
        canonicalise(reward, 1.5)
    with pytest.raises(ValueError, match="non-finite"):
        canonicalise(np.full((S, A), np.nan), GAMMA)
    with pytest.raises(ValueError, match="rows"):
        transition_coverage(np.ones((S, A)) / (S * A), np.ones((S, A, S)))


def test_empirical_coverage_counts_transitions():
    s, a, s2 = np.array([0, 0, 3, 0]), np.array([1, 1, 2, 0]), np.array([2, 2, 3, 1])
    cov = empirical_coverage(s, a, s2, S, A)
    expected = np.zeros((S, A, S))
    expected[0, 1, 2], expected[3, 2, 3], expected[0, 0, 1] = 0.5, 0.25, 0.25
    np.testing.assert_array_equal(cov, expected)
    with pytest.raises(ValueError, match="range"):
        empirical_coverage(s, a, s2 + 1, S, A)


def test_reward_table_of_a_toy_text_model():
    """Two outcomes reaching the same next state are merged, their rewards averaged by probability;
    unreachable next states hold the expected reward of (s, a)."""
    model = {
        0: {
            0: [(0.5, 1, 2.0, False), (0.25, 1, 4.0, False), (0.25, 0, -1.0, False)],
            1: [(1.0, 1, 1.0, True)],
        },
        1: {0: [(1.0, 1, 0.0, True)], 1: [(1.0, 0, 3.0, False)]},
    }
    P, R = reward_table_of(model, 2, 2)
    np.testing.assert_allclose(P, [[[0.25, 0.75], [0.0, 1.0]], [[0.0, 1.0], [1.0, 0.0]]])
    expected_00 = 0.5 * 2 + 0.25 * 4 - 0.25
    np.testing.assert_allclose(R, [[[-1.0, 8 / 3], [1.0, 1.0]], [[0.0, 0.0], [3.0, 3.0]]])
    assert np.sum(P[0, 0] * R[0, 0]) == pytest.approx(expected_00)


def test_reward_table_of_frozen_lake_matches_its_steps():
    gym = pytest.importorskip("gymnasium")
    env = gym.make("FrozenLake-v1", is_slippery=False)
    n_s, n_a = int(env.observation_space.n), int(env.action_space.n)
    P, R = reward_table_of(env.unwrapped.P, n_s, n_a)
    env.reset(seed=0)
    for s, a in itertools.product(range(n_s), range(n_a)):
        env.unwrapped.s = s
        s2, r, *_ = env.step(a)
        assert P[s, a, s2] == 1.0
        assert R[s, a, s2] == r
    expected_reward = np.zeros((n_s, n_a))
    expected_reward[14, 2] = 1.0  # the one move into the goal (15): right from 14; 11 above it is a hole
    np.testing.assert_array_equal((R * P).sum(axis=2), expected_reward)
    assert epic_distance(R, -R, gamma=0.99, coverage=transition_coverage(np.full((n_s, n_a), 1 / 64), P)) == (
        pytest.approx(1.0, abs=1e-12)
    )
