"""Hypothesis mutates small valid artifacts of both domains and feeds each to the stage that reads
it (tests/mutations.py): every outcome is a clean one-line error or the unmutated run's result."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from schemas.artifact import read_artifact
from tests.cli.conftest import CAR_STEPS, STAGE_ARGS, invoke, run_steps
from tests.mutations import KINDS, mutate


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    return run_steps(tmp_path_factory.mktemp("fuzz-4r"), STAGE_ARGS) + run_steps(
        tmp_path_factory.mktemp("fuzz-car"), CAR_STEPS
    )


def outcome(source: Path, args: list[str], expected: Path, kind: str, seed: int) -> tuple[str, str]:
    """Mutate a copy of `source`, run the stage on it: ("error" | "same" | "different" |
    "traceback" | "no change", description); "no change" when the mutation drawn does not apply
    (the stage is not run)."""
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        bad = work / source.name
        shutil.copy(source, bad)
        what = mutate(bad, kind, np.random.default_rng(seed))
        if what == "no change":
            return "no change", what
        out = work / "out.h5"
        result = invoke([*args, "--in", str(bad), "--out", str(out)], work)
        lines = result.stderr.strip().splitlines()
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            return "traceback", f"{what}: {result.exception!r}"
        if result.exit_code in (1, 2) and not out.exists():
            # exit 1: one line; exit 2: click's usage panel
            return ("error" if result.exit_code == 2 or len(lines) == 1 else "traceback"), what
        if result.exit_code == 0:
            stage = args[0]
            got, want = read_artifact(out)[stage], read_artifact(expected)[stage]
            same = set(got.arrays) == set(want.arrays) and all(
                np.array_equal(got[k], want[k], equal_nan=want[k].dtype.kind == "f") for k in want.arrays
            )
            return ("same" if same else "different"), what
        return "traceback", f"{what}: exit {result.exit_code}, {lines[-1:]}"


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(case=st.integers(0, 9), kind=st.sampled_from(KINDS), seed=st.integers(0, 2**32 - 1))
def test_a_mutated_artifact_gives_a_clean_error_or_the_same_result(cases, case, kind, seed):
    source, args, expected = cases[case % len(cases)]
    result, what = outcome(source, args, expected, kind, seed)
    assume(result != "no change")  # a mutation that does not apply is discarded, not passed
    assert result in ("error", "same"), (source.name, args[0], what, result)
