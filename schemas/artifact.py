"""Validated reading and atomic writing of ocrirl artifacts (SPEC section 1).

An artifact is an HDF5 file with root attributes `schema = "ocrirl"` and `schema_version`, and one
group per stage that has run. In memory it is an `Artifact`: an ordered mapping from stage name to
`Group` (its `GroupMeta` and a flat mapping of numpy arrays keyed by their path inside the group,
e.g. "expert/theta"). Reading validates everything a stage relies on before any computation:
root attributes, each group's metadata and parameters, dataset dtype, shape and finiteness.
Writing goes to a temporary file in the target folder that is renamed into place only when
complete; `-` means standard input / standard output.

A group read from a file holds its datasets in the open file (`StoredArrays`) and reads each one
into memory when a stage first asks for it: the checks stream through the data in slabs, and each
group's digest is stored with it when written, so a stage holds only the arrays it uses (at 10^5
car points select had read, checked and hashed 750 MB of upstream arrays, the Phase-1 row space
among them, that it never uses). When a stage passes on every group of its input file unchanged,
its output is that file copied by the operating system with the new group added
(`_passed_on_file`); otherwise the groups it passes on are copied slab by slab.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path

import h5py
import numpy as np
from pydantic import ValidationError

from schemas.models import (
    META,
    NEEDS,
    OPTIONAL_DATASETS,
    TABULAR_DOMAINS,
    DatasetSpec,
    GroupMeta,
    dataset_specs,
)
from stages.common.errors import UserError

SCHEMA = "ocrirl"
DIGEST_SCHEME = 2  # group digests hash content and parameters, not the wall time (`group_digest`)
SCHEMA_VERSION = 1
STAGES = ("demos", "phase1", "phase2", "select", "extend", "evaluate")
COMPRESS_ABOVE = 4096  # elements; larger float arrays are stored with gzip (level 1) + shuffle,
COMPRESS_BELOW = 4_000_000  # up to this size: dense bases and feature tables beyond it hardly
# compress (to 0.9 of their size) and gzip would cost about 4 s per 200 MB


SLAB_BYTES = 64 * 2**20  # datasets are checked, hashed and copied in slabs of about this size


class ArtifactError(UserError):
    """A file that is not an ocrirl artifact this stage can use."""


class StoredArrays(Mapping):
    """The datasets of one group of an open HDF5 file as a read-only mapping key -> array: each
    dataset is read into memory on first access and kept; one not read yet is `unread(key)`."""

    def __init__(self, datasets: dict[str, h5py.Dataset]) -> None:
        self._datasets = datasets
        self._loaded: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._loaded:
            self._loaded[key] = read_stored(self._datasets[key], ())
        return self._loaded[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._datasets)

    def __len__(self) -> int:
        return len(self._datasets)

    def __contains__(self, key: object) -> bool:
        return key in self._datasets

    def unread(self, key: str) -> h5py.Dataset | None:
        """The dataset itself while it has not been read, else None."""
        return None if key in self._loaded else self._datasets[key]

    def __reduce__(self):  # to another process (evaluate --jobs) as a plain dict
        return (dict, (dict(self.items()),))


# what h5py raises for a file whose bytes were damaged after its header was read
CORRUPT = (OSError, RuntimeError, KeyError, ValueError, TypeError)


def read_stored(ds: h5py.Dataset, selection) -> np.ndarray:
    """ds[selection], with a damaged file's h5py error turned into a one-line ArtifactError."""
    try:
        return ds[selection]
    except CORRUPT as exc:
        raise ArtifactError(
            f"'{ds.file.filename}' {ds.name} could not be read (truncated or corrupt?): {_first_line(exc)}"
        ) from exc


def unread_dataset(arrays: Mapping, key: str) -> h5py.Dataset | None:
    """The stored dataset behind arrays[key] if it has not been read into memory, else None."""
    return arrays.unread(key) if isinstance(arrays, StoredArrays) else None


