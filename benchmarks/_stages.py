"""What the benchmarks share: the artifact each stage writes in a `run` folder and its wall time."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from schemas.artifact import read_artifact  # noqa: E402

FILES = {
    "demos": "demos.h5",
    "phase1": "phase1.h5",
    "phase2": "phase2.h5",
    "select": "reward.h5",
    "extend": "model.h5",
    "evaluate": "eval.h5",
}
CLI = [sys.executable, "-m", "ocrirl_cli.app", "--no-progress"]


def stage_times(folder: Path) -> dict[str, float]:
    """Each stage's recorded computation time (`meta.wall_time`) in a run folder."""
    return {name: read_artifact(folder / file)[name].meta.wall_time for name, file in FILES.items()}
