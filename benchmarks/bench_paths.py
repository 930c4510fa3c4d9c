"""phase1 + phase2 + select on the dense and the reduced path, on car-on-the-hill demonstrations
(run by hand): time, peak memory and the difference of the all-kept rewards.

    python3 benchmarks/bench_paths.py [--episodes 80] [--rbf-per-dim 20]

With --rbf-per-dim 20 the policy class has k = k' = 2 x (20^2 + 1) = 802 parameters.
Both paths run select with --hessian theta, where the dominant test keeps every feature, so the
two rewards must agree.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _stages import car_demos, timed  # noqa: E402

from schemas.artifact import read_artifact  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=80)
    parser.add_argument("--rbf-per-dim", type=int, default=20)
    parser.add_argument("--paths", default="dense,reduced")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as d:
        p = Path(d)
        n = car_demos(p / "d.h5", episodes=args.episodes, rbf_per_dim=args.rbf_per_dim)
        totals, rewards = {}, {}
        for path in args.paths.split(","):
            steps = [
                ["phase1", "--in", str(p / "d.h5"), "--out", str(p / f"p1{path}.h5"), "--path", path],
                ["phase2", "--in", str(p / f"p1{path}.h5"), "--out", str(p / f"p2{path}.h5")],
                [
                    "select",
                    "--in",
                    str(p / f"p2{path}.h5"),
                    "--out",
                    str(p / f"r{path}.h5"),
                    "--hessian",
                    "theta",
                ],
            ]
            results = [timed(s) for s in steps]
            totals[path] = sum(r[0] for r in results)
            peak = max(r[1] for r in results)
            art = read_artifact(p / f"r{path}.h5")
            rewards[path] = art["select"]["reward"]
            k = art["phase1"].info["n_theta"]
            print(
                f"{path:>8}: n = {n}, k = {k}: "
                + ", ".join(
                    f"{name} {r[0]:.2f} s"
                    for name, r in zip(("phase1", "phase2", "select"), results, strict=True)
                )
                + f"; total {totals[path]:.2f} s, peak {peak:.0f} MiB"
            )
        if len(rewards) == 2:
            diff = np.linalg.norm(rewards["dense"] - rewards["reduced"]) / np.linalg.norm(rewards["dense"])
            print(
                f"speed-up {totals['dense'] / totals['reduced']:.1f}x; relative reward difference {diff:.2g}"
            )


if __name__ == "__main__":
    main()
