"""`ocrirl evaluate --jobs N` on the default four-rooms evaluation: time of the stage for N = 1, 2
and whether the arrays are identical (run by hand).

    python3 benchmarks/bench_evaluate_jobs.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _stages import CLI  # noqa: E402

from schemas.artifact import read_artifact  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([*CLI, "run", "four-rooms", "--dir", d, "--force"], check=True, capture_output=True)
        best, groups = {}, {}
        for jobs in (1, 2):
            times = []
            for _ in range(args.repeats):
                out = Path(d) / f"e{jobs}.h5"
                subprocess.run(
                    [
                        *CLI,
                        "evaluate",
                        "--in",
                        str(Path(d) / "model.h5"),
                        "--out",
                        str(out),
                        "--force",
                        "--jobs",
                        str(jobs),
                    ],
                    check=True,
                    capture_output=True,
                )
                groups[jobs] = read_artifact(out)["evaluate"]
                times.append(groups[jobs].meta.wall_time)
            best[jobs] = min(times)
            print(f"--jobs {jobs}: {best[jobs]:.2f} s (best of {args.repeats})")
        same = all(np.array_equal(groups[1][k], groups[2][k]) for k in groups[1].arrays)
        print(f"speed-up {best[1] / best[2]:.2f}x; identical arrays: {same}")


if __name__ == "__main__":
    main()
