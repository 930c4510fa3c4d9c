"""The report's statistics against hand-computed cases."""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose

from stages.common.report import Comparison, compare_runs, iterations_to_reach, per_run_mean


def test_compare_runs_and_verdicts():
    a, b = np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 0.0, 0.0])
    c = compare_runs(a, b)
    assert_allclose(c.difference, 2.0)
    assert_allclose(c.standard_error, np.sqrt(1.0 / 3))
    assert c.verdict == "agree"
    assert Comparison(-1.0, 0.1).verdict == "disagree"
    assert Comparison(0.1, 0.1).verdict == "inconclusive"
    assert_allclose(per_run_mean(np.array([[1.0, 3.0], [2.0, 2.0]])), [2.0, 2.0])


def test_iterations_to_reach_counts_the_settling_iteration():
    curves = np.array([[0, 0, 1, 1], [1, 1, 1, 1], [0, 1, 0, 1], [0, 0, 0, 0], [1, 1, 1, 0]])
    assert iterations_to_reach(curves, 0.5).tolist() == [3, 1, 4, 5, 5]
