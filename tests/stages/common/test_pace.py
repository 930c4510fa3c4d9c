"""PacedWork: the time left is the work left at each kind's measured cost, so once every kind
has been timed the fraction it reports is the true fraction of the time (fake clock)."""

from __future__ import annotations

import pytest

from stages.common.pace import PacedWork


def test_the_fraction_is_the_true_share_of_time_once_each_kind_is_timed():
    # FQI with regrowth every 3 iterations, two conditions of 6 iterations after 1 s of samples:
    # growths cost 10 s, leaf refits 1 s
    plan = ["samples"] + (["grow", "refit", "refit"] * 2) * 2
    cost = {"samples": 1.0, "grow": 10.0, "refit": 1.0}
    total = sum(cost[k] for k in plan)
    now = [0.0]
    work = PacedWork({k: plan.count(k) for k in cost}, clock=lambda: now[0])
    assert work.fraction() == 0.0  # nothing timed yet: no estimate
    elapsed = 0.0
    for i, kind in enumerate(plan):
        now[0] += cost[kind]
        elapsed += cost[kind]
        fraction = work.finished(kind)
        if i >= 2:  # samples, a growth and a refit timed: every kind's cost is known
            assert fraction == pytest.approx(elapsed / total, abs=1e-12)
            assert work.time_left() == pytest.approx(total - elapsed, abs=1e-9)
    assert fraction == 1.0


def test_a_kind_not_timed_yet_costs_the_mean_of_those_timed():
    now = [0.0]
    work = PacedWork({"grow": 2, "refit": 3}, clock=lambda: now[0])
    now[0] = 4.0
    work.finished("grow")
    assert work.time_left() == pytest.approx(4.0 + 3 * 4.0, abs=1e-12)  # refits not timed: 4 s each
    now[0] = 5.0
    work.finished("refit")
    assert work.time_left() == pytest.approx(4.0 + 2 * 1.0, abs=1e-12)
