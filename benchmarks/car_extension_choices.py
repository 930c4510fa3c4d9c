"""Car on the hill: how the extension's support radius behaves across demonstration seeds.

    python3 benchmarks/car_extension_choices.py --seeds 0-4 --noise 0,0.2 --radius 1,2,4,8
    python3 benchmarks/car_extension_choices.py --seeds 0-4 --noise 0,0.1,0.2,0.3 --radius 2 --share 0,0.5

For each seed and noise level: demonstrations, phase 1-2, select and extend with the defaults;
then one FQI run (6,000 uniform samples, 20 iterations) on the recovered reward and on the
support indicator for each support radius (in median same-action neighbour distances; the
terminal radius stays five default radii). Prints the fraction of iterations from the second on
at >= 90% of the expert's return from (-0.5, 0) and the grid mean at the last iteration. Seeds
0-4 at noise 0 and 0.2 chose the default factor 2 (docs/choices.md). `--share` varies the noisy-
action test (an action holding less than the share of the k nearest demonstrations of s is off
the support; 0 turns it off): seeds 0-4 at noise 0-0.3 chose 1/|A| = 0.5.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ocrirl_cli.run import car_reward  # noqa: E402
from stages.domains.car_on_hill import dynamics as car  # noqa: E402
from stages.domains.car_on_hill.evaluate import greedy_act, rollout, start_states  # noqa: E402
from stages.learners.fqi import FQIConfig, fitted_q_iteration  # noqa: E402
from stages.method.extend_stage import SUPPORT_RADIUS_FACTOR, reward_model  # noqa: E402

EXPERT = 0.397  # the noise-free expert's discounted return from (-0.5, 0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", default="0-4")
    parser.add_argument("--noise", default="0,0.2")
    parser.add_argument("--radius", default="1,2,4,8")
    parser.add_argument("--share", default="0.5")
    args = parser.parse_args()
    lo, _, hi = args.seeds.partition("-")
    seeds = range(int(lo), int(hi or lo) + 1)
    starts, config = start_states(4), FQIConfig(iterations=20, n_jobs=1, gamma=car.GAMMA)
    results: dict[tuple, list] = {}
    for seed in seeds:
        for eps in [float(x) for x in args.noise.split(",")]:
            with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(io.StringIO()):
                ext = car_reward(Path(tmp), noise=eps, seed=seed, episodes=20, force=True)["extend"]
                arrays, info = {k: ext[k] for k in ext.arrays}, dict(ext.info)
            rng = np.random.default_rng([seed, 12345])
            s = rng.uniform(car.BOUNDS[:, 0], car.BOUNDS[:, 1], size=(6000, 2))
            a = rng.integers(2, size=6000)
            s2, _, done = car.step(s, car.ACTIONS[a])
            for factor, share in itertools.product(
                [float(x) for x in args.radius.split(",")], [float(x) for x in args.share.split(",")]
            ):
                trial = info | {
                    "support_radius": info["support_radius"] * factor / SUPPORT_RADIUS_FACTOR,
                    "support_share": share,
                }
                for label, key in (("recovered", "values"), ("support", "controls/support")):
                    model = reward_model(arrays, trial, values=key, actions=car.ACTIONS, bounds=car.BOUNDS)
                    r = model(s, car.ACTIONS[a])
                    r[done] += car.GAMMA * model.terminal_value(s2[done], gamma=car.GAMMA)
                    start, grid = [], []

                    def record(k, q, start=start, grid=grid):
                        ret, _, _ = rollout(greedy_act(q), starts, horizon=100)
                        start.append(ret[0])
                        grid.append(ret[1:].mean())

                    fitted_q_iteration(
                        s,
                        a,
                        r,
                        s2,
                        done,
                        n_actions=2,
                        config=config,
                        rng=np.random.default_rng([seed, 1]),
                        callback=record,
                    )
                    at = float(np.mean(np.array(start[1:]) >= 0.9 * EXPERT))
                    results.setdefault((eps, factor, share, label), []).append((at, grid[-1]))
                    print(
                        f"seed {seed} noise {eps:g} radius x{factor:g} share {share:g} {label}: "
                        f"{at:.2f} at 90%, "
                        f"grid {grid[-1]:.3f}"
                    )
    print("mean over seeds:")
    for (eps, factor, share, label), v in sorted(results.items()):
        v = np.array(v)
        print(
            f"  noise {eps:g} radius x{factor:g} share {share:g} {label:9s} at 90%: {v[:, 0].mean():.2f}  "
            f"grid: {v[:, 1].mean():.3f}"
        )


if __name__ == "__main__":
    main()
