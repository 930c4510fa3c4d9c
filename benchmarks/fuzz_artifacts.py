"""Feed mutated artifacts to every stage, or mutated demonstrations to `ocrirl demos import`,
and count the outcomes (issues 11 and 22).

    python3 benchmarks/fuzz_artifacts.py [--mutations 1000] [--seed 0] [--imports]

Builds a small four-rooms and car-on-the-hill pipeline, then applies one mutation at a time
(tests/mutations.py: bit flips, values, deleted datasets or attributes, dtypes, truncations,
edited metadata, raw byte flips) to a copy of each stage's input and runs the stage on it. Prints
how many ended in a clean error, in the unmutated result, in a different result (silent
corruption), in a traceback or internal error, or hung (120 s); examples of every bad outcome.

With --imports: a tabular and a continuous .npz and two Minari datasets (tests/fuzz/test_fuzz.py,
import_sources), each mutated (dropped arrays, dtypes, NaN/inf, negative and huge values, empty
arrays and episodes, scalars, reshapes, truncations, strings, edited spaces, raw byte flips) and
imported: a clean error with nothing written, an import, an internal error (exit 3), a traceback,
a file written despite an error, or a hang. Mutations that do not apply are drawn again.
"""

from __future__ import annotations

import argparse
import collections
import re
import signal
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.cli.conftest import CAR_STEPS, STAGE_ARGS, run_steps  # noqa: E402
from tests.fuzz.test_fuzz import import_outcome, import_sources, outcome  # noqa: E402
from tests.mutations import IMPORT_KINDS, KINDS  # noqa: E402


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--mutations", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--imports", action="store_true", help="mutate demonstrations for demos import")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    counts: collections.Counter = collections.Counter()
    examples: dict[str, list[str]] = collections.defaultdict(list)
    causes: collections.Counter = collections.Counter()  # bad outcomes by message, digits dropped
    signal.signal(signal.SIGALRM, _alarm)
    kinds = IMPORT_KINDS if args.imports else KINDS
    names = ("error", "imported") if args.imports else ("error", "same", "different")
    names += ("internal error", "traceback", "written", "hang") if args.imports else ("traceback", "hang")
    with tempfile.TemporaryDirectory() as tmp:
        if args.imports:
            cases = import_sources(Path(tmp))
        else:
            cases = []
            for name, steps in (("four-rooms", STAGE_ARGS), ("car", CAR_STEPS)):
                folder = Path(tmp) / name
                folder.mkdir()
                cases += run_steps(folder, steps)
        done = 0
        for i in range(100 * args.mutations):
            if done == args.mutations:
                break
            case = cases[i % len(cases)]
            kind = kinds[(i // len(cases)) % len(kinds)]
            source = case if args.imports else case[0]
            signal.alarm(120)
            try:
                seed = int(rng.integers(2**32))
                if args.imports:
                    result, what = import_outcome(source, kind, seed)
                else:
                    result, what = outcome(source, case[1], case[2], kind, seed)
            except Hang:
                result, what = "hang", f"{kind} on {source.name}"
            finally:
                signal.alarm(0)
            if result == "no change":
                continue
            done += 1
            counts[result] += 1
            if result not in ("error", "same", "imported"):
                stage = "import" if args.imports else case[1][0]
                message = re.sub(r"\d+", "N", what.split(": ", 1)[-1])[:160]
                causes[(result, source.name, message)] += 1
                if len(examples[result]) < 8:
                    examples[result].append(f"{source.parent.name}/{source.name} -> {stage}: {what}")
    print(f"{done} mutations (seed {args.seed}{', imports' if args.imports else ''}):")
    for name in names:
        print(f"  {name:14s} {counts[name]}")
    for name, lines in examples.items():
        print(f"{name}:")
        for line in lines:
            print(f"  {line}")
    if causes:
        print("bad outcomes by message:")
        for (result, source, message), n in causes.most_common():
            print(f"  {n:4d} {result}, {source}: {message}")


if __name__ == "__main__":
    main()
