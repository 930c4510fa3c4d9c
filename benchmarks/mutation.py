"""Mutation testing of the support-aware extension, select, extend and the imported domains (issue 28).

    python3 -m pip install "mutmut>=3.8,<4"
    python3 benchmarks/mutation.py                   # mutmut on one core, then the table
    python3 benchmarks/mutation.py --fresh           # the same from scratch (deletes mutants/ first)
    python3 benchmarks/mutation.py --report          # the table of the last run only (no run)
    python3 benchmarks/mutation.py --rerun-survivors # after tests changed: retest survivors and no-tests

The tool is mutmut 3, configured in pyproject.toml's [tool.mutmut]: it copies the packages into
`mutants/` (git-ignored, never collected by pytest), mutates stages/method/support.py, select.py,
extend.py and every module of stages/domains/imported/, and runs, for each mutant, those tests of
`pytest_add_cli_args_test_selection` that reach the mutated function (docs/mutation.md says which
tests and why). mutmut keeps its results in mutants/: a second run only tests the mutants not yet
tested (and those of functions whose source changed); `--fresh` starts over.

What it prints, per module and in total: mutants generated, killed, survived, timed out, reached by
no selected test ("no tests"), any other outcome (suspicious, segfault, not checked), the kill rate
killed / generated, how many mutants benchmarks/mutation_equivalent.txt judges equivalent (one
mutant id a line, then its reason), and the kill rate of the non-equivalent mutants: (killed + timed
out) / (generated - equivalent), a timed-out mutant being one the tests caught by hanging. The
results are read from mutmut's result files (mutants/**/*.py.meta), their exit codes named by
mutmut's own table (`mutmut.stats.status_by_exit_code`). Then the surviving non-equivalent mutants
by name (`mutmut show NAME` shows one's diff), and any stale entry of the equivalent list (killed,
or no longer generated: mutmut numbers a function's mutants anew when its source changes).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MUTANTS = ROOT / "mutants"
EQUIVALENT = Path(__file__).with_name("mutation_equivalent.txt")

# mutmut's exit codes, where mutmut itself cannot be imported (its own table is preferred)
STATUS_FALLBACK = {
    None: "not checked",
    0: "survived",
    1: "killed",
    3: "killed",
    5: "no tests",
    33: "no tests",
    34: "skipped",
    36: "timeout",
    -24: "timeout",
    24: "timeout",
    152: "timeout",
    255: "timeout",
}
COLUMNS = ("killed", "survived", "timeout", "no tests")


def status_table():
    try:
        from mutmut.stats import status_by_exit_code
    except ImportError:
        return lambda code: STATUS_FALLBACK.get(code, "suspicious")
    return lambda code: status_by_exit_code[code]


def results() -> dict[str, dict[str, str]]:
    """{module path: {mutant id: status}} from mutmut's result files."""
    status = status_table()
    out = {}
    for meta in sorted(MUTANTS.rglob("*.py.meta")):
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        if codes:
            out[str(meta.relative_to(MUTANTS))[: -len(".meta")]] = {k: status(v) for k, v in codes.items()}
    return out


def equivalent_mutants(path: Path = EQUIVALENT) -> dict[str, str]:
    """{mutant id: reason} from the list: one id a line, whitespace, its reason; '#' starts a comment."""
    found = {}
    for line in path.read_text().splitlines() if path.exists() else []:
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        name, _, reason = line.partition(" ")
        if not reason.strip():
            raise SystemExit(f"{path.name}: {name} has no reason")
        found[name] = reason.strip()
    return found


def rate(part: int, whole: int) -> str:
    return f"{100.0 * part / whole:.1f}%" if whole else "n/a"


def table(by_module: dict[str, dict[str, str]], equivalent: dict[str, str]) -> list[str]:
    head = ("module", "generated", *COLUMNS, "other", "kill rate", "equivalent", "non-equivalent killed")
    rows, total, total_eq = [], Counter(), 0
    for module, mutants in by_module.items():
        counts = Counter(mutants.values())
        eq = sum(1 for name in mutants if name in equivalent)
        n = len(mutants)
        other = n - sum(counts[c] for c in COLUMNS)
        detected = counts["killed"] + counts["timeout"]
        rows.append(
            (
                module,
                n,
                *(counts[c] for c in COLUMNS),
                other,
                rate(counts["killed"], n),
                eq,
                rate(detected, n - eq),
            )
        )
        total += counts
        total["generated"] += n
        total_eq += eq
    n = total["generated"]
    other = n - sum(total[c] for c in COLUMNS)
    detected = total["killed"] + total["timeout"]
    rows.append(
        (
            "total",
            n,
            *(total[c] for c in COLUMNS),
            other,
            rate(total["killed"], n),
            total_eq,
            rate(detected, n - total_eq),
        )
    )
    widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    lines = [
        "  ".join(
            str(x).ljust(w) if i == 0 else str(x).rjust(w)
            for i, (x, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in [head, *rows]
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return lines


def run_mutmut(names: list[str]) -> float:
    """`mutmut run --max-children 1 [NAMES]` at the repository root; its wall time (s)."""
    exe = shutil.which("mutmut")
    command = [exe] if exe else [sys.executable, "-c", "from mutmut.__main__ import cli; cli()"]
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)  # mutmut puts mutants/ first on the path itself
    start = time.perf_counter()
    subprocess.run([*command, "run", "--max-children", "1", *names], cwd=ROOT, env=env, check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--report", action="store_true", help="print the last run's table, run nothing")
    group.add_argument("--fresh", action="store_true", help="delete mutants/ and run every mutant")
    group.add_argument(
        "--rerun-survivors", action="store_true", help="retest the survivors and the mutants no test reached"
    )
    args = parser.parse_args()
    equivalent = equivalent_mutants()
    wall = None
    if args.fresh and MUTANTS.exists():
        shutil.rmtree(MUTANTS)
    if args.rerun_survivors:
        retest = ("survived", "no tests")
        names = [k for m in results().values() for k, s in m.items() if s in retest and k not in equivalent]
        wall = run_mutmut(names) if names else 0.0
    elif not args.report:
        wall = run_mutmut([])
    found = results()
    if not found:
        raise SystemExit("no mutmut results in mutants/: run without --report first")
    print()
    print("\n".join(table(found, equivalent)))
    if wall is not None:
        print(f"\nmutmut's wall time: {wall:.0f} s (one worker)")
    status = {k: s for m in found.values() for k, s in m.items()}
    survivors = sorted(k for k, s in status.items() if s in ("survived", "no tests") and k not in equivalent)
    if survivors:
        print(f"\nnot killed and not judged equivalent ({len(survivors)}; `mutmut show NAME`):")
        print("\n".join(f"  {k}  ({status[k]})" for k in survivors))
    stale = sorted(k for k in equivalent if status.get(k) not in ("survived", "no tests"))
    if stale:
        print(f"\nstale entries of {EQUIVALENT.name} (killed, or no longer generated):")
        print("\n".join(f"  {k}  ({status.get(k, 'not generated')})" for k in stale))


if __name__ == "__main__":
    main()
