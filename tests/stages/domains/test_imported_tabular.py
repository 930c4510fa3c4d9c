"""The support-aware extension of imported tabular data (`extend_imported_tabular`,
`TabularDomain.extend`) on a hand-made artifact, against a naive computation of every step it
documents: the share test by exact counting, the fill and the merge by loops, the placement
against the absorbing value by a direct affine map, the fitted expert's rows at the undemonstrated
states, the log-likelihood control, the ranking and the info; and the completion on FrozenLake's
table against value iteration."""

from __future__ import annotations

from collections import Counter
from types import SimpleNamespace

import numpy as np
import pytest

from stages.domains.imported.tabular import TABULAR, extend_imported_tabular, placed_support

M = 0.01  # stages.method.support.STEP_MARGIN, as documented
T_PI, T_OMEGA = 0.5, 2.0  # the fitted expert's temperatures (different, so that a swap shows)

# (option, state, action) steps of four episodes on 7 states, 3 actions, 2 options; states 5 and 6
# are never demonstrated. (0, 1, 2) holds 1/4 of option 0's steps at state 1 and (1, 2, 0) 1/5 of
# option 1's at state 2: below 1/3, off the support; (1, 3, 2) holds exactly 1/3, on it; (1, 4, 0)
# and (0, 2, 1) are visited once (share 1); state 2 is demonstrated with both options.
EPISODES = [
    [(0, 0, 1), (0, 1, 0), (1, 2, 2), (1, 3, 1)],
    [(0, 0, 1), (0, 1, 0), (1, 2, 2), (1, 4, 0)],
    [(0, 0, 1), (0, 1, 2), (1, 2, 2), (1, 3, 1)],
    [(0, 1, 0), (0, 0, 1), (0, 2, 1), (1, 2, 0), (1, 2, 2), (1, 3, 2)],
]
S, A, K = 7, 3, 2  # the hand-made artifact's sizes (FrozenLake's 16 and 4 for the completion)


class Group(SimpleNamespace):
    def __getitem__(self, key):
        return self.arrays[key]


def tabular_art(
    absorbed, *, features: bool = True, seed: int = 0, n_states: int = S, n_actions: int = A
) -> dict:
    rng = np.random.default_rng(seed)
    S, A = n_states, n_actions
    steps = [step for episode in EPISODES for step in episode]
    option, state, action = (np.array(x) for x in zip(*steps, strict=True))
    lengths = [len(e) for e in EPISODES]
    demos = {
        "offsets": np.concatenate([[0], np.cumsum(lengths)]),
        "option": option,
        "state": state,
        "action": action,
        "termination": np.ones(len(steps), bool),
        "reward": np.zeros(len(steps)),
        "final_state": np.array([4, 4, 3, 3]),
        "absorbed": np.asarray(absorbed, bool),
        "expert/theta": rng.normal(size=(K, S, A)) * 2.0,
        "expert/vartheta": np.zeros((K, S)),
        "expert/q_omega": rng.normal(size=(S, K)),
    }
    if features:
        demos["state_features"] = rng.normal(size=(S, 2))
    points = sorted(set(steps))
    info = {
        "domain": {"name": "tabular", "gamma": 0.9, "n_states": S, "n_actions": A},
        "expert": {"temperature": T_PI, "temperature_omega": T_OMEGA},
    }
    phase1 = {
        "points/option": np.array([p[0] for p in points]),
        "points/state": np.array([p[1] for p in points]),
        "points/action": np.array([p[2] for p in points]),
        "pi_omega_table": rng.dirichlet(np.ones(K), size=S),
    }
    return {
        "demos": Group(arrays=demos, info=info),
        "phase1": Group(arrays=phase1, info={"policy": {"n_options": K}}),
        "select": Group(arrays={"reward": rng.normal(size=len(points))}, info={}),
    }


def onto(x: np.ndarray, lo: float, hi: float, constant: float | None = None) -> np.ndarray:
    """The affine map onto [lo, hi]; values equal up to rounding (1e-12) are constant: `constant`
    (default lo)."""
    if x.max() - x.min() <= 1e-12 * max(1.0, abs(x.min()), abs(x.max())):
        return np.full_like(x, lo if constant is None else constant)
    return lo + (hi - lo) * (x - x.min()) / (x.max() - x.min())


