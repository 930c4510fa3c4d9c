"""Time `ocrirl run four-rooms` end to end and each stage's share (run by hand).

    python3 benchmarks/bench_four_rooms.py [--repeats 3] [extra run options...]

Each stage's wall time is read from its artifact group (`meta.wall_time`, the time of the
computation alone); the rest of the total is start-up, reading, validation and writing.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    args, extra = parser.parse_known_args()
    totals, stages = [], {name: [] for name in FILES}
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as d:
            start = time.perf_counter()
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "ocrirl_cli.app",
                    "--no-progress",
                    "run",
                    "four-rooms",
                    "--dir",
                    d,
                    *extra,
                ],
                check=True,
                capture_output=True,
            )
            totals.append(time.perf_counter() - start)
            for name, file in FILES.items():
                stages[name].append(read_artifact(Path(d) / file)[name].meta.wall_time)
    best = min(totals)
    print(
        f"ocrirl run four-rooms {' '.join(extra)}: best of {args.repeats}: {best:.2f} s "
        f"(all: {', '.join(f'{t:.2f}' for t in totals)})"
    )
    for name, times in stages.items():
        t = min(times)
        print(f"  {name:<9} {t:7.3f} s  {100 * t / best:5.1f} %")
    rest = best - sum(min(t) for t in stages.values())
    print(f"  {'other':<9} {rest:7.3f} s  {100 * rest / best:5.1f} %  (start-up, I/O, validation)")


if __name__ == "__main__":
    main()
