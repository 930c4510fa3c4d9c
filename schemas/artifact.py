"""Validated reading and atomic writing of ocrirl artifacts (SPEC section 1).

An artifact is an HDF5 file with root attributes `schema = "ocrirl"` and `schema_version`, and one
group per stage that has run. In memory it is an `Artifact`: an ordered mapping from stage name to
`Group` (its `GroupMeta` and a flat dict of numpy arrays keyed by their path inside the group,
e.g. "expert/theta"). Reading validates everything a stage relies on before any computation:
root attributes, each group's metadata and parameters, dataset dtype, shape and finiteness.
Writing goes to a temporary file in the target folder that is renamed into place only when
complete; `-` means standard input / standard output.
"""

from __future__ import annotations

import hashlib
import io
import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from pydantic import ValidationError

from schemas.models import META, NEEDS, DatasetSpec, GroupMeta, dataset_specs
from stages.errors import UserError

SCHEMA = "ocrirl"
SCHEMA_VERSION = 1
STAGES = ("demos", "phase1", "phase2", "select", "extend", "evaluate")
COMPRESS_ABOVE = 4096  # elements; larger float arrays are stored with gzip (level 1) + shuffle,
COMPRESS_BELOW = 4_000_000  # up to this size: dense bases and feature tables beyond it hardly
# compress (to 0.9 of their size) and gzip would cost about 4 s per 200 MB


class ArtifactError(UserError):
    """A file that is not an ocrirl artifact this stage can use."""


@dataclass(frozen=True)
class Group:
    meta: GroupMeta
    arrays: dict[str, np.ndarray]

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
        return group_digest(self.groups[stage])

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


def group_digest(group: Group) -> str:
    """SHA-256 over the group's metadata JSON and every dataset's name, dtype, shape and bytes."""
    h = hashlib.sha256()
    h.update(group.meta.model_dump_json().encode())
    for key in sorted(group.arrays):
        arr = np.ascontiguousarray(group.arrays[key])
        h.update(f"{key}|{arr.dtype.str}|{arr.shape}".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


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
    try:
        with h5py.File(handle, "r") as f:
            artifact = _read_open_file(f, name)
    except ArtifactError:
        raise
    except (OSError, KeyError, ValueError) as exc:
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
    return artifact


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
    if version is None or int(version) != SCHEMA_VERSION:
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
    arrays: dict[str, np.ndarray] = {}
    g.visititems(lambda key, obj: arrays.__setitem__(key, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    group = Group(meta=meta, arrays=arrays)
    validate_datasets(
        group,
        stage,
        where,
        domain or group.params.get("domain", ""),
        group.info.get("path", "dense"),
        group.info.get("projection"),
    )
    return group


def validate_datasets(
    group: Group, stage: str, where: str, domain: str, path: str = "dense", projection: str | None = None
) -> None:
    """Check every dataset the stage and domain require: present, dtype kind, consistent shape,
    finite."""
    bound: dict[str, int] = {}
    for key, spec in dataset_specs(stage, domain, path, projection).items():
        if key not in group.arrays:
            raise ArtifactError(f"{where} lacks dataset '{key}'")
        _check_dataset(np.asarray(group.arrays[key]), spec, bound, f"{where}/{key}")


def _check_dataset(arr: np.ndarray, spec: DatasetSpec, bound: dict[str, int], where: str) -> None:
    if arr.dtype.kind not in spec.kinds:
        raise ArtifactError(f"{where} has dtype {arr.dtype}, expected kind '{spec.kinds}'")
    shape = spec.shape
    if shape and shape[-1] is Ellipsis:
        shape = shape[:-1]
        if arr.ndim < len(shape):
            raise ArtifactError(f"{where} has {arr.ndim} dimensions, expected at least {len(shape)}")
    elif arr.ndim != len(shape):
        raise ArtifactError(f"{where} has {arr.ndim} dimensions, expected {len(shape)}")
    for axis, (size, want) in enumerate(zip(arr.shape, shape, strict=False)):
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
    if spec.finite and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ArtifactError(f"{where} holds NaN or Inf; the file is corrupt or was edited")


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


@contextmanager
def atomic_path(target: str | Path) -> Iterator[str]:
    """Yield a temporary path in the target's folder; on success it gets the usual permissions
    (0666 less the umask) and is renamed onto the target, on any error it is removed."""
    path = Path(target)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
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
    with atomic_path(name) as tmp, h5py.File(tmp, "w") as f:
        _write_open_file(f, artifact)


def _write_open_file(f: h5py.File, artifact: Artifact) -> None:
    f.attrs["schema"] = SCHEMA
    f.attrs["schema_version"] = SCHEMA_VERSION
    for stage in STAGES:
        if stage not in artifact.groups:
            continue
        group = artifact.groups[stage]
        g = f.create_group(stage)
        g.attrs["meta"] = group.meta.model_dump_json()
        g.attrs["stage"] = stage
        g.attrs["program_version"] = group.meta.program_version
        for key in sorted(group.arrays):
            arr = np.asarray(group.arrays[key])
            kwargs = {}
            if arr.dtype.kind == "f" and COMPRESS_ABOVE < arr.size <= COMPRESS_BELOW:
                kwargs = {"compression": "gzip", "compression_opts": 1, "shuffle": True}
            g.create_dataset(key, data=arr, **kwargs)


def load_reward_model(source: str | Path):
    """The extended reward of a car-on-the-hill artifact (an `ocrirl extend` output or later) as a
    callable `R(states (m, 2), actions (m,)) -> (m,)`."""
    from stages.pipeline_car import reward_model

    art = read_artifact(source, needs=("demos", "extend"), stage="load_reward_model")
    if art["demos"].params["domain"] != "car-on-hill":
        raise ArtifactError(
            f"'{source}' is a {art['demos'].params['domain']} artifact: its /extend holds reward tables "
            "(reward_option, reward), not a continuous model"
        )
    return reward_model(art["extend"].arrays, art["extend"].info)
