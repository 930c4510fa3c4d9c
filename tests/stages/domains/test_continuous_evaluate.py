"""`evaluate --env` of imported continuous demonstrations hands every learner option to FQI; the
default RBF grid of continuous imports by dimension."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import stages.domains.imported.continuous as continuous
from stages.domains.base import EvaluateOptions


class Group(SimpleNamespace):
    def __getitem__(self, key):
        return self.arrays[key]


@pytest.mark.parametrize("fqi", ["refit", "regrow"])
def test_the_fqi_option_reaches_the_learner(monkeypatch, fqi):
    seen = {}

    def fake(env_id, demos, models, **kwargs):
        seen.update(kwargs)
        return {}, {}

    monkeypatch.setattr(continuous, "env_fqi_evaluation", fake)
    monkeypatch.setattr(continuous, "demos_from", lambda arrays: arrays)
    monkeypatch.setattr(continuous.ContinuousDomain, "reward_models", lambda self, extend: {})
    art = {
        "demos": Group(arrays={}, info={"domain": {"gamma": 0.9}}),
        "extend": Group(arrays={}, info={}),
    }
    options = EvaluateOptions(env="MountainCar-v0", fqi=fqi, iterations=3, runs=2)
    continuous.ContinuousDomain().evaluate(art, options, seed=0, progress=lambda *a: None)
    assert seen["fqi"] == fqi and seen["iterations"] == 3 and seen["runs"] == 2
    assert np.isclose(seen["gamma"], 0.9)


def test_the_default_rbf_grid_is_the_largest_within_its_budget():
    for d in range(1, 14):
        n = continuous.default_rbf_per_dim(d)
        assert 2 <= n <= continuous.RBF_PER_DIM
        assert n**d <= continuous.DEFAULT_FEATURES or n == 2
        assert n == continuous.RBF_PER_DIM or (n + 1) ** d > continuous.DEFAULT_FEATURES
    assert [continuous.default_rbf_per_dim(d) for d in (2, 4, 6)] == [5, 5, 3]