def backing(arrays: Mapping, key: str) -> h5py.Dataset | np.ndarray:
    """arrays[key] as it stands: the unread stored dataset, else the array in memory (both have
    dtype, shape and slicing)."""
    ds = unread_dataset(arrays, key)
    return ds if ds is not None else np.asarray(arrays[key])


def dtype_and_shape(arrays: Mapping, key: str) -> tuple[np.dtype, tuple[int, ...]]:
    """dtype and shape of arrays[key] without reading a stored dataset."""
    arr = backing(arrays, key)
    return arr.dtype, tuple(arr.shape)


def slabs(shape: tuple[int, ...], itemsize: int) -> Iterator[slice]:
    """Slices of the first axis covering an array of `shape` in pieces of about SLAB_BYTES."""
    if not shape:
        yield slice(None)
        return
    row = max(itemsize * int(np.prod(shape[1:], dtype=np.int64)), 1)
    step = max(SLAB_BYTES // row, 1)
    for start in range(0, max(shape[0], 1), step):
        yield slice(start, start + step)


def array_slabs(arrays: Mapping, key: str) -> Iterator[np.ndarray]:
    """arrays[key] as C-contiguous slabs of its first axis (read from the file one at a time when
    it is an unread stored dataset): their bytes in order are the array's C-order bytes."""
    arr = backing(arrays, key)
    stored = isinstance(arr, h5py.Dataset)
    if not arr.shape:
        yield np.asarray(read_stored(arr, ()) if stored else arr[()])
        return
    for sl in slabs(tuple(arr.shape), arr.dtype.itemsize):
        yield np.ascontiguousarray(read_stored(arr, sl) if stored else arr[sl])


def array_value(arrays: Mapping, key: str) -> np.ndarray:
    """arrays[key] in memory, without keeping an unread stored dataset in its mapping's cache."""
    arr = backing(arrays, key)
    return arr if isinstance(arr, np.ndarray) else read_stored(arr, ())


@dataclass(frozen=True)
class Group:
    meta: GroupMeta
    arrays: Mapping[str, np.ndarray]
    stored_digest: str | None = None  # the digest written with the group, when read from a file
    # the digest's scheme: DIGEST_SCHEME (content only), or None for files written before it,
    # whose digests also hashed the wall time and are neither verified nor passed on
    stored_scheme: int | None = None
    origin: h5py.Group | None = field(default=None, compare=False, repr=False)  # the group read
    # the digest of the content as read (`group_digest`, in the pass that checked it): verifying
    # the stored digest then costs no second read of the file
    content_digest: str | None = field(default=None, compare=False, repr=False)

    @property
    def params(self) -> dict:
        """The stage's parameters as a plain dict."""
        p = self.meta.params
        return p.model_dump() if hasattr(p, "model_dump") else dict(p)

    @property
    def info(self) -> dict:
        return self.meta.info

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]


@dataclass
class Artifact:
    groups: dict[str, Group] = field(default_factory=dict)
    source: str = "<memory>"

    def __getitem__(self, stage: str) -> Group:
        return self.groups[stage]

    def __contains__(self, stage: str) -> bool:
        return stage in self.groups

    def digest(self, stage: str) -> str:
        group = self.groups[stage]
        return group.stored_digest if group.stored_scheme == DIGEST_SCHEME else group_digest(group)

    def upstream_digests(self, stage: str) -> dict[str, str]:
        """Digests of the upstream groups the stage used (those of NEEDS[stage] it holds)."""
        return {name: self.digest(name) for name in NEEDS[stage] if name in self.groups}

    def with_group(self, stage: str, group: Group) -> Artifact:
        """A new artifact holding the upstream groups of `stage` and `group`; downstream groups
        (stale once `stage` reruns) are dropped."""
        keep = STAGES[: STAGES.index(stage)]
        groups = {name: g for name, g in self.groups.items() if name in keep}
        groups[stage] = group
        return Artifact(groups=groups, source=self.source)


