"""What the benchmarks share: the artifact each stage writes in a `run` folder and its wall time."""

from __future__ import annotations

import os
import subprocess
import sys
import time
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


def timed(args: list[str]) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MiB) of one child process running `ocrirl args`."""
    wall, _, peak = timed_usage(args)
    return wall, peak


def timed_usage(args: list[str], *, tree: Path | None = None) -> tuple[float, float, float]:
    """Wall time (s), CPU time (user + system, s) and peak RSS (MiB) of one child process running
    `ocrirl args`, with the code of the checkout `tree` when given (its folder first on the path)."""
    env = None if tree is None else dict(os.environ, PYTHONPATH=str(tree))
    start = time.perf_counter()
    proc = subprocess.Popen(
        [*CLI, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tree, env=env
    )
    _, status, usage = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(args)} failed: {proc.stderr.read().decode()}")
    return time.perf_counter() - start, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024


def steal_seconds() -> float:
    """CPU time this virtual machine has lost to its host so far (/proc/stat's steal; 0 elsewhere)."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def reduced_path_steps(demos: Path, folder: Path) -> list[list[str]]:
    """The reduced path's three stages as `ocrirl` arguments, from `demos` to p1.h5, p2.h5 and
    r.h5 in `folder`: phase1 `--path reduced`, phase2 `--projection complement`, select
    `--hessian theta` (each `--force`, so a folder can be reused)."""
    p1, p2, r = (str(folder / name) for name in ("p1.h5", "p2.h5", "r.h5"))
    return [
        ["phase1", "--in", str(demos), "--out", p1, "--path", "reduced", "--force"],
        ["phase2", "--in", p1, "--out", p2, "--projection", "complement", "--force"],
        ["select", "--in", p2, "--out", r, "--hessian", "theta", "--force"],
    ]


def car_demos(out: Path, *, episodes: int, noise: float = 0.1, rbf_per_dim: int = 5) -> int:
    """Write noisy car-on-the-hill demonstrations to `out`; the number of points n."""
    subprocess.run(
        [
            *CLI,
            "demos",
            "car-on-hill",
            "--episodes",
            str(episodes),
            "--noise",
            str(noise),
            "--rbf-per-dim",
            str(rbf_per_dim),
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
    )
    return len(read_artifact(out)["demos"]["action"])
