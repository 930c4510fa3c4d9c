"""Alternating comparison of code versions on the reduced path at one size (run by hand):
phase1 (`--path reduced`), phase2 (`--projection complement`) and select (`--hessian theta`), each
in its own process, for every version in turn, round after round, on the same demonstrations.

    git worktree add /tmp/old <commit>; git worktree add /tmp/new HEAD
    python3 benchmarks/bench_reduced_ab.py --demos d.h5 [--episodes 37000] [--rounds 3] \\
        old=/tmp/old new=/tmp/new

Without the file `--demos`, car-on-the-hill demonstrations of `--episodes` episodes are written
there first (37,000: 935,289 points, k = 52). Prints each stage's wall time, CPU time (user +
system) and peak resident MiB, the three stages' totals and the CPU time the virtual machine lost
to steal meanwhile; then each version's median total. On a shared machine absolute times move
between hours: compare the versions within a round.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _stages import car_demos, reduced_path_steps, steal_seconds, timed_usage  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("versions", nargs="+", metavar="NAME=TREE")
    parser.add_argument("--demos", required=True, type=Path)
    parser.add_argument("--episodes", type=int, default=37000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    versions = [(name, Path(tree).resolve()) for name, tree in (v.split("=", 1) for v in args.versions)]
    if not args.demos.exists():
        print(f"demonstrations: {car_demos(args.demos, episodes=args.episodes)} points", flush=True)
    totals: dict[str, list[float]] = {name: [] for name, _ in versions}
    with tempfile.TemporaryDirectory() as scratch:
        for round_ in range(args.rounds):
            for name, tree in versions:
                out = Path(scratch) / name
                out.mkdir(exist_ok=True)
                steal = steal_seconds()
                steps = reduced_path_steps(args.demos.resolve(), out)
                results = [timed_usage(step, tree=tree) for step in steps]
                wall, cpu = sum(x[0] for x in results), sum(x[1] for x in results)
                totals[name].append(wall)
                cells = "  ".join(f"{w:6.1f} s {c:6.1f} cpu {m:6,.0f} MiB" for w, c, m in results)
                print(
                    f"round {round_} {name:>8}: {cells}  total {wall:6.1f} s, cpu {cpu:6.1f} s, "
                    f"steal {steal_seconds() - steal:5.1f} s",
                    flush=True,
                )
    for name, runs in totals.items():
        print(f"{name:>8}: median total {statistics.median(runs):.1f} s over {len(runs)} rounds")


if __name__ == "__main__":
    main()