class BackgroundHash:
    """SHA-256 fed in order by the calling thread and computed in a second one (hashlib releases
    the GIL), so that hashing a slab overlaps reading, checking or writing the next one; one
    update in flight at a time, so order is kept and at most two slabs are held. Use as a
    context manager; `hexdigest` once fed."""

    def __init__(self, first: bytes) -> None:
        self._h = hashlib.sha256(first)
        self._pool = ThreadPoolExecutor(1)
        self._pending: Future | None = None

    def update(self, data: bytes | memoryview) -> None:
        self.wait()
        self._pending = self._pool.submit(self._h.update, data)

    def update_array(self, arr: np.ndarray) -> None:
        """The array's C-order bytes (a C-contiguous slab, or a whole small array)."""
        self.update(arr.tobytes() if arr.ndim == 0 else np.ascontiguousarray(arr).data)

    def wait(self) -> None:
        if self._pending is not None:
            self._pending.result()
            self._pending = None

    def hexdigest(self) -> str:
        self.wait()
        return self._h.hexdigest()

    def __enter__(self) -> BackgroundHash:
        return self

    def __exit__(self, *exc) -> None:
        self._pool.shutdown(wait=True)


def digest_start(group: Group) -> bytes:
    """What a group's digest hashes first: its metadata JSON without the wall time."""
    return group.meta.model_dump_json(exclude={"wall_time"}).encode()


