"""Four rooms over many seeds: the recovered reward against the default reward and its controls.

    python3 benchmarks/four_rooms_controls.py --seeds 10-19 [--noise 0] [--shaping paper] [--complete]

For each seed: demonstrations, phase 1-2, select and extend with the defaults (the noise,
shaping and completion given), then SARSA (20 runs, 200 episodes) on the default reward, the
recovered one and its two controls. Prints, over the seeds, the mean ± s.e. of the per-seed
differences of mean returns (recovered minus each) and of the ranking. Seeds 0-9 chose the
defaults (docs/choices.md); seeds 10-19 give the figures of the README and docs/reproduction.md.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ocrirl_cli import evaluate, run  # noqa: E402
from stages.common.errors import UserError  # noqa: E402


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", default="10-19")
    parser.add_argument("--noise", type=float, default=0.0)
    parser.add_argument("--shaping", default="paper", choices=["paper", "exact"])
    parser.add_argument("--complete", action="store_true", help="extend --complete optimal-value")
    args = parser.parse_args()
    rows = []
    for seed in seeds_of(args.seeds):
        with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(io.StringIO()):
            try:
                art = run.four_rooms_reward(
                    Path(tmp),
                    seed=seed,
                    episodes=50,
                    shaping=args.shaping,
                    noise=args.noise,
                    force=True,
                    completion="optimal-value" if args.complete else "none",
                )
            except UserError:
                print(f"seed {seed}: the pipeline refused (see `ocrirl run four-rooms --seed {seed}`)")
                continue
            g = evaluate.evaluate_stage(art, out=str(Path(tmp) / "eval.h5"), force=True, seed=seed, plot=None)
        found = {c["b"]: c["difference"] for c in g["evaluate"].info["contrasts"]}
        ranking = art["extend"].info["ranking"]["ocr-irl"]["strict"]
        rows.append([found["default"], found["control: support"], found["control: negated"], ranking])
        print(f"seed {seed}: " + ", ".join(f"{x:+.1f}" for x in rows[-1][:3]) + f", ranking {ranking:.2f}")
    v = np.array(rows)
    m, se = v.mean(axis=0), v.std(axis=0, ddof=1) / np.sqrt(len(v))
    names = ["recovered - default", "recovered - support", "recovered - (-R)", "ranking (strict)"]
    print(f"{len(v)} seeds, noise {args.noise:g}, shaping {args.shaping}, completion {args.complete}:")
    for name, a, b in zip(names, m, se, strict=True):
        print(f"  {name:22s} {a:+.2f} ± {b:.2f}")


if __name__ == "__main__":
    main()
