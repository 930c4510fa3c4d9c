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
    ("model.h5", ["extend", "--method", "knn"]),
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


def run_pipeline(folder: Path) -> Path:
    previous = None
    for out, args in STAGE_ARGS:
        full = list(args) + ["--out", out] + (["--in", previous] if previous else [])
        result = invoke(full, folder)
        assert result.exit_code == 0, (args, result.stderr, result.exception)
        previous = out
    return folder


@pytest.fixture(scope="session")
def pipeline(tmp_path_factory) -> Path:
    return run_pipeline(tmp_path_factory.mktemp("pipeline"))
