"""A user's continuous dataset through every default stage: wall time, CPU time and peak memory
of each stage in its own process (issue 22's must-show; run by hand).

    python3 benchmarks/bench_user_chain.py --steps 6000,60000 [--evaluate CartPole-v1]

The data are `benchmarks/fit_data.py`'s CartPole demonstrations (a noisy linear controller,
episodes cut at 200 steps, 4-d states, 2 actions, one option), imported with
`ocrirl demos import` and run through phase1, phase2, select and extend with every default;
`--evaluate ENV` adds `evaluate --env ENV` with its defaults, timed apart. Each stage's
projection and fallback notes are printed beside its figures, so a run shows which path ran.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _stages import read_artifact, timed_usage  # noqa: E402
from fit_data import cartpole_demos  # noqa: E402

STAGES = (  # name, command, input, output (in the run's folder), the group it writes
    ("demos import", ["demos", "import"], "data.npz", "demos.h5", "demos"),
    ("phase1", ["phase1"], "demos.h5", "phase1.h5", "phase1"),
    ("phase2", ["phase2"], "phase1.h5", "phase2.h5", "phase2"),
    ("select", ["select"], "phase2.h5", "reward.h5", "select"),
    ("extend", ["extend"], "reward.h5", "model.h5", "extend"),
)


def what_ran(path: Path, group: str) -> str:
    """The path, projection and fallback note a stage recorded (empty where it records none)."""
    info = read_artifact(path)[group].info
    keys = ("path", "projection", "projection_note")
    return "; ".join(f"{k}: {info[k]}" for k in keys if info.get(k))


def run_chain(steps: int, folder: Path, evaluate: str | None) -> None:
    np.savez(folder / "data.npz", **cartpole_demos(steps))
    total_wall, peak = 0.0, 0.0
    rows = list(STAGES)
    if evaluate:
        rows.append(("evaluate", ["evaluate", "--env", evaluate], "model.h5", "eval.h5", "evaluate"))
    for name, command, source, out, group in rows:
        io = ["--out", str(folder / out)]
        args = (
            [*command, str(folder / source), *io]
            if name == "demos import"
            else [*command, "--in", str(folder / source), *io]
        )
        wall, cpu, rss = timed_usage(args)
        if name != "evaluate":
            total_wall, peak = total_wall + wall, max(peak, rss)
        ran = what_ran(folder / out, group)
        print(f"{steps:>7} {name:<13} {wall:8.1f} s {cpu:8.1f} s CPU {rss:8.0f} MiB  {ran}")
    print(f"{steps:>7} {'every stage':<13} {total_wall:8.1f} s (evaluation apart), peak {peak:.0f} MiB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", default="6000", help="comma-separated dataset sizes")
    parser.add_argument("--evaluate", default=None, metavar="ENV", help="also time evaluate --env ENV")
    args = parser.parse_args()
    for steps in (int(s) for s in args.steps.split(",")):
        with tempfile.TemporaryDirectory() as d:
            run_chain(steps, Path(d), args.evaluate)


if __name__ == "__main__":
    main()
