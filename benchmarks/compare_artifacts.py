"""Every artifact of a fixed set of chains, made twice (before and after a change that must not
change behaviour, e.g. a move of modules) and compared dataset by dataset and attribute by attribute.

    python3 benchmarks/compare_artifacts.py make /tmp/before     # at the commit before the change
    python3 benchmarks/compare_artifacts.py make /tmp/after      # at the commit after it
    python3 benchmarks/compare_artifacts.py compare /tmp/before /tmp/after

`make` runs, with fixed seeds and small settings, one process at a time (`--jobs 1`), every
command in the folder with relative paths (parameters record paths, `--compare` ones, and the
group digests hash the parameters: two folders are comparable only so):
- `four-rooms/`: `ocrirl run four-rooms` (demos → phase1 → phase2 → select → extend → evaluate),
  then the three baselines on its demonstrations and `evaluate --compare` against them;
- `reproduce-4r/`: `ocrirl reproduce four-rooms` at small sizes (its orchestration, REPORT.md aside);
- `car/`: `demos car-on-hill --noise 0.1` → phase1 → phase2 → select → extend → evaluate;
- `taxi/`: the README's Taxi example (Minari dataset, two labelled options, state features) imported
  and run through every stage, `evaluate --env Taxi-v4` (the imported tabular domain);
- `gridworld/`: benchmarks/fit_data.py's gridworld `.npz` imported, through extend (tabular, no env);
- `cartpole/`: benchmarks/fit_data.py's CartPole `.npz` imported, through `evaluate --env
  CartPole-v1` (the imported continuous domain).

`compare A B` walks every `.h5` file under A, opens its namesake under B, and compares every group,
dataset (dtype, shape, and values bit for bit: `np.array_equal(..., equal_nan=True)`) and attribute
(JSON strings parsed and compared as objects after dropping the fields in DROPPED), plus every
`.npz`/`.csv` written by `export`. It prints one line a file and exits 1 on any difference
(a missing file counts as one).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# Fields of an attribute's JSON (at any depth) or attributes themselves that must differ between
# two runs of the same computation, and only those. The one such field ocrirl writes is
# `wall_time` (GroupMeta.wall_time, in every group's `meta` attribute: the seconds the stage took,
# a property of the machine and its load; the group digest already leaves it out). ocrirl writes
# no timestamp, host or commit. `program_version` (stages.__version__) is compared: a move of code
# leaves it alone; a release that bumps it needs `--ignore program_version`.
DROPPED = {"wall_time"}


def ocrirl(args: list[str], cwd: Path) -> None:
    """`ocrirl ARGS` in `cwd` (the package the current PYTHONPATH imports), failing loudly."""
    cmd = [sys.executable, "-m", "ocrirl_cli.app", *args]
    result = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(
            f"failed in {cwd}: ocrirl {' '.join(args)}\n{result.stdout[-2000:]}{result.stderr[-2000:]}"
        )


def chain(folder: Path, first: tuple[str, list[str]], steps: list[tuple[str, list[str]]]) -> None:
    """`first` (out name, args) then each step reading the previous step's output."""
    folder.mkdir(parents=True, exist_ok=True)
    out, args = first
    ocrirl([*args, "--out", out, "--force"], folder)
    for name, args in steps:
        ocrirl([*args, "--in", out, "--out", name, "--force"], folder)
        if name.endswith(".h5"):
            out = name


STAGES = ["phase1", "phase2", "select", "extend"]
OUTS = ["phase1.h5", "phase2.h5", "reward.h5", "model.h5"]


def make(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    small = "--jobs 1 --seed 0 --force"
    ocrirl(f"run four-rooms --dir four-rooms --episodes 30 --runs 3 --eval-episodes 40 {small}".split(), out)
    four = out / "four-rooms"
    for method in ("me-irl", "lpal", "cr-irl"):
        ocrirl(["baseline", method, "--in", "demos.h5", "--out", f"{method}.h5", "--force"], four)
    compare = " ".join(f"--compare {m}.h5" for m in ("me-irl", "lpal", "cr-irl"))
    ocrirl(
        f"evaluate --in model.h5 --out cmp.h5 --runs 2 --episodes 30 --jobs 1 {compare} --force".split(), four
    )
    ocrirl(
        f"reproduce four-rooms --dir reproduce-4r --runs 2 --episodes 50 --eval-episodes 30 {small}".split(),
        out,
    )

    stages = [*zip(OUTS, [[s] for s in STAGES], strict=True)]
    car_eval = "evaluate --runs 2 --iterations 4 --samples 800 --grid 2 --jobs 1".split()
    car_demos = "demos car-on-hill --noise 0.1 --episodes 10 --seed 0".split()
    chain(out / "car", ("demos.h5", car_demos), [*stages, ("eval.h5", car_eval)])

    taxi = out / "taxi"
    taxi.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, MINARI_DATASETS_PATH=str(taxi / "minari"))
    recorder = [py, str(ROOT / "docs/examples/taxi.py"), "--episodes", "40", "--noise", "0.1", "--out", "rec"]
    subprocess.run(recorder, cwd=taxi, check=True, capture_output=True, env=env)
    taxi_demos = "demos import rec/datasets/taxi/expert-v0 --state-features rec/features.npy".split()
    taxi_eval = "evaluate --env Taxi-v4 --runs 2 --episodes 40 --jobs 1".split()
    chain(taxi, ("demos.h5", taxi_demos), [*stages, ("reward.npz", ["export"]), ("eval.h5", taxi_eval)])

    cartpole_eval = "evaluate --env CartPole-v1 --runs 2 --iterations 3 --samples 500 --rollouts 2 --jobs 1"
    for kind, steps, data, last in (
        ("gridworld", "400", "g.npz", [("reward.csv", ["export"])]),
        ("cartpole", "600", "c.npz", [("eval.h5", cartpole_eval.split())]),
    ):
        folder = out / kind
        folder.mkdir(parents=True, exist_ok=True)
        recorder = [py, str(ROOT / "benchmarks/fit_data.py"), kind, "--steps", steps, "--out", data]
        subprocess.run(recorder, cwd=folder, check=True, capture_output=True)
        chain(folder, ("demos.h5", ["demos", "import", data]), [*stages, ("reward.npz", ["export"]), *last])
    print(f"made {len(list(out.rglob('*.h5')))} artifacts in {out}")


