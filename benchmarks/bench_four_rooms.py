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

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _stages import CLI, FILES, stage_times  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    args, extra = parser.parse_known_args()
    totals, stages = [], {name: [] for name in FILES}
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as d:
            start = time.perf_counter()
            subprocess.run([*CLI, "run", "four-rooms", "--dir", d, *extra], check=True, capture_output=True)
            totals.append(time.perf_counter() - start)
            for name, t in stage_times(Path(d)).items():
                stages[name].append(t)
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