def placed(table: np.ndarray, on: np.ndarray, relation: str) -> np.ndarray:
    """The support onto its band, a constant support at the band's edge next to 0 (-m, or m for an
    avoider); the rest onto [-1, -3m]."""
    out = np.empty_like(table)
    band, edge = ((M, 2 * M), M) if relation == "avoids" else ((-2 * M, -M), -M)
    out[on] = onto(table[on], *band, constant=edge)
    out[~on] = onto(table[~on], -1.0, -3 * M)
    return out


def sizes(art) -> tuple[int, int]:
    d = art["demos"].info["domain"]
    return d["n_states"], d["n_actions"]


def expert_log_pi(art) -> np.ndarray:
    d, (S, A) = art["demos"], sizes(art)
    theta, q = d["expert/theta"], d["expert/q_omega"]
    p = np.zeros((S, A))
    for s in range(S):
        w_prob = np.exp(q[s] / T_OMEGA) / np.exp(q[s] / T_OMEGA).sum()
        for w in range(K):
            p[s] += w_prob[w] * np.exp(theta[w, s] / T_PI) / np.exp(theta[w, s] / T_PI).sum()
    return np.log(p)


def ranking(table: np.ndarray, demonstrated: np.ndarray) -> dict:
    (S, A), strict, tie = table.shape, 0, 0
    states = [s for s in range(S) if demonstrated[s].any()]
    for s in states:
        top = [a for a in range(A) if table[s, a] == table[s].max()]
        if any(demonstrated[s, a] for a in top):
            strict += len(top) == 1
            tie += len(top) > 1
    return {"strict": strict / len(states), "tie": tie / len(states)}


def expected_extension(art, *, share: float, fill: str) -> tuple[dict, dict]:
    """Every documented step, naively."""
    d, p1, (S, A) = art["demos"], art["phase1"], sizes(art)
    steps = list(zip(d["option"].tolist(), d["state"].tolist(), d["action"].tolist(), strict=True))
    count, at = Counter(steps), Counter((w, s) for w, s, _ in steps)
    support = np.zeros((K, S, A), bool)
    for (w, s, a), n in count.items():
        support[w, s, a] = n / at[(w, s)] >= share - 1e-12
    points = list(zip(p1["points/option"], p1["points/state"], p1["points/action"], strict=True))
    keep = [i for i, p in enumerate(points) if support[p]]
    reward = art["select"]["reward"]
    values = {
        "reward": reward[keep],
        "controls/support": np.zeros(len(keep)),
        "controls/negated": -reward[keep],
    }
    relation = "seeks" if np.mean(d["absorbed"]) >= 0.5 else "avoids"
    demonstrated_states = np.array([any(s == x for _, x, _ in steps) for s in range(S)])
    on_support = support.any(axis=0)
    log_pi = expert_log_pi(art)
    unseen = log_pi.copy()
    unseen[~demonstrated_states] = onto(log_pi[~demonstrated_states], -1.0, -3 * M)
    arrays = {"visited": support}  # every visited triple is a Phase-1 point: the kept ones
    for name, v in values.items():
        lo, hi = v.min(), v.max()
        table = np.full((K, S, A), (lo - (hi - lo) if hi > lo else lo - 1.0) if fill == "min" else 0.0)
        for i, value in zip(keep, v, strict=True):
            table[points[i]] = value
        merged = np.zeros((S, A))
        for s in range(S):
            for w in range(K):
                merged[s] += p1["pi_omega_table"][s, w] * table[w, s]
        if name == "reward":
            arrays["reward_option"] = table
        arrays[name] = np.where(demonstrated_states[:, None], placed(merged, on_support, relation), unseen)
    pi_hat = np.exp(log_pi)
    arrays["controls/log-likelihood"] = placed(log_pi, pi_hat >= 1 / A - 1e-12, relation)
    arrays["support"] = on_support & demonstrated_states[:, None]  # the pairs placed in the band
    arrays["ends"] = np.zeros(S, bool)  # where a seeker's absorbed episodes ended; none of an avoider's
    for final, absorbed in zip(d["final_state"], d["absorbed"], strict=True):
        arrays["ends"][final] |= bool(absorbed) and relation == "seeks"
    demonstrated = np.zeros((S, A), bool)
    for i in keep:
        demonstrated[points[i][1], points[i][2]] = True
    features = d.arrays.get("state_features")
    if features is None:
        median, generalised = (
            None,
            "none: the tabular fit is uniform at undemonstrated states, their rows the fill",
        )
    else:
        near = [
            min(np.linalg.norm(features[s] - features[t]) for t in np.flatnonzero(demonstrated_states))
            for s in np.flatnonzero(~demonstrated_states)
        ]
        median, generalised = (
            float(np.median(near)),
            ("the fitted expert's log-probability (state features) at undemonstrated states"),
        )
    labels = {"ocr-irl": "reward", "support": "controls/support", "negated": "controls/negated"}
    labels["log-likelihood"] = "controls/log-likelihood"
    info = {
        "visited": len(keep),
        "filled": K * S * A - len(keep),
        "method": fill,
        "completion": "none",
        "controls": ["support", "negated", "log-likelihood"],
        "ranking": {label: ranking(arrays[name], demonstrated) for label, name in labels.items()},
        "support_share": share,
        "support_pairs": {"visited": len(count), "kept": int(support.sum())},
        "generalised": generalised,
        "coverage": {"demonstrated_states": 5, "states": S, "median_distance_undemonstrated": median},
        "termination": {
            "relation": relation,
            "absorbed": int(np.sum(d["absorbed"])),
            "episodes": 4,
            "step_margin": M,
            "undemonstrated_end": 0.9,
            "ends": int(arrays["ends"].sum()),
        },
        "training": "as placed",
    }
    return arrays, info