def strip(value):
    """`value` with the DROPPED fields removed at every depth."""
    if isinstance(value, dict):
        return {k: strip(v) for k, v in value.items() if k not in DROPPED}
    if isinstance(value, list):
        return [strip(v) for v in value]
    return value


def attr_value(v):
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str):
        try:
            return ("json", strip(json.loads(v)))
        except ValueError:
            return ("str", v)
    return ("array", np.asarray(v))


def same(a, b) -> bool:
    if a[0] != b[0]:
        return False
    if a[0] == "array":
        return _arrays_equal(a[1], b[1])
    return a[1] == b[1]


def _arrays_equal(x: np.ndarray, y: np.ndarray) -> bool:
    if x.dtype != y.dtype or x.shape != y.shape:
        return False
    if x.dtype.kind in "fc":
        return bool(np.array_equal(x, y, equal_nan=True))
    return bool(np.array_equal(x, y))


def compare_h5(a: Path, b: Path) -> list[str]:
    import h5py

    diffs: list[str] = []
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        names_a, names_b = [], []
        fa.visit(names_a.append)
        fb.visit(names_b.append)
        if sorted(names_a) != sorted(names_b):
            diffs.append(f"members differ: {sorted(set(names_a) ^ set(names_b))}")
        for name in ["/", *sorted(set(names_a) & set(names_b))]:
            oa, ob = fa[name], fb[name]
            if type(oa) is not type(ob):
                diffs.append(f"{name}: group vs dataset")
                continue
            if isinstance(oa, h5py.Dataset) and not _arrays_equal(
                oa[()] if oa.shape != () else np.asarray(oa[()]),
                ob[()] if ob.shape != () else np.asarray(ob[()]),
            ):
                diffs.append(
                    f"{name}: data differ (dtype {oa.dtype}/{ob.dtype}, shape {oa.shape}/{ob.shape})"
                )
            keys = (set(oa.attrs) | set(ob.attrs)) - DROPPED
            for key in sorted(keys):
                if key not in oa.attrs or key not in ob.attrs:
                    diffs.append(f"{name}@{key}: only in one")
                elif not same(attr_value(oa.attrs[key]), attr_value(ob.attrs[key])):
                    diffs.append(f"{name}@{key}: differ")
                    if key == "meta":
                        diffs.append(f"{name}@meta: {unequal_fields(oa.attrs[key], ob.attrs[key])}")
    return diffs


def unequal_fields(a, b) -> list[str]:
    """The paths of the fields of two JSON attributes that differ (after DROPPED)."""
    out: list[str] = []

    def walk(x, y, path):
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                walk(x.get(k), y.get(k), f"{path}.{k}")
        elif x != y:
            out.append(path)

    walk(attr_value(a)[1], attr_value(b)[1], "")
    return out[:5]


def compare_npz(a: Path, b: Path) -> list[str]:
    with np.load(a, allow_pickle=False) as za, np.load(b, allow_pickle=False) as zb:
        if sorted(za.files) != sorted(zb.files):
            return [f"arrays differ: {sorted(set(za.files) ^ set(zb.files))}"]
        return [f"{k}: differ" for k in za.files if not _arrays_equal(za[k], zb[k])]


SUFFIXES = (".h5", ".npz", ".csv", ".md")


def compare(a: Path, b: Path) -> int:
    files = sorted(
        p.relative_to(a)
        for p in a.rglob("*")
        if p.suffix in SUFFIXES and "minari" not in p.parts and "rec" not in p.parts
    )
    files_b = {
        p.relative_to(b)
        for p in b.rglob("*")
        if p.suffix in SUFFIXES and "minari" not in p.parts and "rec" not in p.parts
    }
    bad = 0
    for rel in files:
        if rel not in files_b:
            diffs = ["missing in B"]
        elif rel.suffix == ".h5":
            diffs = compare_h5(a / rel, b / rel)
        elif rel.suffix == ".npz":
            diffs = compare_npz(a / rel, b / rel)
        else:
            diffs = [] if (a / rel).read_bytes() == (b / rel).read_bytes() else ["bytes differ"]
        bad += bool(diffs)
        print(
            f"{'equal' if not diffs else 'DIFFERENT'}  {rel}"
            + ("" if not diffs else ": " + "; ".join(diffs[:5]))
        )
    for rel in sorted(files_b - set(files)):
        bad += 1
        print(f"DIFFERENT  {rel}: missing in A")
    print(f"{len(set(files) | files_b) - bad} of {len(set(files) | files_b)} files equal")
    return 1 if bad else 0


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="mode", required=True)
    sub.add_parser("make").add_argument("folder", type=Path)
    cmp = sub.add_parser("compare")
    cmp.add_argument("a", type=Path)
    cmp.add_argument("b", type=Path)
    cmp.add_argument("--ignore", action="append", default=[], help="another field to drop (repeatable)")
    args = parser.parse_args()
    if args.mode == "make":
        make(args.folder.resolve())
    else:
        DROPPED.update(args.ignore)
        sys.exit(compare(args.a, args.b))


if __name__ == "__main__":
    main()
