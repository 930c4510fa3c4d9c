"""FQI on car on the hill: a plain scikit-learn FQI loop against ours, time and returns (by hand).

    python3 benchmarks/bench_fqi.py [--samples 56000] [--iterations 20] [--fqi regrow]
        [--regrow-every M] [--returns 10 --returns-samples 20000 --seed-base 300]

Samples are one-step transitions from uniform states with random actions, original reward.

- `plain`: the usual implementation's method — one ExtraTreesRegressor per action and iteration
  (50 trees, min_samples_split 5, min_samples_leaf 2), fitted on the targets, next states
  predicted by scikit-learn;
- `refit`: ours with the same method (`--fqi refit`, the reference);
- `ours`: ours with the learner `--fqi` names (`stages.learners.fqi.LEARNERS`; default regrow),
  `--regrow-every` overriding its schedule.

Prints the seconds of each on one core and the ratio plain / ours. With `--returns R`: R runs
(run r: its own samples, seed-base + r) of plain and ours. For each: the iteration from which the
greedy policy stays at 90% of the expert's return from (-0.5, 0); the return from there averaged
over the iterations (the learning curve's area); the greedy policy after the last iteration from
(-0.5, 0) and over a 5 x 5 grid of starts. Prints the paired differences ours - plain ± their
standard error over the runs, and whether they pass the equivalence test (difference ± 2 s.e.
inside ±1 iteration, ±0.02 in the area — about what a one-iteration shift of the curve makes —
and ±0.01 in the last iteration's returns).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from stages.domains.car_on_hill import dynamics as car  # noqa: E402
from stages.domains.car_on_hill.evaluate import rollout, start_states  # noqa: E402
from stages.learners.fqi import LEARNERS, FQIConfig, fitted_q_iteration  # noqa: E402


class PlainQ:
    def __init__(self, regs):
        self.regs = regs

    def greedy(self, states):
        return np.argmax(np.stack([r.predict(states) for r in self.regs], axis=1), axis=1)


def plain_fqi(s, a, r, s2, done, *, iterations, gamma, seed, callback=None):
    """The usual FQI loop: a new forest per action and iteration, scikit-learn's predict."""
    from sklearn.ensemble import ExtraTreesRegressor

    y, regs = r.copy(), []
    for k in range(1, iterations + 1):
        regs = [
            ExtraTreesRegressor(50, min_samples_split=5, min_samples_leaf=2, random_state=seed + u).fit(
                s[a == u], y[a == u]
            )
            for u in (0, 1)
        ]
        if callback is not None:
            callback(k, PlainQ(regs))
        y = r + gamma * (~done) * np.max(np.stack([reg.predict(s2) for reg in regs], axis=1), axis=1)
    return PlainQ(regs)


def samples(n, seed):
    rng = np.random.default_rng(seed)
    s = rng.uniform(car.BOUNDS[:, 0], car.BOUNDS[:, 1], size=(n, 2))
    a = rng.integers(2, size=n)
    s2, r, done = car.step(s, car.ACTIONS[a])
    return s, a, r, s2, done


def ours(data, *, iterations, learner, seed, regrow_every=None, callback=None):
    settings = dict(LEARNERS[learner])
    if regrow_every is not None and settings["regrow_every"]:
        settings["regrow_every"] = regrow_every
    config = FQIConfig(iterations=iterations, n_jobs=1, gamma=car.GAMMA, **settings)
    return fitted_q_iteration(
        *data, n_actions=2, config=config, rng=np.random.default_rng(seed), callback=callback
    )


def first_settled(curve, target):
    """The first iteration from which the curve stays at or above target (len + 1: never)."""
    ok = np.asarray(curve) >= target
    return next((i + 1 for i in range(len(ok)) if ok[i:].all()), len(ok) + 1)


def returns(q, starts):
    """The greedy policy's discounted return from the first start and the mean over the rest
    (nan with one start)."""
    ret, _, _ = rollout(lambda st, _ids: car.ACTIONS[q.greedy(st)], starts, horizon=100)
    return ret[0], ret[1:].mean() if len(ret) > 1 else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--samples", type=int, default=56_000)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--returns", type=int, default=0)
    parser.add_argument("--returns-samples", type=int, default=20_000)
    parser.add_argument("--fqi", choices=sorted(LEARNERS), default="regrow")
    parser.add_argument("--regrow-every", type=int, default=None)
    parser.add_argument(
        "--seed-base", type=int, default=100, help="run r draws its samples from seed-base + r"
    )
    args = parser.parse_args()
    data = samples(args.samples, 0)
    times = {}
    for name, run in (
        ("plain", lambda: plain_fqi(*data, iterations=args.iterations, gamma=car.GAMMA, seed=0)),
        ("refit", lambda: ours(data, iterations=args.iterations, learner="refit", seed=0)),
        (
            "ours",
            lambda: ours(
                data, iterations=args.iterations, learner=args.fqi, seed=0, regrow_every=args.regrow_every
            ),
        ),
    ):
        start = time.perf_counter()
        run()
        times[name] = time.perf_counter() - start
        print(f"{name:>7}: {times[name]:7.2f} s ({args.samples:,} samples, {args.iterations} iterations)")
    ratio = times["plain"] / times["ours"]
    print(f"plain / ours ({args.fqi}): {ratio:.1f}x; plain / refit: {times['plain'] / times['refit']:.2f}x")
    if args.returns:
        starts = start_states(5)
        rows = []
        for run in range(args.returns):
            d = samples(args.returns_samples, args.seed_base + run)
            cp, cf = [], []

            def on_plain(k, q, cp=cp):
                cp.append(returns(q, starts[:1])[0])

            def on_frozen(k, q, cf=cf):
                cf.append(returns(q, starts[:1])[0])

            qp = plain_fqi(*d, iterations=args.iterations, gamma=car.GAMMA, seed=run, callback=on_plain)
            qf = ours(
                d,
                iterations=args.iterations,
                learner=args.fqi,
                seed=run,
                regrow_every=args.regrow_every,
                callback=on_frozen,
            )
            p, f = returns(qp, starts), returns(qf, starts)
            its = (first_settled(cp, 0.9 * 0.397), first_settled(cf, 0.9 * 0.397))
            rows.append((*p, *f, *its, np.mean(cp), np.mean(cf)))
            print(
                f"run {run}: plain start {p[0]:.3f} grid {p[1]:.3f} settles {its[0]}; "
                f"ours start {f[0]:.3f} grid {f[1]:.3f} settles {its[1]}",
                flush=True,
            )
        x = np.array(rows)
        medians = f"plain {np.median(x[:, 4]):g}, ours {np.median(x[:, 5]):g}"
        print(f"iterations to stay at 90% of the expert: {medians} (medians)")
        for what, a, b, margin in (
            ("iterations to stay at 90% of the expert", 4, 5, 1.0),
            ("return from (-0.5, 0), mean over the iterations", 6, 7, 0.02),  # ~ one iteration's shift
            ("return from (-0.5, 0), last iteration", 0, 2, 0.01),
            ("grid mean, last iteration", 1, 3, 0.01),
        ):
            diff = x[:, b] - x[:, a]
            se = diff.std(ddof=1) / np.sqrt(len(diff))
            equal = abs(diff.mean()) + 2 * se <= margin
            print(
                f"{what}: plain {x[:, a].mean():.3f}, ours {x[:, b].mean():.3f}, ours - plain "
                f"{diff.mean():+.3f} ± {se:.3f} ({'equal' if equal else 'not shown equal'}, ±{margin:g})"
            )


if __name__ == "__main__":
    main()
