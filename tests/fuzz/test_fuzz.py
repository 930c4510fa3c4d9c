"""Hypothesis mutates small valid artifacts of both domains and feeds each to the stage that reads
it (tests/mutations.py): every outcome is a clean one-line error or the unmutated run's result.
It also mutates demonstrations for `ocrirl demos import` (an .npz of a tabular and of a
continuous domain, Minari datasets of FrozenLake with option labels and of MountainCar): every
outcome is a clean one-line error with nothing written, or an import."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from schemas.artifact import read_artifact
from tests.cli.conftest import CAR_STEPS, STAGE_ARGS, invoke, run_steps
from tests.mutations import IMPORT_KINDS, KINDS, mutate, mutate_minari, mutate_npz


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


def import_sources(folder: Path) -> list[Path]:
    """Valid demonstrations to mutate: an .npz of four-rooms demonstrations with options, their
    terminations and state features; an .npz of continuous states; Minari datasets of FrozenLake
    with option labels in the step infos and of MountainCar (Box states)."""
    from stages.domains.four_rooms.world import FourRooms
    from tests.schemas.test_minari_import import record

    run_steps(folder, [("demos.h5", ["demos", "four-rooms", "--episodes", "3", "--seed", "3"])])
    with h5py.File(folder / "demos.h5") as f:
        g = f["demos"]
        names = [
            ("offsets", "offsets"),
            ("states", "state"),
            ("actions", "action"),
            ("options", "option"),
            ("option_terminations", "termination"),
            ("rewards", "reward"),
            ("final_states", "final_state"),
            ("terminated", "absorbed"),
        ]
        arrays = {key: g[name][()] for key, name in names}
    features = FourRooms().state_features("rooms-xy")
    np.savez(folder / "tabular.npz", **arrays, n_states=104, n_actions=4, state_features=features)
    rng = np.random.default_rng(0)
    states = rng.uniform(-1, 1, size=(90, 2))
    np.savez(
        folder / "continuous.npz",
        offsets=np.array([0, 30, 90]),
        states=states,
        actions=(states[:, 0] > states[:, 1]).astype(np.int64) * 2,
        final_states=np.zeros((2, 2)),
        terminated=np.array([True, False]),
        state_bounds=np.array([[-1.0, 1.0], [-1.0, 1.0]]),
    )
    lake = record(
        folder,
        "FrozenLake-v1",
        "lake/labelled-v0",
        episodes=3,
        infos=lambda obs, t: {"option": int(obs) % 2, "option_terminated": t == 0 or t % 3 == 0},
    )
    car = record(folder, "MountainCar-v0", "car/random-v0", episodes=2, max_episode_steps=20)
    return [folder / "tabular.npz", folder / "continuous.npz", lake, car]


@pytest.fixture(scope="module")
def import_cases(tmp_path_factory):
    return import_sources(tmp_path_factory.mktemp("fuzz-import"))


def import_outcome(source: Path, kind: str, seed: int) -> tuple[str, str]:
    """Mutate a copy of `source` (an .npz or a Minari dataset folder) and import it: ("error" |
    "imported" | "internal error" | "traceback" | "written" | "no change", description)."""
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        bad = work / source.name
        if source.is_dir():
            shutil.copytree(source, bad)
            what = mutate_minari(bad, kind, np.random.default_rng(seed))
        else:
            shutil.copy(source, bad)
            what = mutate_npz(bad, kind, np.random.default_rng(seed))
        if what == "no change":
            return "no change", what
        out = work / "out.h5"
        result = invoke(["demos", "import", str(bad), "--out", str(out)], work)
        lines = result.stderr.strip().splitlines()
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            return "traceback", f"{what}: {result.exception!r}"
        if result.exit_code == 0:
            return ("imported" if out.exists() else "written"), what
        if result.exit_code == 3:
            return "internal error", f"{what}: {lines[-1:]}"
        if result.exit_code in (1, 2):
            if out.exists() or any(p.name.endswith(".tmp") for p in work.iterdir()):
                return "written", what
            # exit 1: one line; exit 2: click's usage panel
            return ("error" if result.exit_code == 2 or len(lines) == 1 else "traceback"), f"{what}: {lines}"
        return "traceback", f"{what}: exit {result.exit_code}, {lines[-1:]}"


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(case=st.integers(0, 3), kind=st.sampled_from(IMPORT_KINDS), seed=st.integers(0, 2**32 - 1))
def test_a_mutated_import_gives_a_clean_error_or_an_import(import_cases, case, kind, seed):
    source = import_cases[case]
    result, what = import_outcome(source, kind, seed)
    assume(result != "no change")
    assert result in ("error", "imported"), (source.name, what, result)
