"""Plant small faults that change what a learner does, and see which tests catch them (issue 28).

    python3 benchmarks/planted_faults.py                 # each fault against the tests that cover it
    python3 benchmarks/planted_faults.py --full          # each against the README's test command
    python3 benchmarks/planted_faults.py --faults relation-ignored,all-on-support

Each fault is one textual replacement in one module (`FAULTS`: the review's list of faults that
passed the test files covering them). The checkout's tracked files are copied to a scratch folder
once; for each fault the replacement is made there (it must occur exactly once), pytest runs on
the copy (`PYTHONPATH` set to it, so the `ocrirl` command the tests start is the copy's too),
stopping at the first failure, and the copy is restored. A fault is caught when pytest fails;
the first failing test is reported. Nothing in the checkout is changed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Fault:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]  # the test files that cover the module (the default run)


TABULAR_TESTS = ("tests/stages/method/test_support.py", "tests/tasks", "tests/stages/domains")
FAULTS = {
    f.name: f
    for f in (
        Fault(
            "relation-ignored",
            "stages/domains/imported/tabular.py",
            "    relation = expert_termination(demos.absorbed)\n",
            '    relation = "avoids"\n',
            TABULAR_TESTS,
        ),
        Fault(
            "all-on-support",
            "stages/domains/imported/tabular.py",
            "on_support, demonstrated_states = support.any(axis=0), counts",
            "on_support, demonstrated_states = np.ones_like(support.any(axis=0)), counts",
            TABULAR_TESTS,
        ),
        Fault(
            "share-test-off",
            "stages/domains/imported/tabular.py",
            '    share = (1.0 / A if share is None else share) if fill == "min" else 0.0\n',
            '    share = (0.0 if share is None else share) if fill == "min" else 0.0\n',
            TABULAR_TESTS,
        ),
        Fault(
            "expert-rows-off",
            "stages/domains/imported/tabular.py",
            "    unseen = expert_rows(log_pi, demonstrated_states)",
            "    unseen = np.full(log_pi.shape, -1.0)",
            TABULAR_TESTS,
        ),
        Fault(
            "band-edge-at-minus-50m",
            "stages/method/support.py",
            "        band, edge = (-2.0 * m, -m), -m\n",
            "        band, edge = (-50.0 * m, -m), -m\n",
            TABULAR_TESTS,
        ),
        Fault(  # ">" for ">=" alone is equivalent under the 1e-12 tolerance: it goes too
            "share-boundary-strict",
            "stages/method/support.py",
            "    return (counts > 0) & (frac >= share - 1e-12)\n",
            "    return (counts > 0) & (frac > share)\n",
            TABULAR_TESTS,
        ),
        Fault(
            "epic-coverage-none",
            "stages/domains/imported/tabular_env.py",
            '"demonstrations": empirical_coverage(demos.state, demos.action, next_states(demos), S, A),',
            '"demonstrations": None,',
            (
                "tests/stages/method/test_support.py",
                "tests/stages/common/test_epic.py",
                "tests/stages/domains",
            ),
        ),
        Fault(
            "undemonstrated-end-free",
            "stages/method/support.py",
            "0.0, -UNDEMONSTRATED_END * STEP_MARGIN / (1.0 - gamma))",
            "0.0, 0.0)",
            TABULAR_TESTS,
        ),
        Fault(
            "sarsa-ignores-the-ending",
            "stages/learners/sarsa.py",
            "    ending_flat = ending.reshape(-1) if ending.any() else None\n",
            "    ending_flat = None\n",
            ("tests/stages/learners/test_sarsa.py", "tests/stages/domains"),
        ),
        Fault(
            "sarsa-rescaling-flipped",
            "stages/learners/sarsa.py",
            "    return -1.0 + (reward - lo) / (hi - lo), lo, hi\n",
            "    return -(reward - lo) / (hi - lo), lo, hi\n",
            ("tests/stages/learners/test_sarsa.py", "tests/stages/domains"),
        ),
    )
}


def tracked_copy(into: Path) -> None:
    """The checkout's tracked files, copied into the folder `into`."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in files.decode().split("\0"):
        if name:
            (into / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, into / name)


def first_failure(output: str) -> str:
    for line in output.splitlines():
        if line.startswith(("FAILED", "ERROR")):
            return line
    return output.strip().splitlines()[-1] if output.strip() else ""


def run(fault: Fault, copy: Path, *, full: bool, timeout: float) -> dict:
    path = copy / fault.path
    original = path.read_text()
    if original.count(fault.old) != 1:
        return {
            "fault": fault.name,
            "caught": None,
            "why": f"the text to replace occurs {original.count(fault.old)} times",
        }
    path.write_text(original.replace(fault.old, fault.new))
    args = [
        sys.executable,
        "-m",
        "pytest",
        "-x",
        "-q",
        "-p",
        "no:cacheprovider",
        *([] if full else fault.tests),
    ]
    env = dict(os.environ, PYTHONPATH=str(copy))
    start = time.perf_counter()
    try:
        proc = subprocess.run(args, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)
        caught, why = proc.returncode != 0, first_failure(proc.stdout)
    except subprocess.TimeoutExpired:
        caught, why = None, f"timeout after {timeout:g} s"
    finally:
        path.write_text(original)
    return {
        "fault": fault.name,
        "caught": caught,
        "why": why,
        "seconds": round(time.perf_counter() - start, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--faults", default=",".join(FAULTS), help=f"comma-separated, of {', '.join(FAULTS)}")
    parser.add_argument("--full", action="store_true", help="run the README's test command for each fault")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per fault")
    args = parser.parse_args()
    unknown = [f for f in args.faults.split(",") if f not in FAULTS]
    if unknown:
        parser.error(f"unknown fault(s) {', '.join(unknown)}")
    with tempfile.TemporaryDirectory(prefix="faults-") as tmp:
        copy = Path(tmp)
        tracked_copy(copy)
        for name in args.faults.split(","):
            r = run(FAULTS[name], copy, full=args.full, timeout=args.timeout)
            verdict = {True: "caught", False: "NOT CAUGHT", None: "not run"}[r["caught"]]
            print(f"{r['fault']}: {verdict} ({r.get('seconds', 0)} s) {r['why']}", flush=True)


if __name__ == "__main__":
    main()