def digest_header(key: str, dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    """What a group's digest hashes before a dataset's bytes: its name, dtype and shape."""
    return f"{key}|{dtype.str}|{shape}".encode()


def group_digest(group: Group, *, finite: frozenset[str] = frozenset(), where: str = "") -> str:
    """SHA-256 over the group's metadata JSON without the wall time (stage, version, parameters,
    upstream digests, seed, info) and every dataset's name, dtype, shape and C-order bytes
    (hashed slab by slab: no copy of a whole array). Identical runs give identical digests.
    The float datasets named in `finite` are checked finite in the same pass (reading a group
    reads each slab from the file once for both): the first that is not raises the
    ArtifactError of `check_finite`. Each slab is hashed while the next one is read and checked
    (`BackgroundHash`): the hash, about 0.9 GB/s here, bounds the pass instead of adding to it."""
    with BackgroundHash(digest_start(group)) as h:
        for key in sorted(group.arrays):
            dtype, shape = dtype_and_shape(group.arrays, key)
            h.update(digest_header(key, dtype, shape))
            check = key in finite and dtype.kind == "f"
            for slab in array_slabs(group.arrays, key):
                if check and not np.isfinite(slab).all():
                    raise not_finite(f"{where}/{key}")
                h.update_array(slab)
        return h.hexdigest()


def not_finite(where: str) -> ArtifactError:
    return ArtifactError(f"{where} holds NaN or Inf; the file is corrupt or was edited")


def check_finite(group: Group, keys: frozenset[str], where: str) -> None:
    """Raise an ArtifactError naming the first of the float datasets `keys` (in sorted order)
    that holds NaN or Inf."""
    for key in sorted(keys):
        if dtype_and_shape(group.arrays, key)[0].kind == "f" and not all(
            np.isfinite(s).all() for s in array_slabs(group.arrays, key)
        ):
            raise not_finite(f"{where}/{key}")


# --- reading ---------------------------------------------------------------------------------------


def read_artifact(source: str | Path, *, needs: tuple[str, ...] = (), stage: str = "") -> Artifact:
    """Read and validate an artifact; `source` is a path or "-" for standard input.

    `needs` lists the groups the calling stage requires; a missing one is an error that names the
    stage to run first.
    """
    name = str(source)
    if name == "-":
        data = sys.stdin.buffer.read()
        if not data:
            raise ArtifactError("standard input is empty: pipe an artifact into --in -")
        handle: io.BytesIO | str = io.BytesIO(data)
        if not data.startswith(b"\x89HDF\r\n\x1a\n"):
            raise ArtifactError("standard input is not an HDF5 file: pipe an ocrirl artifact")
    else:
        path = Path(name)
        if not path.exists():
            raise ArtifactError(f"input file '{name}' does not exist")
        if path.is_dir():
            raise ArtifactError(f"input '{name}' is a folder, not an artifact file")
        if not h5py.is_hdf5(path):
            raise ArtifactError(
                f"'{name}' is not an HDF5 file: ocrirl artifacts are written by `ocrirl demos` "
                "and the stages after it"
            )
        handle = str(path)
    f = None
    try:  # the file stays open (read-only) for the datasets the stage reads later
        f = h5py.File(handle, "r")
        artifact = _read_open_file(f, name)
    except ArtifactError:
        if f is not None:
            f.close()
        raise
    except CORRUPT as exc:
        if f is not None:
            f.close()
        raise ArtifactError(
            f"'{name}' could not be read as HDF5 (truncated or corrupt?): {_first_line(exc)}"
        ) from exc
    for group in needs:
        if group not in artifact:
            have = ", ".join(f"/{g}" for g in artifact.groups) or "no stage groups"
            raise ArtifactError(
                f"'{name}' holds {have}; {stage or 'this stage'} needs /{group}: "
                f"run `ocrirl {group}` on it first"
            )
    verify_digests(artifact, needs)
    return artifact


def verify_digests(artifact: Artifact, names: tuple[str, ...] | None = None) -> None:
    """Check that the groups `names` (default: all) hold what was written: each group's content
    against its stored digest, and each group's upstream links against the content of the groups
    it was computed from. Groups written before content digests (no digest_scheme) are skipped.
    A mismatch is a one-line ArtifactError that names what changed."""
    names = tuple(artifact.groups) if names is None else names
    actual: dict[str, str] = {}

    def content(stage: str) -> str:
        if stage not in actual:
            group = artifact.groups[stage]
            actual[stage] = group.content_digest or group_digest(group)
        return actual[stage]

    where = f"'{artifact.source}'" if artifact.source else "the artifact"
    for stage in names:
        group = artifact.groups.get(stage)
        if group is None or group.stored_scheme != DIGEST_SCHEME:
            continue
        if content(stage) != group.stored_digest:
            raise ArtifactError(
                f"{where} /{stage} was changed after it was written (its content no longer matches "
                "its digest): regenerate it with its stage"
            )
        for up, digest in group.meta.upstream.items():
            if up in artifact.groups and content(up) != digest:
                raise ArtifactError(
                    f"{where} /{up} changed after /{stage} was computed from it: rerun the stages "
                    f"from {up} on"
                )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _read_open_file(f: h5py.File, name: str) -> Artifact:
    schema = f.attrs.get("schema")
    if isinstance(schema, bytes):
        schema = schema.decode()
    if schema != SCHEMA:
        raise ArtifactError(f"'{name}' is HDF5 but not an ocrirl artifact (root attribute schema)")
    version = f.attrs.get("schema_version")
    exact = isinstance(version, int | np.integer) and not isinstance(version, bool | np.bool_)
    if not exact or int(version) != SCHEMA_VERSION:
        raise ArtifactError(
            f"'{name}' has schema_version {version}, this ocrirl reads {SCHEMA_VERSION}: "
            "regenerate it with this version's `ocrirl demos`"
        )
    unknown = [key for key in f.keys() if key not in STAGES]
    if unknown:
        raise ArtifactError(f"'{name}' holds unknown groups {unknown}; expected some of {STAGES}")
    groups: dict[str, Group] = {}
    domain = ""
    for stage in STAGES:
        if stage not in f:
            continue
        if stage != "demos" and not domain:
            raise ArtifactError(f"'{name}' holds /{stage} but no /demos: it was not written by ocrirl")
        groups[stage] = _read_group(f[stage], stage, name, domain)
        if stage == "demos":
            domain = groups[stage].params["domain"]
    return Artifact(groups=groups, source=name)


def _read_group(g: h5py.Group, stage: str, name: str, domain: str) -> Group:
    where = f"'{name}' /{stage}"
    raw = g.attrs.get("meta")
    if raw is None:
        raise ArtifactError(f"{where} has no meta attribute")
    try:
        meta = META[stage].model_validate_json(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(x) for x in first["loc"])
        raise ArtifactError(f"{where} metadata is invalid at '{loc}': {first['msg']}") from exc
    if meta.stage != stage:
        raise ArtifactError(f"{where} says it was written by stage '{meta.stage}'")
    datasets: dict[str, h5py.Dataset] = {}
    g.visititems(lambda key, obj: datasets.__setitem__(key, obj) if isinstance(obj, h5py.Dataset) else None)
    stored = g.attrs.get("digest")
    stored = stored.decode() if isinstance(stored, bytes) else stored
    scheme = g.attrs.get("digest_scheme")
    scheme = int(scheme) if isinstance(scheme, int | np.integer) else None
    group = Group(
        meta=meta, arrays=StoredArrays(datasets), stored_digest=stored, stored_scheme=scheme, origin=g
    )
    finite = validate_datasets(group, stage, where, domain or group.params.get("domain", ""), scan=False)
    if scheme == DIGEST_SCHEME:  # one pass over the file: finiteness and the content's digest
        group = replace(group, content_digest=group_digest(group, finite=finite, where=where))
    else:
        check_finite(group, finite, where)
    if stage == "demos":
        validate_demos_content(group, where)
    return group


def validate_demos_content(group: Group, where: str) -> None:
    """Check that /demos's values lie in the domain (shapes and dtypes are checked already):
    offsets start at 0, increase and end at the number of steps; options, states and actions are
    indices of the domain (four rooms: K, S and A from expert/theta's shape (K, S, A)) or its
    admissible actions (car); each trajectory starts with a (re)chosen option, b_0 = 1. Names the
    dataset and its first bad entry."""
    _, theta_shape = dtype_and_shape(group.arrays, "expert/theta")  # (K, S, A) or (K, f)
    n_options = int(theta_shape[0])
    tabular = group.params.get("domain") in TABULAR_DOMAINS
    offsets = np.asarray(group["offsets"])
    steps = len(group["option"])
    if len(offsets) < 2 or offsets[0] != 0 or offsets[-1] != steps:
        raise ArtifactError(
            f"{where}/offsets must run from 0 to the number of steps ({steps}), got "
            f"{offsets[:1].tolist()} ... {offsets[-1:].tolist()}"
        )
    _first_bad(
        where, "offsets", np.diff(offsets) <= 0, offsets[1:], "offsets must increase (no empty trajectory)", 1
    )
    _first_bad(
        where,
        "option",
        ~_in_range(group["option"], n_options),
        group["option"],
        f"options are 0..{n_options - 1}",
    )
    if tabular:
        S, A = int(theta_shape[1]), int(theta_shape[2])
        for key, size, what in (
            ("state", S, "states"),
            ("final_state", S, "states"),
            ("action", A, "actions"),
        ):
            _first_bad(where, key, ~_in_range(group[key], size), group[key], f"{what} are 0..{size - 1}")
    else:
        actions = np.asarray(group.info.get("domain", {}).get("actions", [-4.0, 4.0]), float)
        taken = np.asarray(group["action"])
        _first_bad(where, "action", ~np.isin(taken, actions), taken, f"the actions are {actions.tolist()}")
    first = np.asarray(group["termination"])[offsets[:-1]]
    if not first.all():
        tau = int(np.flatnonzero(~first)[0])
        raise ArtifactError(
            f"{where}/termination entry {int(offsets[tau])} (the first step of trajectory {tau}) is 0: "
            "b_0 = 1, every trajectory starts by choosing an option"
        )


def _in_range(values, size: int) -> np.ndarray:
    values = np.asarray(values)
    return (values >= 0) & (values < size)


def _first_bad(where: str, key: str, bad: np.ndarray, values, rule: str, shift: int = 0) -> None:
    """Raise naming entry i + shift of `key` (value values[i]) at the first True of bad."""
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ArtifactError(f"{where}/{key} entry {i + shift} is {np.asarray(values)[i].item()}: {rule}")


def validate_datasets(
    group: Group, stage: str, where: str, domain: str, *, scan: bool = True
) -> frozenset[str]:
    """Check every dataset the stage and domain require (for the path and projection the group's
    info records): present, dtype kind, consistent shape, and, with `scan`, finite. Returns the
    datasets that must be finite (for a caller that checks them in its own pass over the data)."""
    bound: dict[str, int] = {}
    finite: set[str] = set()
    path, projection = group.info.get("path", "dense"), group.info.get("projection")
    for key, spec in dataset_specs(stage, domain, path, projection).items():
        if key not in group.arrays:
            raise ArtifactError(f"{where} lacks dataset '{key}'")
        _check_dataset(group.arrays, key, spec, bound, f"{where}/{key}")
        if spec.finite:
            finite.add(key)
    for key, spec in OPTIONAL_DATASETS.get((stage, domain), {}).items():
        if key in group.arrays:
            _check_dataset(group.arrays, key, spec, bound, f"{where}/{key}")
            if spec.finite:
                finite.add(key)
    if scan:
        check_finite(group, frozenset(finite), where)
    return frozenset(finite)


def _check_dataset(arrays: Mapping, key: str, spec: DatasetSpec, bound: dict[str, int], where: str) -> None:
    dtype, arr_shape = dtype_and_shape(arrays, key)
    ndim = len(arr_shape)
    if dtype.kind not in spec.kinds:
        raise ArtifactError(f"{where} has dtype {dtype}, expected kind '{spec.kinds}'")
    shape = spec.shape
    if shape and shape[-1] is Ellipsis:
        shape = shape[:-1]
        if ndim < len(shape):
            raise ArtifactError(f"{where} has {ndim} dimensions, expected at least {len(shape)}")
    elif ndim != len(shape):
        raise ArtifactError(f"{where} has {ndim} dimensions, expected {len(shape)}")
    for axis, (size, want) in enumerate(zip(arr_shape, shape, strict=False)):
        if want is None:
            continue
        if isinstance(want, int):
            if size != want:
                raise ArtifactError(f"{where} axis {axis} has size {size}, expected {want}")
            continue
        if bound.setdefault(want, size) != size:
            raise ArtifactError(
                f"{where} axis {axis} has size {size}, but '{want}' is {bound[want]} elsewhere"
            )


# --- writing ---------------------------------------------------------------------------------------


def check_output(target: str | Path, *, force: bool) -> None:
    """Refuse, before any work, an output that exists without `--force` or cannot be written."""
    name = str(target)
    if name == "-":
        if sys.stdout.isatty():
            raise ArtifactError(
                "refusing to write binary HDF5 to a terminal: redirect --out - or name a file"
            )
        return
    path = Path(name)
    if path.is_dir():
        raise ArtifactError(f"output '{name}' is a folder; name a file")
    if path.exists() and not force:
        raise ArtifactError(f"output '{name}' exists; pass --force to overwrite it")
    if not path.parent.exists():
        raise ArtifactError(f"output folder '{path.parent}' does not exist")
    try:  # probe: the temporary file a write needs, in the target's folder
        os.unlink(temporary_beside(path))
    except OSError as exc:
        raise ArtifactError(f"output folder '{path.parent}' is not writable: {exc.strerror}") from None
    if path.exists() and not os.access(path, os.W_OK):
        raise ArtifactError(f"output '{name}' exists and is not writable")


def temporary_beside(target: Path) -> str:
    """A new empty file `.NAME.PID.*.tmp` in the target's folder (the name `remove_leftovers`
    reads the writer's pid from); returns its path."""
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    return tmp


def remove_leftovers(target: Path) -> list[Path]:
    """Remove the temporary files of earlier writes to `target` whose process is gone (killed
    with SIGKILL mid-write): `.NAME.PID.*.tmp` in the target's folder. Returns what it removed."""
    removed = []
    for tmp in target.parent.glob(f".{target.name}.*.tmp"):
        pid = tmp.name[len(target.name) + 2 :].split(".")[0]
        if not pid.isdigit() or _alive(int(pid)):
            continue
        tmp.unlink(missing_ok=True)
        removed.append(tmp)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:  # someone else's live process
        pass
    return True


@contextmanager
def atomic_path(target: str | Path) -> Iterator[str]:
    """Yield a temporary path in the target's folder; on success it gets the usual permissions
    (0666 less the umask) and is renamed onto the target, on any error it is removed."""
    path = Path(target)
    remove_leftovers(path)
    tmp = temporary_beside(path)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_artifact(artifact: Artifact, target: str | Path, *, force: bool = False) -> None:
    """Write atomically: a temporary file in the target folder, renamed when complete."""
    check_output(target, force=force)
    name = str(target)
    if name == "-":
        buffer = io.BytesIO()
        with h5py.File(buffer, "w") as f:
            _write_open_file(f, artifact)
        sys.stdout.buffer.write(buffer.getvalue())
        sys.stdout.buffer.flush()
        return
    source = _passed_on_file(artifact)
    with atomic_path(name) as tmp:
        if source is None:
            with h5py.File(tmp, "w") as f:
                _write_open_file(f, artifact)
            return
        shutil.copyfile(source.filename, tmp)
        with h5py.File(tmp, "r+") as f:
            _write_open_file(f, artifact, skip=tuple(stage for stage in STAGES if stage in source))


def _passed_on_file(artifact: Artifact) -> h5py.File | None:
    """The file the artifact was read from when every stage group of that file is passed on
    unchanged (read from it) and the artifact's other groups are new: the output is then that
    file, copied by the operating system, with the new groups added (no read and rewrite of the
    upstream arrays: at 10^5 car points select passed on 0.4 GB). None otherwise (standard
    input, an artifact built in memory, downstream groups dropped by a rerun)."""
    first = next(iter(artifact.groups.values()), None)
    if first is None or first.origin is None or not first.origin.file.id.valid:
        return None
    f = first.origin.file
    try:
        if artifact.source == "-" or not os.path.samefile(f.filename, artifact.source):
            return None
    except OSError:
        return None
    passed = [name for name, group in artifact.groups.items() if group.origin is not None]
    if any(artifact.groups[name].origin.file != f for name in passed):
        return None
    if passed != [stage for stage in STAGES if stage in f] or list(artifact.groups)[: len(passed)] != passed:
        return None
    return f


def _write_open_file(f: h5py.File, artifact: Artifact, skip: tuple[str, ...] = ()) -> None:
    """Write the artifact's groups to a new file, or to a copy of its source that already holds
    the groups in `skip`."""
    f.attrs["schema"] = SCHEMA
    f.attrs["schema_version"] = SCHEMA_VERSION
    for stage in STAGES:
        if stage not in artifact.groups or stage in skip:
            continue
        group = artifact.groups[stage]
        g = f.create_group(stage)
        g.attrs["meta"] = group.meta.model_dump_json()
        g.attrs["stage"] = stage
        g.attrs["program_version"] = group.meta.program_version
        stored = group.stored_digest if group.stored_scheme == DIGEST_SCHEME else None
        # a group without a current digest is hashed in the pass that writes it (sorted keys, as
        # `group_digest` hashes them)
        with nullcontext() if stored else BackgroundHash(digest_start(group)) as h:
            for key in sorted(group.arrays):
                _write_dataset(g, key, group.arrays, h)
            g.attrs["digest"] = stored or h.hexdigest()
        g.attrs["digest_scheme"] = DIGEST_SCHEME


def _write_dataset(g: h5py.Group, key: str, arrays: Mapping, digest: BackgroundHash | None = None) -> None:
    """One dataset: small float arrays with gzip (level 1) + shuffle, large ones and unread
    stored ones written slab by slab (no whole copy in memory, whatever the array's order);
    with `digest`, its header and bytes are hashed on the way (as `group_digest` hashes them)."""
    dtype, shape = dtype_and_shape(arrays, key)
    if digest is not None:
        digest.update(digest_header(key, dtype, shape))
    size = int(np.prod(shape, dtype=np.int64))
    if size <= COMPRESS_ABOVE or not shape or (dtype.kind == "f" and size <= COMPRESS_BELOW):
        value = array_value(arrays, key)
        if dtype.kind == "f" and size > COMPRESS_ABOVE:
            g.create_dataset(key, data=value, compression="gzip", compression_opts=1, shuffle=True)
        else:
            g.create_dataset(key, data=value)
        if digest is not None:
            digest.update_array(value)
    else:
        ds = g.create_dataset(key, shape=shape, dtype=dtype)
        start = 0
        for slab in array_slabs(arrays, key):
            ds[start : start + len(slab)] = slab
            if digest is not None:
                digest.update_array(slab)
            start += len(slab)


def load_reward_models(source: str | Path) -> dict:
    """Every reward of an artifact (an `ocrirl extend` output or later) as callables
    `R(states, actions) -> (m,)`, by label: the recovered reward first ("ocr-irl", or a
    baseline's name), then each control `extend` stored beside it: "support" (the support
    indicator extended the same way: SQIL's reward), "negated" (-R) and, for imported tabular
    data, "log-likelihood" (the fitted expert's log-probability). Files written before the
    controls hold the recovered reward alone.

    The callables by domain: a tabular domain's (four rooms, imported tabular data) merged (S, A)
    table, states and actions (m,) indices (`stages.method.extend.TabularReward`, whose
    `state_only()` is the state-only form r(s) = max_a R(s, a), for changed dynamics); car on the
    hill's and imported continuous data's kernel k-NN model (`stages.method.extend.RewardModel`),
    states (m, d) floats (car: (p, v)) and actions (m,) (car: the values -4 and 4; imported: the
    action indices 0..A-1), with `terminal_value(next_states, gamma=...)` and
    `transition_reward(...)`, the value of ending an episode in an absorbing state that FQI and
    `stages.domains.envs.RecoveredReward` add at such a step. Every model carries `gamma`, the
    demonstrations' discount (/demos info domain.gamma). A tabular model raises ValueError for an
    index outside 0..S-1 or 0..A-1, a kernel model for a state of another dimension or an action
    outside its action set; a kernel model's state outside the demonstrations' box is off the
    support (the fill value), not an error."""
    from stages.domains import domain_named

    art = read_artifact(source, needs=("demos", "extend"), stage="load_reward_model")
    demos = art["demos"]
    models = domain_named(demos.params["domain"]).reward_models(art["extend"])
    for model in models.values():
        model.gamma = float(demos.info["domain"]["gamma"])
    return models


def load_reward_model(source: str | Path, which: str | None = None):
    """One reward of `load_reward_models(source)`: the recovered reward, or the one labelled
    `which` ("support", "negated", "log-likelihood": the controls the artifact stores);
    ValueError naming the labels the file holds for any other."""
    models = load_reward_models(source)
    if which is None:
        return next(iter(models.values()))
    if which not in models:
        raise ValueError(f"which='{which}': '{source}' holds the rewards {', '.join(models)}")
    return models[which]
