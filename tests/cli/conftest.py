"""A small four-rooms pipeline run once through the command line, shared by the CLI tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from ocrirl_cli.app import app

STAGE_ARGS = [
    ("demos.h5", ["demos", "four-rooms", "--episodes", "12", "--seed", "3"]),
    ("phase1.h5", ["phase1", "--fit-expert", "--policy-features", "rooms-xy"]),
    ("phase2.h5", ["phase2"]),
    ("reward.h5", ["select"]),
    ("model.h5", ["extend", "--plot", "reward.png"]),
    ("eval.h5", ["evaluate", "--runs", "2", "--episodes", "4", "--plot", "eval.png"]),
]


def invoke(args, cwd: Path):
    runner = CliRunner()
    import os

    old = os.getcwd()
    os.chdir(cwd)
    try:
        return runner.invoke(app, ["--no-progress", *args], catch_exceptions=True)
    finally:
        os.chdir(old)


CAR_STEPS = [
    ("demos.h5", ["demos", "car-on-hill", "--noise", "0.1", "--episodes", "6"]),
    ("phase1.h5", ["phase1"]),
    ("phase2.h5", ["phase2"]),
    ("reward.h5", ["select"]),
    ("model.h5", ["extend"]),
    (
        "eval.h5",
        [
            "evaluate",
            "--runs",
            "1",
            "--iterations",
            "2",
            "--samples",
            "400",
            "--grid",
            "2",
            "--plot",
            "eval.png",
        ],
    ),
]


def run_steps(folder: Path, steps) -> list[tuple[Path, list[str], Path]]:
    """Run (output, arguments) steps in order in `folder`, each reading the previous output;
    returns (input file, arguments, output file) of every step that reads one."""
    stages, previous = [], None
    for out, args in steps:
        full = list(args) + ["--out", out] + (["--in", previous] if previous else [])
        result = invoke(full, folder)
        assert result.exit_code == 0, (args, result.stderr, result.exception)
        if previous is not None:
            stages.append((folder / previous, list(args), folder / out))
        previous = out
    return stages


def run_pipeline(folder: Path) -> Path:
    run_steps(folder, STAGE_ARGS)
    return folder


@pytest.fixture(scope="session")
def pipeline(tmp_path_factory) -> Path:
    return run_pipeline(tmp_path_factory.mktemp("pipeline"))


@pytest.fixture(scope="session")
def car_pipeline(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("car")
    run_steps(folder, CAR_STEPS)
    return folder


def assert_same_for_any_jobs(
    model: Path,
    folder: Path,
    options: list[str],
    ways: tuple[list[str], ...] = (["--jobs", "1"], ["--jobs", "2"]),
) -> None:
    """`evaluate` run each of the `ways` (by default --jobs 1 and --jobs 2) writes identical arrays."""
    import numpy as np

    from schemas.artifact import read_artifact

    outs = []
    for i, way in enumerate(ways):
        out = folder / f"e{i}.h5"
        result = invoke(["evaluate", "--in", str(model), "--out", str(out), *options, *way], folder)
        assert result.exit_code == 0, result.stderr
        outs.append(read_artifact(out)["evaluate"])
    assert outs[0].arrays.keys() == outs[1].arrays.keys()
    for key in outs[0].arrays:
        np.testing.assert_array_equal(outs[0][key], outs[1][key])
