"""Time and peak memory of phase1, phase2 and select on the reduced path against the number of
points, on car-on-the-hill demonstrations with many trajectories (run by hand), with the
exponent of a power law fitted to the total time, and a figure.

    python3 benchmarks/bench_reduced.py [--episodes 370,1100,3700,11000,37000] [--rbf-per-dim 5]
        [--figure docs/performance-reduced.png]

Each stage runs in its own process (`phase2 --projection complement`, `select --hessian
theta`); its peak memory is that process's maximum resident set size, its time the process's wall
time (start-up, reading and writing included); `compute` is the stages' own recorded computation
time (`meta.wall_time`), to which the exponent is fitted. k = k' = 2 (per_dim^2 + 1).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _stages import car_demos, reduced_path_steps, timed  # noqa: E402

from schemas.artifact import read_artifact  # noqa: E402

STAGES = ("phase1", "phase2", "select")


def run_size(folder: Path, episodes: int, per_dim: int) -> tuple[int, int, list[tuple[float, float]], float]:
    """(n, k, [(seconds, peak MiB) per stage], recorded compute seconds) for one demonstration set."""
    car_demos(folder / "d.h5", episodes=episodes, rbf_per_dim=per_dim)
    results = [timed(step) for step in reduced_path_steps(folder / "d.h5", folder)]
    art = read_artifact(folder / "r.h5")
    compute = sum(art[stage].meta.wall_time for stage in STAGES)
    return len(art["phase1"]["points/mu"]), art["phase1"].info["n_theta"], results, compute


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", default="370,1100,3700,11000,37000")
    parser.add_argument("--rbf-per-dim", type=int, default=5)
    parser.add_argument("--figure", default=None)
    args = parser.parse_args()
    rows = []
    header = " ".join(f"{s + ' s':>10} {'MiB':>6}" for s in STAGES)
    print(f"{'n':>8} {'k':>4} {header} {'total s':>8} {'compute s':>9}")
    for episodes in (int(e) for e in args.episodes.split(",")):
        with tempfile.TemporaryDirectory() as d:
            n, k, results, compute = run_size(Path(d), episodes, args.rbf_per_dim)
        total = sum(r[0] for r in results)
        rows.append((n, total, max(r[1] for r in results), results, compute))
        cells = " ".join(f"{t:>10.2f} {m:>6.0f}" for t, m in results)
        print(f"{n:>8} {k:>4} {cells} {total:>8.2f} {compute:>9.2f}", flush=True)
    n = np.array([r[0] for r in rows], float)
    total = np.array([r[1] for r in rows])
    compute = np.array([r[4] for r in rows])
    if len(rows) > 1:
        for name, t in (("compute", compute), ("process", total)):
            slope = np.polyfit(np.log(n), np.log(t), 1)[0]
            print(f"fitted exponent of the {name} time: {slope:.2f} (time ~ n^{slope:.2f})")
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(9, 3.6))
        for i, stage in enumerate(STAGES):
            ax_t.loglog(n, [r[3][i][0] for r in rows], "o-", label=stage)
            ax_m.loglog(n, [r[3][i][1] for r in rows], "o-", label=stage)
        ax_t.loglog(n, total, "k--", label="total (processes)")
        ax_t.loglog(n, compute, "k-", label="total (computation)")
        ax_t.loglog(n, compute[0] * n / n[0], ":", color="grey", label="linear")
        ax_t.set(xlabel="points n", ylabel="seconds", title=f"reduced path, k = {k}")
        ax_m.set(xlabel="points n", ylabel="peak resident MiB", title="memory per stage process")
        ax_t.legend(fontsize=8)
        ax_m.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.figure, dpi=120)
        print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
