"""The artifact layer: round trip, validation of every dataset, atomic writes, digests."""

from __future__ import annotations

import os

import h5py
import numpy as np
import pytest

from schemas.artifact import (
    SCHEMA_VERSION,
    Artifact,
    ArtifactError,
    Group,
    group_digest,
    read_artifact,
    write_artifact,
)
from schemas.models import META, FourRoomsDemosParams, GroupMeta, Phase2Params


def demos_group() -> Group:
    """A minimal valid four-rooms /demos group: one trajectory of two steps."""
    params = FourRoomsDemosParams(
        domain="four-rooms", episodes=1, max_steps=10, learn_options=False, oc_episodes=1
    )
    arrays = {
        "offsets": np.array([0, 2]),
        "option": np.zeros(2, dtype=np.int64),
        "state": np.array([0, 1]),
        "action": np.array([3, 3]),
        "termination": np.array([True, False]),
        "reward": np.array([-1.0, 0.0]),
        "final_state": np.array([2]),
        "absorbed": np.array([True]),
        "expert/theta": np.zeros((1, 3, 4)),
        "expert/vartheta": np.zeros((1, 3)),
        "expert/q_omega": np.zeros((3, 1)),
    }
    return Group(meta=META["demos"](stage="demos", program_version="test", params=params), arrays=arrays)


def artifact_with(group: Group) -> Artifact:
    return Artifact(groups={"demos": demos_group(), "phase2": group})


def phase2_group(n=5, p=3, value=None) -> Group:
    psi = np.arange(n * p, dtype=float).reshape(n, p) if value is None else value
    meta = META["phase2"](
        stage="phase2", program_version="test", params=Phase2Params(shaping="exact", range_tol=1e-10)
    )
    return Group(meta=meta, arrays={"psi": psi, "singular_values": np.ones(p)})


def test_round_trip_keeps_arrays_and_meta(tmp_path):
    art = artifact_with(phase2_group())
    path = tmp_path / "a.h5"
    write_artifact(art, path)
    back = read_artifact(path)
    np.testing.assert_array_equal(back["phase2"]["psi"], art["phase2"]["psi"])
    assert back["phase2"].meta == art["phase2"].meta
    assert group_digest(back["phase2"]) == group_digest(art["phase2"])
    assert oct(os.stat(path).st_mode & 0o777) != "0o600"  # not the temporary file's mode


def test_missing_group_names_the_stage_to_run(tmp_path):
    path = tmp_path / "a.h5"
    write_artifact(artifact_with(phase2_group()), path)
    with pytest.raises(ArtifactError, match="needs /select: run `ocrirl select`"):
        read_artifact(path, needs=("phase2", "select"), stage="extend")


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda f: f["phase2"]["psi"].__setitem__((0, 0), np.nan), "NaN or Inf"),
        (lambda f: f.attrs.__setitem__("schema_version", SCHEMA_VERSION + 1), "schema_version"),
        (lambda f: f.attrs.__setitem__("schema", "other"), "not an ocrirl artifact"),
        (lambda f: f["phase2"].__delitem__("singular_values"), "lacks dataset 'singular_values'"),
        (lambda f: f["phase2"].attrs.__setitem__("meta", "{"), "metadata is invalid"),
        (lambda f: f.create_group("bogus"), "unknown groups"),
    ],
)
def test_invalid_files_are_refused(tmp_path, mutate, message):
    path = tmp_path / "a.h5"
    write_artifact(artifact_with(phase2_group()), path)
    with h5py.File(path, "r+") as f:
        mutate(f)
    with pytest.raises(ArtifactError, match=message):
        read_artifact(path)


def test_shape_and_dtype_checks(tmp_path):
    path = tmp_path / "a.h5"
    bad = phase2_group()
    bad.arrays["singular_values"] = np.ones(7)  # free axis: accepted
    write_artifact(artifact_with(bad), path)
    read_artifact(path)
    with h5py.File(path, "r+") as f:
        del f["phase2"]["psi"]
        f["phase2"]["psi"] = np.zeros((5, 3), dtype=np.int64)
    with pytest.raises(ArtifactError, match="dtype int64"):
        read_artifact(path)
    for key, data, message in (
        ("phase2/psi", np.zeros(15), "/phase2/psi has 1 dimensions, expected 2"),
        ("demos/action", np.array([3, 3, 3]), "/demos/action axis 0 has size 3, but 'T' is 2 elsewhere"),
    ):
        write_artifact(artifact_with(phase2_group()), path, force=True)
        with h5py.File(path, "r+") as f:
            del f[key]
            f[key] = data
        with pytest.raises(ArtifactError, match=message):
            read_artifact(path)
    # fixed axes: car on the hill's states are (T, 2) and its experts' policies (2, G, G)
    from tests.cli.conftest import invoke

    result = invoke(["demos", "car-on-hill", "--episodes", "1", "--out", "car.h5"], tmp_path)
    assert result.exit_code == 0, result.stderr
    read_artifact(tmp_path / "car.h5")
    for key, change, message in (
        ("demos/state", lambda x: np.hstack([x, x[:, :1]]), "/demos/state axis 1 has size 3, expected 2"),
        ("demos/final_state", lambda x: x[:, :1], "/demos/final_state axis 1 has size 1, expected 2"),
        ("demos/expert/policy", lambda x: x[[0, 1, 1]], "/demos/expert/policy axis 0 has size 3, expected 2"),
    ):
        path = tmp_path / "bad-car.h5"
        path.write_bytes((tmp_path / "car.h5").read_bytes())
        with h5py.File(path, "r+") as f:
            data = change(f[key][()])
            del f[key]
            f[key] = data
        with pytest.raises(ArtifactError, match=message):
            read_artifact(path)


