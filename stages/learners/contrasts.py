"""Contrasts between evaluation conditions: which pairs an evaluation reports, and their statistics.

Every evaluation describes its conditions as `ConditionRecord`s (which reward trains, at which
transfer weight) and `contrasts` pairs them: the recovered reward's conditions against every
other one at the same weight, and against the task's own reward at every weight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.common.report import compare_runs, per_run_mean


@dataclass(frozen=True)
class ConditionRecord:
    """One condition of an evaluation, as its contrasts read it: `label` (as the evaluation
    names it), `recovered` (it trains on the reward under test: the a of its contrasts), `own`
    (it trains on the task's own reward, the b of every recovered condition whatever its weight)
    and `mix` (the transfer weight it trains at, "" on the original task)."""

    label: str
    recovered: bool = False
    own: bool = False
    mix: str = ""


def contrasts(returns: np.ndarray, conditions: list[ConditionRecord]) -> list[dict]:
    """Each recovered condition against every other condition of the same transfer weight that is
    not recovered, and against the task's own reward.

    returns (m, runs, episodes), conditions (m,) -> one dict per pair: "a", "b" (labels), the
    difference of the per-run mean returns (the area under the curves, a - b), its standard
    error and verdict (`stages.common.report.compare_runs`).
    """
    if not any(c.recovered for c in conditions):
        return []
    out = []
    auc = {c.label: per_run_mean(returns[i]) for i, c in enumerate(conditions)}
    for a in conditions:
        if not a.recovered:
            continue
        for b in conditions:
            if b.recovered or (not b.own and b.mix != a.mix):
                continue
            c = compare_runs(auc[a.label], auc[b.label])
            out.append(
                {"a": a.label, "b": b.label, "difference": c.difference, "standard_error": c.standard_error}
                | {"verdict": c.verdict}
            )
    return out


def first_against_rest(labels: list[str], *, own: int | None = 0) -> list[ConditionRecord]:
    """The conditions of an evaluation on one task whose labels[1] is the recovered reward and
    labels[own] the task's own (car on the hill's original reward, an environment's)."""
    return [ConditionRecord(lab, recovered=i == 1, own=i == own) for i, lab in enumerate(labels)]