def assert_same_extension(arrays, info, expected_arrays, expected_info):
    info, expected_info = dict(info), dict(expected_info)
    assert arrays.keys() == expected_arrays.keys()
    for name, table in expected_arrays.items():
        np.testing.assert_allclose(arrays[name], table, rtol=1e-12, atol=1e-14, err_msg=name)
    ranks, expected_ranks = info.pop("ranking"), expected_info.pop("ranking")
    assert ranks.keys() == expected_ranks.keys()
    for label in ranks:
        assert ranks[label] == pytest.approx(expected_ranks[label], abs=1e-15), label
    near, expected_near = (x["coverage"].pop("median_distance_undemonstrated") for x in (info, expected_info))
    assert near == (None if expected_near is None else pytest.approx(expected_near, rel=1e-12))
    assert info == expected_info


@pytest.mark.parametrize("features", [True, False], ids=["state-features", "tabular"])
@pytest.mark.parametrize(
    "absorbed", [[True, True, True, False], [False, True, False, False]], ids=["seeks", "avoids"]
)
def test_the_extension_is_each_documented_step(absorbed, features):
    art = tabular_art(absorbed, features=features)
    arrays, info = extend_imported_tabular(art, fill="min", share=None)
    expected_arrays, expected_info = expected_extension(art, share=1 / A, fill="min")
    assert_same_extension(arrays, info, expected_arrays, expected_info)
    assert not arrays["visited"][0, 1, 2] and not arrays["visited"][1, 2, 0]  # the two rare pairs
    assert arrays["visited"][1, 3, 2]  # a share of exactly 1/|A| stays
    assert info["support_pairs"] == {"visited": 9, "kept": 7}


@pytest.mark.parametrize(
    "fill, share, expected_share", [("min", 0.5, 0.5), ("min", 0.0, 0.0), ("zero", None, 0.0)]
)
def test_the_share_and_the_fill_chosen(fill, share, expected_share):
    """--support-share 0.5 keeps only majorities; 0 keeps every visited pair; --fill zero has no share
    test (every visited pair kept) and zero-filled option tables."""
    art = tabular_art([True, True, False, False])
    arrays, info = extend_imported_tabular(art, fill=fill, share=share)
    expected_arrays, expected_info = expected_extension(art, share=expected_share, fill=fill)
    assert_same_extension(arrays, info, expected_arrays, expected_info)