def test_bad_params_are_refused(tmp_path):
    path = tmp_path / "a.h5"
    g = phase2_group()
    meta = GroupMeta(stage="phase2", program_version="t", params={"shaping": "bogus", "range_tol": 1e-10})
    write_artifact(artifact_with(Group(meta=meta, arrays=g.arrays)), path)
    with pytest.raises(ArtifactError, match="params.shaping"):
        read_artifact(path)


def test_not_hdf5_truncated_and_missing(tmp_path):
    with pytest.raises(ArtifactError, match="does not exist"):
        read_artifact(tmp_path / "nope.h5")
    text = tmp_path / "t.h5"
    text.write_text("hello")
    with pytest.raises(ArtifactError, match="not an HDF5 file"):
        read_artifact(text)
    good = tmp_path / "g.h5"
    write_artifact(artifact_with(phase2_group(n=400, p=30)), good)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ArtifactError, match="truncated or corrupt"):
        read_artifact(cut)


def test_no_overwrite_without_force_and_nothing_left_on_error(tmp_path):
    path = tmp_path / "a.h5"
    write_artifact(artifact_with(phase2_group()), path)
    before = path.read_bytes()
    with pytest.raises(ArtifactError, match="pass --force"):
        write_artifact(artifact_with(phase2_group(value=np.ones((5, 3)))), path)
    assert path.read_bytes() == before

    class Boom(Artifact):
        @property
        def groups(self):  # fails half way through writing
            raise RuntimeError("boom")

        @groups.setter
        def groups(self, value):
            pass

    with pytest.raises(RuntimeError):
        write_artifact(Boom(), path, force=True)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5"]


def test_with_group_drops_downstream_groups():
    demos = GroupMeta(stage="demos", program_version="t", params={})
    art = Artifact(groups={"demos": Group(demos, {}), "phase2": phase2_group(), "select": Group(demos, {})})
    new = art.with_group("phase1", Group(demos, {}))
    assert list(new.groups) == ["demos", "phase1"]


def test_domain_datasets_are_checked(tmp_path):
    path = tmp_path / "a.h5"
    write_artifact(artifact_with(phase2_group()), path)
    with h5py.File(path, "r+") as f:
        del f["demos"]["expert/q_omega"]
    with pytest.raises(ArtifactError, match="lacks dataset 'expert/q_omega'"):
        read_artifact(path)


def test_groups_without_demos_are_refused(tmp_path):
    path = tmp_path / "a.h5"
    write_artifact(artifact_with(phase2_group()), path)
    with h5py.File(path, "r+") as f:
        del f["demos"]
    with pytest.raises(ArtifactError, match="no /demos"):
        read_artifact(path)


def test_stored_groups_are_read_on_demand_and_copied_unread(tmp_path, monkeypatch):
    """A group read from a file keeps its datasets in the file until a stage asks for one; the
    groups a stage only passes on are copied slab by slab, byte for byte, with their digest."""
    import schemas.artifact as artifact

    monkeypatch.setattr(artifact, "SLAB_BYTES", 64)  # several slabs even for small arrays
    monkeypatch.setattr(artifact, "COMPRESS_BELOW", 1000)  # psi is then written slab by slab
    psi = np.asfortranarray(np.random.default_rng(0).standard_normal((700, 9)))  # not C-ordered
    art = artifact_with(phase2_group(n=700, p=9, value=psi))
    first, second = tmp_path / "a.h5", tmp_path / "b.h5"
    write_artifact(art, first)
    back = read_artifact(first)
    stored = back["phase2"].arrays
    assert isinstance(stored, artifact.StoredArrays) and stored.unread("psi") is not None
    # beside a /demos built in memory, so not the whole-file copy of the next test
    write_artifact(Artifact(groups={"demos": demos_group(), "phase2": back["phase2"]}), second)
    assert stored.unread("psi") is not None  # copied without being read into memory
    again = read_artifact(second)
    np.testing.assert_array_equal(again["phase2"]["psi"], psi)
    assert stored.unread("psi") is not None
    # the digest: the same from the in-memory arrays, slab by slab from the file, and stored
    in_memory = group_digest(art["phase2"])
    assert group_digest(back["phase2"]) == in_memory == again.digest("phase2")
    c_ordered = Group(art["phase2"].meta, {**art["phase2"].arrays, "psi": np.ascontiguousarray(psi)})
    assert group_digest(c_ordered) == in_memory
    for written in (first, second):  # hashed while written (first), passed on (second)
        with h5py.File(written) as f:
            assert f["phase2"].attrs["digest"] == in_memory


