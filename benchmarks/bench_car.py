"""Time `ocrirl run car-on-hill` (quick profile by default) and each stage's share (run by hand).

python3 benchmarks/bench_car.py [--profile quick|paper] [--jobs 1]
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
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--jobs", default="1")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as d:
        start = time.perf_counter()
        subprocess.run(
            [*CLI, "run", "car-on-hill", "--dir", d, "--profile", args.profile, "--jobs", args.jobs],
            check=True,
            capture_output=True,
        )
        total = time.perf_counter() - start
        shares = {name: 0.0 for name in FILES}
        for folder in sorted(Path(d).glob("noise-*")):
            for name, t in stage_times(folder).items():
                shares[name] += t
    print(f"ocrirl run car-on-hill --profile {args.profile} --jobs {args.jobs}: {total:.1f} s")
    for name, t in shares.items():
        print(f"  {name:<9} {t:7.2f} s  {100 * t / total:5.1f} %")
    rest = total - sum(shares.values())
    print(f"  {'other':<9} {rest:7.2f} s  {100 * rest / total:5.1f} %  (start-up, I/O, validation, figures)")


if __name__ == "__main__":
    main()