def test_the_domain_marks_the_placed_support_and_passes_every_option():
    """`TabularDomain.extend`: the arrays of `extend_imported_tabular` with the options given, and
    "support" the pairs placed in the support's band: on the support at the demonstrated states,
    nowhere at the others (their rows lie below the band)."""
    for absorbed, relation in (([True, True, True, False], "seeks"), ([False, False, False, True], "avoids")):
        art = tabular_art(absorbed)
        arrays, info = TABULAR.extend(art, fill="min", k=4, sigma_s=1.0, sigma_a=1.0, support_share=0.5)
        direct, _ = extend_imported_tabular(art, fill="min", share=0.5)
        assert arrays.keys() == direct.keys()
        for name in direct:
            np.testing.assert_array_equal(arrays[name], direct[name], err_msg=name)
        assert info["termination"]["relation"] == relation and info["support_share"] == 0.5
        expected = np.zeros((S, A), bool)
        for w, s, a in {step for e in EPISODES for step in e}:
            n = sum(step == (w, s, a) for e in EPISODES for step in e)
            at = sum(step[:2] == (w, s) for e in EPISODES for step in e)
            expected[s, a] |= 2 * n >= at
        np.testing.assert_array_equal(arrays["support"], expected)


@pytest.mark.parametrize("relation", ["seeks", "avoids"])
def test_placed_support_is_the_band_above_the_midpoint_to_the_rest(relation):
    low = M if relation == "avoids" else -2 * M
    midpoint = 0.5 * (low - 3 * M)
    table = np.array([[midpoint + 1e-9, midpoint, -3 * M], [low, -1.0, low + 0.5 * M]])
    np.testing.assert_array_equal(
        placed_support(table, relation, M), [[True, False, False], [True, False, True]]
    )


def test_the_completion_on_frozenlake_has_the_placed_rewards_optimal_policies():
    """`--complete optimal-value --env FrozenLake-v1`: every table R (the reward and each control)
    becomes Q*_R - V*_R on the lake's model (value iteration here, gamma the demonstrations'), R
    with the cost of the undemonstrated endings folded in: 0 at an optimal action and below it
    elsewhere; "support" is still read off the placed reward."""
    import gymnasium as gym

    art = tabular_art([True, True, True, False], seed=7, n_states=16, n_actions=4)
    plain, _ = extend_imported_tabular(art, fill="min", share=None)
    arrays, info = TABULAR.extend(
        art, fill="min", k=4, sigma_s=1.0, sigma_a=1.0, completion="optimal-value", env="FrozenLake-v1"
    )
    P = np.zeros((16, 4, 16))
    terminal = np.zeros(16, bool)
    for s, moves in gym.make("FrozenLake-v1").unwrapped.P.items():
        for a, outcomes in moves.items():
            for p, s2, _, done in outcomes:
                P[s, a, s2] += p
                terminal[s2] |= bool(done) and p > 0
    assert info["completion"] == "optimal-value"
    assert "ends" in plain and "ends" not in arrays  # the completed tables hold the endings' cost
    cost = np.zeros((16, 4))  # by a loop: gamma times the expected cost of an undemonstrated ending
    for s, moves in gym.make("FrozenLake-v1").unwrapped.P.items():
        for a, outcomes in moves.items():
            for p, s2, _, done in outcomes:
                if done and not plain["ends"][s2]:
                    cost[s, a] += 0.9 * p * (-0.9 * 0.01 / (1 - 0.9))
    assert cost.min() < 0
    for name in ("reward", "controls/support", "controls/negated", "controls/log-likelihood"):
        R, v = plain[name] + cost, np.zeros(16)
        for _ in range(5000):
            v = np.where(terminal, 0.0, (R + 0.9 * P @ np.where(terminal, 0.0, v)).max(axis=1))
        q = R + 0.9 * P @ np.where(terminal, 0.0, v)
        np.testing.assert_allclose(arrays[name], q - v[:, None], atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(arrays["support"], plain["support"])  # the placement's mask