def test_a_nan_in_a_late_slab_is_found(tmp_path, monkeypatch):
    import schemas.artifact as artifact

    monkeypatch.setattr(artifact, "SLAB_BYTES", 80)
    path = tmp_path / "a.h5"
    write_artifact(artifact_with(phase2_group(n=500, p=4)), path)
    with h5py.File(path, "r+") as f:
        f["phase2"]["psi"][498, 3] = np.inf
    with pytest.raises(ArtifactError, match="NaN or Inf"):
        read_artifact(path)


def test_reading_checks_and_verifies_a_group_with_one_read_of_each_slab(tmp_path, monkeypatch):
    """read_artifact checks every float dataset finite and every group's content against its
    digest in one pass: each slab of each dataset is read from the file once (counted at
    h5py's reads), and the digest of that pass is the in-memory arrays' digest."""
    import schemas.artifact as artifact

    monkeypatch.setattr(artifact, "SLAB_BYTES", 64)
    monkeypatch.setattr(artifact, "COMPRESS_BELOW", 1000)
    psi = np.random.default_rng(1).standard_normal((300, 5))
    art = artifact_with(phase2_group(n=300, p=5, value=psi))
    path = tmp_path / "a.h5"
    write_artifact(art, path)
    reads: list[tuple[str, str]] = []
    real = artifact.read_stored

    def counted(ds, selection):
        reads.append((ds.name, repr(selection)))
        return real(ds, selection)

    monkeypatch.setattr(artifact, "read_stored", counted)
    back = read_artifact(path)
    assert len(reads) == len(set(reads))  # no slab read twice
    assert sum(name == "/phase2/psi" for name, _ in reads) == len(list(artifact.slabs((300, 5), 8)))
    assert back["phase2"].content_digest == group_digest(art["phase2"])


def test_a_nan_in_a_group_without_a_current_digest_is_found(tmp_path):
    """Groups written before content digests are not hashed on reading, but still checked."""
    path = tmp_path / "a.h5"
    write_artifact(artifact_with(phase2_group(n=50, p=4)), path)
    with h5py.File(path, "r+") as f:
        del f["phase2"].attrs["digest_scheme"]
        f["phase2"]["psi"][7, 1] = np.nan
    with pytest.raises(ArtifactError, match="phase2/psi holds NaN or Inf"):
        read_artifact(path)


def test_an_artifact_that_passes_on_its_file_is_that_file_copied_with_the_new_group(tmp_path, monkeypatch):
    """When every group of the input file is passed on unchanged, the output is the input copied
    by the operating system plus the new group: the same content as writing every group anew,
    also when the output replaces the input."""
    import shutil

    import schemas.artifact as artifact

    copies, copyfile = [], shutil.copyfile
    monkeypatch.setattr(artifact.shutil, "copyfile", lambda a, b: copies.append(a) or copyfile(a, b))
    only_demos = tmp_path / "d.h5"
    write_artifact(Artifact(groups={"demos": demos_group()}), only_demos)
    assert copies == []  # built in memory: written group by group
    back = read_artifact(only_demos)
    new = back.with_group("phase2", phase2_group())
    write_artifact(new, tmp_path / "copied.h5")
    assert copies == [str(only_demos)]
    write_artifact(Artifact(groups={"demos": demos_group(), "phase2": phase2_group()}), tmp_path / "anew.h5")
    assert len(copies) == 1
    a, b = read_artifact(tmp_path / "copied.h5"), read_artifact(tmp_path / "anew.h5")
    assert list(a.groups) == list(b.groups) == ["demos", "phase2"]
    for name in a.groups:
        assert a[name].meta == b[name].meta and a.digest(name) == b.digest(name) == group_digest(b[name])
        assert sorted(a[name].arrays) == sorted(b[name].arrays)
        for key in a[name].arrays:
            np.testing.assert_array_equal(a[name][key], b[name][key])
    with h5py.File(tmp_path / "copied.h5") as f:
        assert f.attrs["schema"] == "ocrirl" and f.attrs["schema_version"] == SCHEMA_VERSION
    # the output may be the input itself (--force): copied before it is replaced
    write_artifact(new, only_demos, force=True)
    assert list(read_artifact(only_demos).groups) == ["demos", "phase2"]
    # a rerun that replaces a group of the file writes group by group (nothing stale kept)
    rerun = read_artifact(only_demos).with_group("phase2", phase2_group(value=np.ones((5, 3))))
    write_artifact(rerun, tmp_path / "rerun.h5")
    assert len(copies) == 2
    np.testing.assert_array_equal(read_artifact(tmp_path / "rerun.h5")["phase2"]["psi"], np.ones((5, 3)))
