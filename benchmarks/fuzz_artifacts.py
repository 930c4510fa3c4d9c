"""Feed mutated artifacts to every stage and count the outcomes (issue 11).

    python3 benchmarks/fuzz_artifacts.py [--mutations 1000] [--seed 0]

Builds a small four-rooms and car-on-the-hill pipeline, then applies one mutation at a time
(tests/mutations.py: bit flips, values, deleted datasets or attributes, dtypes, truncations,
edited metadata, raw byte flips) to a copy of each stage's input and runs the stage on it. Prints
how many ended in a clean error, in the unmutated result, in a different result (silent
corruption), in a traceback or internal error, or hung (120 s); examples of every bad outcome.
"""

from __future__ import annotations

import argparse
import collections
import signal
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.cli.conftest import CAR_STEPS, STAGE_ARGS, run_steps  # noqa: E402
from tests.fuzz.test_fuzz import outcome  # noqa: E402
from tests.mutations import KINDS  # noqa: E402


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--mutations", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    counts: collections.Counter = collections.Counter()
    examples: dict[str, list[str]] = collections.defaultdict(list)
    signal.signal(signal.SIGALRM, _alarm)
    with tempfile.TemporaryDirectory() as tmp:
        cases = []
        for name, steps in (("four-rooms", STAGE_ARGS), ("car", CAR_STEPS)):
            folder = Path(tmp) / name
            folder.mkdir()
            cases += run_steps(folder, steps)
        for i in range(args.mutations):
            source, stage_args, expected = cases[i % len(cases)]
            kind = KINDS[(i // len(cases)) % len(KINDS)]
            signal.alarm(120)
            try:
                result, what = outcome(source, stage_args, expected, kind, int(rng.integers(2**32)))
            except Hang:
                result, what = "hang", f"{kind} on {source.name}"
            finally:
                signal.alarm(0)
            if result == "no change":  # the mutation drawn did not apply: the stage was not run
                continue
            counts[result] += 1
            if result not in ("error", "same") and len(examples[result]) < 5:
                examples[result].append(f"{source.parent.name}/{source.name} -> {stage_args[0]}: {what}")
    print(f"{args.mutations} mutations (seed {args.seed}):")
    for name in ("error", "same", "different", "traceback", "hang"):
        print(f"  {name:10s} {counts[name]}")
    for name, lines in examples.items():
        print(f"{name}:")
        for line in lines:
            print(f"  {line}")


if __name__ == "__main__":
    main()
