"""The suite's scores (benchmarks/suite.py): normalised returns and their summaries over seeds,
against sums written out by hand."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import suite  # noqa: E402


def test_normalised_maps_random_to_0_and_expert_to_1():
    np.testing.assert_allclose(suite.normalised([-10.0, 5.0, 20.0], -10.0, 20.0), [0.0, 0.5, 1.0])
    assert np.isnan(suite.normalised(3.0, 1.0, 1.0))


def test_condition_scores_take_the_last_tenth_and_the_whole_curve():
    returns = np.zeros((2, 2, 20))
    returns[0, :, -2:] = 10.0  # the last 10% of condition 0's episodes
    returns[1] = np.arange(20.0)
    scores = suite.condition_scores(returns, ["a", "b"], 0.0, 10.0)
    assert scores["a"]["final_raw"] == 10.0 and scores["a"]["mean_raw"] == pytest.approx(1.0)
    assert scores["b"]["final_raw"] == pytest.approx(18.5) and scores["b"]["final"] == pytest.approx(1.85)
    assert scores["b"]["mean"] == pytest.approx(0.95)


def test_summaries_pair_the_recovered_reward_with_each_condition_seed_by_seed():
    rows = []
    for seed, (ocr, env) in enumerate([(0.9, 1.0), (0.7, 0.6), (0.8, 0.5)]):
        rows.append(
            {
                "task": "t",
                "env": "E",
                "seed": seed,
                "failed": None,
                "demos": {"expert_return": 1.0, "random_return": 0.0},
                "conditions": {
                    "ocr-irl": {"final": ocr, "mean": ocr},
                    "env reward": {"final": env, "mean": env},
                },
                "epic": {"uniform": {"ocr-irl": 0.1 * (seed + 1)}},
            }
        )
    s = suite.summarise(rows)["t"]
    diffs = np.array([-0.1, 0.1, 0.3])
    m, se, n = s["recovered_minus"]["env reward"]["final"]
    assert n == 3 and m == pytest.approx(diffs.mean()) and se == pytest.approx(diffs.std(ddof=1) / np.sqrt(3))
    assert s["conditions"]["ocr-irl"]["final"][0] == pytest.approx(0.8)
    assert s["epic"]["uniform"]["ocr-irl"][0] == pytest.approx(0.2)
    assert "| ocr-irl | +0.200 ± 0.058 |" in suite.markdown(suite.summarise(rows), suite.SETTINGS, [0, 1, 2])
