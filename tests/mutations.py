"""Mutations of valid artifacts for the fuzz suite (tests/cli/test_fuzz.py) and the mutation count
script (benchmarks/fuzz_artifacts.py): each applies one change to a copy of a file, the kind a
disk, a transfer or a hand with h5py makes, and says what it did.

A mutated file is fed to the stage that reads it. The property: the stage ends with a one-line
error (exit 1 or 2) and writes nothing, or it succeeds and its new group equals the unmutated
run's — never a traceback (exit 3 or an exception), a crash or a hang.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

KINDS = (
    "bit_flip",
    "set_value",
    "delete_dataset",
    "change_dtype",
    "truncate",
    "delete_attribute",
    "edit_meta",
    "raw_bytes",
)
VALUES = (-1, 0, 1, 5, 7, 10**6, 10**9, -(10**9), np.nan, np.inf, 1e300, 0.5)


def _datasets(f: h5py.File) -> list[str]:
    found: list[str] = []
    f.visititems(lambda key, obj: found.append(key) if isinstance(obj, h5py.Dataset) else None)
    return sorted(found)


def _replace(f: h5py.File, key: str, data: np.ndarray) -> None:
    del f[key]
    f[key] = data


def mutate(path: Path, kind: str, rng: np.random.Generator) -> str:
    """Apply one mutation of `kind` to the file at `path` in place; returns a description."""
    if kind == "raw_bytes":
        raw = bytearray(path.read_bytes())
        at = rng.integers(len(raw), size=int(rng.integers(1, 9)))
        for i in at:
            raw[i] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(raw))
        return f"raw bytes flipped at {sorted(at.tolist())}"
    with h5py.File(path, "r+") as f:
        keys = _datasets(f)
        key = keys[int(rng.integers(len(keys)))]
        data = f[key][()]
        if kind == "bit_flip" and data.size:
            flat = np.array(data).reshape(-1).view(np.uint8).copy()
            i = int(rng.integers(flat.size))
            flat[i] ^= np.uint8(1 << int(rng.integers(8)))
            _replace(f, key, flat.view(data.dtype).reshape(data.shape))
            return f"bit flip in {key}"
        if kind == "set_value" and data.size:
            value = VALUES[int(rng.integers(len(VALUES)))]
            out = np.array(
                data, dtype=float if isinstance(value, float) and data.dtype.kind in "iub" else data.dtype
            )
            with np.errstate(invalid="ignore", over="ignore"):
                try:
                    out.reshape(-1)[int(rng.integers(out.size))] = value
                except (OverflowError, ValueError):
                    return "no change"
            _replace(f, key, out)
            return f"{key} entry set to {value}"
        if kind == "delete_dataset":
            del f[key]
            return f"{key} deleted"
        if kind == "change_dtype":
            target = {"f": np.int32, "i": np.float32, "u": np.float64, "b": np.int8}.get(
                data.dtype.kind, np.float64
            )
            with np.errstate(invalid="ignore", over="ignore"):
                _replace(f, key, np.asarray(data).astype(target))
            return f"{key} cast to {np.dtype(target)}"
        if kind == "truncate" and np.ndim(data) and len(data) > 1:
            _replace(f, key, data[: int(rng.integers(len(data)))])
            return f"{key} truncated"
        groups = [name for name in f if isinstance(f[name], h5py.Group)]
        group = f[groups[int(rng.integers(len(groups)))]] if groups else f
        if kind == "delete_attribute":
            names = sorted(group.attrs) + sorted(f.attrs)
            name = names[int(rng.integers(len(names)))]
            where = group if name in group.attrs else f
            del where.attrs[name]
            return f"attribute {name} of {where.name} deleted"
        if kind == "edit_meta" and "meta" in group.attrs:
            meta = json.loads(group.attrs["meta"])
            section = meta if rng.random() < 0.3 else meta.get("params", meta)
            if section:
                name = sorted(section)[int(rng.integers(len(section)))]
                choice = int(rng.integers(3))
                if choice == 0:
                    del section[name]
                else:
                    section[name] = (
                        [None, "x", -1, 1e9][int(rng.integers(4))] if choice == 1 else [section[name]]
                    )
                group.attrs["meta"] = json.dumps(meta)
                return f"meta of {group.name}: {name} edited"
    return "no change"
