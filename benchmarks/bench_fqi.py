"""FQI iteration time against sample count on car on the hill (run by hand).

    python3 benchmarks/bench_fqi.py [--sizes 1000,5000,20000,56000] [--iterations 20] [--jobs 1]

Samples are one-step transitions from uniform states with random actions; each iteration fits one
extra-trees regressor per action (50 trees, min_samples_split 5, min_samples_leaf 2) and predicts
the next states' values. Prints seconds per iteration and for all iterations.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from stages import car_on_hill as car  # noqa: E402
from stages.fqi import FQIConfig, fitted_q_iteration  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", default="1000,5000,20000,56000")
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    print(f"FQI, {args.iterations} iterations, n_jobs={args.jobs}")
    print(f"{'samples':>8} {'transitions s':>13} {'total s':>8} {'s / iteration':>13}")
    for n in (int(x) for x in args.sizes.split(",")):
        rng = np.random.default_rng(0)
        start = time.perf_counter()
        s = rng.uniform(car.BOUNDS[:, 0], car.BOUNDS[:, 1], size=(n, 2))
        a = rng.integers(2, size=n)
        s2, r, done = car.step(s, car.ACTIONS[a])
        sim = time.perf_counter() - start
        start = time.perf_counter()
        fitted_q_iteration(
            s,
            a,
            r,
            s2,
            done,
            n_actions=2,
            rng=rng,
            config=FQIConfig(iterations=args.iterations, n_jobs=args.jobs),
        )
        total = time.perf_counter() - start
        print(f"{n:>8} {sim:>13.2f} {total:>8.2f} {total / args.iterations:>13.3f}")


if __name__ == "__main__":
    main()
