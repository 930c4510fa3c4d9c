"""Where the recovered values must vanish (docs/choices.md, "What the values know"), on the
default chain of a test gridworld: at a point whose (option, state) holds one demonstrated action
and whose state one demonstrated option, every reward feature is 0, whatever the policy class;
with a tabular class, at every (option, state) where some action was never demonstrated."""

from __future__ import annotations

import numpy as np
import pytest

from stages.method.support import demonstrated_counts
from tests.tasks.test_default_chain_on_worlds import default_chain
from tests.tasks.worlds import gridworlds


def point_table(select, phase1) -> tuple[np.ndarray, tuple]:
    """The select reward at the points and their (option, state, action)."""
    pts = tuple(phase1[f"points/{k}"] for k in ("option", "state", "action"))
    return select["reward"], pts


@pytest.mark.parametrize("features", [True, False], ids=["state-features", "tabular"])
def test_raw_reward_vanishes_at_one_action_and_one_option(tmp_path, features):
    w = gridworlds.world("keydoor")
    arrays = gridworlds.demonstrations(w, episodes=50, noise=0.2, seed=3)
    if not features:
        arrays.pop("state_features")
    out = default_chain(tmp_path, arrays, until="select")
    R, (o, s, a) = point_table(out["select"], out["phase1"])
    K = int(o.max()) + 1
    counts = demonstrated_counts(
        out["demos"]["option"], out["demos"]["state"], out["demos"]["action"],
        n_options=K, n_states=w.n_states, n_actions=w.n_actions,
    )  # fmt: skip
    actions_at = (counts > 0).sum(axis=2)[o, s]  # demonstrated actions at each point's (w, s)
    options_at = (counts.sum(axis=2) > 0).sum(axis=0)[s]  # demonstrated options at its state
    single = (actions_at == 1) & (options_at == 1)
    assert single.sum() > 10 and (~single).sum() > 10
    scale = np.abs(R).max()
    assert scale > 0
    np.testing.assert_allclose(R[single], 0.0, atol=1e-10 * scale)
    if not features:
        # a tabular Boltzmann class: every action has probability > 0, so the policy-gradient
        # condition pins q to 0 at an (option, state) with an undemonstrated action
        partial = actions_at < w.n_actions
        np.testing.assert_allclose(R[partial], 0.0, atol=1e-10 * scale)
    else:
        assert np.abs(R[~single]).max() > 1e-3 * scale  # the class leaves values elsewhere
