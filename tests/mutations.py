"""Mutations of valid artifacts for the fuzz suite (tests/fuzz/test_fuzz.py) and the mutation count
script (benchmarks/fuzz_artifacts.py): each applies one change to a copy of a file, the kind a
disk, a transfer or a hand with h5py makes, and says what it did.

A mutated file is fed to the stage that reads it. The property: the stage ends with a one-line
error (exit 1 or 2) and writes nothing, or it succeeds and its new group equals the unmutated
run's — never a traceback (exit 3 or an exception), a crash or a hang.

`mutate_npz` and `mutate_minari` do the same to the demonstrations `ocrirl demos import` reads
(IMPORT_KINDS: dropped arrays, dtypes, NaN/inf, negative and huge values, empty arrays and
episodes, scalars, reshapes, truncations, strings, edited spaces, raw byte flips); there the
property is a one-line error with nothing written, or an import.
"""

from __future__ import annotations

import json
import warnings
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


# --- imported demonstrations: an .npz of arrays, or a Minari dataset folder --------------------------

IMPORT_KINDS = (
    "drop",
    "change_dtype",
    "set_value",
    "empty",
    "scalar",
    "reshape",
    "truncate",
    "strings",
    "empty_episode",
    "space",
    "raw_bytes",
)
IMPORT_VALUES = (-1, -(2**63), 2**63 - 1, 10**12, 10**6, 17, np.nan, np.inf, -np.inf, 0.5, 1e300)
DTYPES = (np.float64, np.float32, np.int8, np.uint64, np.int64, np.bool_, np.complex128, "U3", "S2")


def changed_array(data: np.ndarray, kind: str, rng: np.random.Generator) -> np.ndarray | None:
    """One array `data` changed by `kind` (one of IMPORT_KINDS that acts on an array), or None
    when the kind does not apply to it (an empty array has no entry to set)."""
    data = np.asarray(data)
    if kind == "change_dtype":
        with np.errstate(invalid="ignore", over="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # casts of NaN or complex numbers
            return data.astype(DTYPES[int(rng.integers(len(DTYPES)))])
    if kind == "set_value" and data.size:
        value = IMPORT_VALUES[int(rng.integers(len(IMPORT_VALUES)))]
        kind_of = data.dtype.kind
        if isinstance(value, float) and kind_of in "iub" or abs(value) >= 2**62 and kind_of in "iu":
            dtype = float if isinstance(value, float) else (np.uint64 if value > 0 else np.int64)
            out = data.astype(dtype)
        else:
            out = data.copy()
        with np.errstate(invalid="ignore", over="ignore"):
            try:
                out.reshape(-1)[int(rng.integers(out.size))] = value
            except (OverflowError, ValueError):
                return None
        return out
    if kind == "empty":
        return data[:0] if data.ndim else np.zeros(0, data.dtype)
    if kind == "scalar":
        return np.asarray(data.reshape(-1)[0] if data.size else 0)
    if kind == "reshape" and data.size:
        return data.reshape(-1, 1) if data.ndim == 1 else data.reshape(-1)
    if kind == "truncate" and data.ndim and len(data) > 1:
        return data[: int(rng.integers(1, len(data)))]
    if kind == "strings":
        return np.array([str(x) for x in data.reshape(-1)] or ["x"])
    return None


def _flip_bytes(path: Path, rng: np.random.Generator) -> str:
    raw = bytearray(path.read_bytes())
    at = rng.integers(len(raw), size=int(rng.integers(1, 9)))
    for i in at:
        raw[i] ^= 1 << int(rng.integers(8))
    path.write_bytes(bytes(raw))
    return f"raw bytes of {path.name} flipped at {sorted(at.tolist())}"


def mutate_npz(path: Path, kind: str, rng: np.random.Generator) -> str:
    """Apply one mutation of `kind` (IMPORT_KINDS) to the .npz at `path` in place; returns a
    description, or "no change" when the kind does not apply to the array drawn."""
    if kind == "raw_bytes":
        return _flip_bytes(path, rng)
    if kind == "space":
        return "no change"  # an .npz has no spaces; its n_states and n_actions are set_value's
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    key = sorted(arrays)[int(rng.integers(len(arrays)))]
    if kind == "drop":
        del arrays[key]
        what = f"{key} dropped"
    elif kind == "empty_episode":
        offsets = arrays["offsets"]
        i = int(rng.integers(len(offsets)))
        arrays["offsets"] = np.insert(offsets, i, offsets[i])
        what = f"offsets {offsets[i]} repeated (an empty episode)"
    else:
        new = changed_array(arrays[key], kind, rng)
        if new is None:
            return "no change"
        arrays[key] = new
        what = f"{key}: {kind} -> {new.dtype} {new.shape}"
    np.savez(path, **arrays)
    return what


EPISODE_ARRAYS = ("actions", "observations", "rewards", "terminations", "truncations")


def mutate_minari(folder: Path, kind: str, rng: np.random.Generator) -> str:
    """Apply one mutation of `kind` (IMPORT_KINDS) to the Minari dataset `folder` (holding
    data/main_data.hdf5 and data/metadata.json) in place; returns a description, or "no change"."""
    data = folder / "data" / "main_data.hdf5"
    meta = folder / "data" / "metadata.json"
    if kind == "raw_bytes":
        return _flip_bytes(data if rng.random() < 0.8 else meta, rng)
    if kind == "space":  # the metadata's observation or action space edited
        description = json.loads(meta.read_text())
        name = ("observation_space", "action_space")[int(rng.integers(2))]
        space = json.loads(description[name])
        field, value = [("n", 0), ("n", 1), ("n", -3), ("n", 10**12), ("start", 1), ("type", "Box")][
            int(rng.integers(6))
        ]
        space[field] = value
        description[name] = json.dumps(space)
        meta.write_text(json.dumps(description))
        return f"{name} {field} set to {value}"
    with h5py.File(data, "r+") as f:
        episodes = sorted(f, key=lambda name: int(name.split("_")[-1]))
        episode = f[episodes[int(rng.integers(len(episodes)))]]
        if kind == "empty_episode":  # no step: one observation, no action
            for name in EPISODE_ARRAYS:
                _replace(episode, name, episode[name][: 1 if name == "observations" else 0])
            for name in list(episode.get("infos", {})):
                _replace(episode["infos"], name, episode["infos"][name][:1])
            episode.attrs["total_steps"] = 0
            return f"{episode.name} emptied"
        keys = _datasets(episode)
        if kind == "drop":
            if rng.random() < 0.2:
                del f[episode.name]
                if rng.random() < 0.5:  # the metadata left saying there are more
                    return f"{episode.name} deleted"
                description = json.loads(meta.read_text())
                description["total_episodes"] = len(episodes) - 1
                meta.write_text(json.dumps(description))
                return f"{episode.name} deleted, total_episodes lowered"
            key = keys[int(rng.integers(len(keys)))]
            del episode[key]
            return f"{episode.name}/{key} deleted"
        key = keys[int(rng.integers(len(keys)))]
        new = changed_array(episode[key][()], kind, rng)
        if new is None:
            return "no change"
        if new.dtype.kind == "U":
            new = new.astype("S")  # HDF5 stores bytes, not numpy's unicode
        _replace(episode, key, new)
        return f"{episode.name}/{key}: {kind} -> {new.dtype} {new.shape}"
