"""The continuous reward model is defined everywhere the environment goes: a state outside the
demonstrations' box is off the support, and the box changes nothing inside it."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal

from stages.method.extend import RewardModel, fill_below


def test_a_query_outside_the_box_gets_the_off_support_value_and_inside_is_unchanged():
    rng = np.random.default_rng(4)
    bounds = np.array([[-1.0, 1.0], [-2.0, 3.0]])
    states = rng.uniform(bounds[:, 0], bounds[:, 1], (40, 2))
    actions, values = rng.integers(2, size=40).astype(float), rng.normal(size=40)
    common = dict(
        state_scale=(bounds[:, 1] - bounds[:, 0]) / 2,
        action_scale=1.0,
        sigma_s=0.3,
        sigma_a=0.01,
        k=5,
        support_radius=0.5,
        admissible_actions=np.array([0.0, 1.0]),
    )
    boxed = RewardModel(states, actions, values, state_bounds=bounds, **common)
    unbounded = RewardModel(states, actions, values, **common)
    inside = rng.uniform(bounds[:, 0], bounds[:, 1], (200, 2))
    a_in = rng.integers(2, size=200).astype(float)
    assert_allclose(boxed(inside, a_in), unbounded(inside, a_in), rtol=0, atol=0)
    # just outside each face, and far away: the fill value of off-support pairs
    edge = states[:4].copy()
    edge[0, 0], edge[1, 0], edge[2, 1], edge[3, 1] = 1.0 + 1e-9, -1.0 - 1e-9, 3.0 + 1e-9, -2.0 - 1e-9
    outside = np.vstack([edge, [[1e6, 0.0]], [[np.inf, 0.0]]])
    a_out = np.array([actions[0], actions[1], actions[2], actions[3], 0.0, 1.0])
    assert_array_equal(boxed(outside, a_out), np.full(6, fill_below(values)))
    assert boxed.fill == fill_below(values)
    # on the box's faces themselves the kernel average still applies
    face = states[:1].copy()
    face[0, 0] = 1.0
    assert_allclose(boxed(face, actions[:1]), unbounded(face, actions[:1]), rtol=0, atol=0)
