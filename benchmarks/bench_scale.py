"""Time and peak memory of phase1, phase2 and select (dense path) against the number of points,
on car-on-the-hill demonstrations with many trajectories (run by hand).

    python3 benchmarks/bench_scale.py [--episodes 40,80,160] [--noise 0.1]

Each stage runs in its own process; its peak memory is that process's maximum resident set size.
The dense path is cubic in n and keeps n x n matrices: this is the wall the reduced path of SPEC
section 8 is for.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _stages import car_demos, timed  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", default="40,80,160")
    parser.add_argument("--noise", default="0.1")
    args = parser.parse_args()
    print(f"{'n':>6} {'phase1 s':>9} {'MiB':>6} {'phase2 s':>9} {'MiB':>6} {'select s':>9} {'MiB':>6}")
    for episodes in (int(e) for e in args.episodes.split(",")):
        with tempfile.TemporaryDirectory() as d:
            p = Path(d)
            n = car_demos(p / "d.h5", episodes=episodes, noise=float(args.noise))
            row = []
            for stage, src, out in (
                ("phase1", "d.h5", "p1.h5"),
                ("phase2", "p1.h5", "p2.h5"),
                ("select", "p2.h5", "r.h5"),
            ):
                row.extend(timed([stage, "--in", str(p / src), "--out", str(p / out)]))
            print(f"{n:>6} " + " ".join(f"{row[i]:>9.2f} {row[i + 1]:>6.0f}" for i in range(0, 6, 2)))


if __name__ == "__main__":
    main()
