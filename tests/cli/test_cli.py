"""The command line: help, the pipeline, bad input, pipes and reproducibility."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from schemas.artifact import SCHEMA_VERSION, read_artifact
from schemas.models import NEEDS
from stages.domains.four_rooms.world import FourRooms
from tests.cli.conftest import STAGE_ARGS, assert_same_for_any_jobs, invoke, run_pipeline

STAGES = ("demos", "phase1", "phase2", "select", "extend", "evaluate")


def test_help_lists_the_six_stages(tmp_path):
    result = invoke(["--help"], tmp_path)
    assert result.exit_code == 0
    for stage in STAGES:
        assert stage in result.stdout
    for args in (
        ["demos", "four-rooms"],
        ["phase1"],
        ["phase2"],
        ["select"],
        ["extend"],
        ["evaluate"],
        ["inspect"],
        ["run", "four-rooms"],
    ):
        result = invoke([*args, "--help"], tmp_path)
        assert result.exit_code == 0, args
        assert "--" in result.stdout


def test_pipeline_writes_every_artifact_with_its_groups(pipeline):
    expected = []
    for out, args in STAGE_ARGS:
        stage = args[0]
        expected.append(stage)
        art = read_artifact(pipeline / out)
        assert list(art.groups) == expected
        meta = art[stage].meta
        assert meta.stage == stage and meta.wall_time >= 0
        assert set(meta.upstream) == set(NEEDS[stage])
        for name in NEEDS[stage]:  # upstream digests are the digests of the groups it used
            assert meta.upstream[name] == art.digest(name)
    assert (pipeline / "eval.png").stat().st_size > 1000
    art = read_artifact(pipeline / "eval.h5")
    assert art["evaluate"]["returns"].shape == (4, 2, 4)  # default, ocr-irl, two controls


def test_inspect_shows_groups_and_json(pipeline):
    result = invoke(["inspect", "eval.h5"], pipeline)
    assert result.exit_code == 0
    for stage in STAGES:
        assert f"/{stage}" in result.stdout
    result = invoke(["inspect", "--json", "reward.h5"], pipeline)
    import json

    description = json.loads(result.stdout)
    assert description["select"]["params"]["definiteness"] == "dominant"
    assert description["phase1"]["datasets"]["phi"][0] == "float64"


def corrupt(path, how):
    with h5py.File(path, "r+") as f:
        if how == "version":
            f.attrs["schema_version"] = SCHEMA_VERSION + 7
        elif how == "nan":
            f["demos"]["reward"][0] = np.nan


@pytest.mark.parametrize(
    "case, message",
    [
        ("missing", "does not exist"),
        ("not-hdf5", "not an HDF5 file"),
        ("truncated", "truncated or corrupt"),
        ("wrong-stage", "needs /phase1"),
        ("version", "schema_version"),
        ("nan", "NaN or Inf"),
        ("exists", "pass --force"),
    ],
)
def test_bad_input_one_line_exit_1_nothing_written(pipeline, tmp_path, case, message):
    src = tmp_path / "in.h5"
    out = tmp_path / "out.h5"
    args = ["phase2", "--in", str(src), "--out", str(out)]
    if case == "missing":
        pass
    elif case == "not-hdf5":
        src.write_text("not an artifact\n")
    elif case == "truncated":
        data = (pipeline / "phase1.h5").read_bytes()
        src.write_bytes(data[: len(data) // 3])
    elif case == "wrong-stage":
        shutil.copy(pipeline / "demos.h5", src)
    elif case in ("version", "nan"):
        shutil.copy(pipeline / "phase1.h5", src)
        corrupt(src, case)
    elif case == "exists":
        shutil.copy(pipeline / "phase1.h5", src)
        out.write_bytes(b"precious")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    result = invoke(args, tmp_path)
    assert result.exit_code == 1, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert lines[0].startswith("error:")
    assert "Traceback" not in result.output
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_debug_shows_the_traceback(tmp_path):
    result = invoke(["--debug", "phase2", "--in", "nope.h5"], tmp_path)
    assert result.exit_code != 0
    assert type(result.exception).__name__ == "ArtifactError"


def test_usage_errors_exit_2(pipeline, tmp_path):
    for args in (
        ["phase2", "--in", str(pipeline / "phase1.h5"), "--shaping", "bogus"],
        ["phase1", "--in", str(pipeline / "demos.h5"), "--own-expert", "--policy-features", "rooms"],
        ["evaluate", "--runs", "0"],
        ["evaluate", "--in", str(pipeline / "model.h5"), "--mix", "0.5"],  # no --transfer: ignored before
        ["phase1", "--in", str(pipeline / "demos.h5"), "--l2", "inf"],
        ["select", "--in", str(pipeline / "phase2.h5"), "--lambda-theta", "nan"],
        ["extend", "--in", str(pipeline / "reward.h5"), "--sigma-s", "0"],  # was stored as 1
        ["demos", "four-rooms", "--episodes", "1000000000000"],  # MemoryError before: refused up front
        ["evaluate", "--in", str(pipeline / "model.h5"), "--runs", "1000000000"],
        ["frobnicate"],
    ):
        result = invoke(
            [*args, "--out", str(tmp_path / "x.h5")] if args[0] != "frobnicate" else args, tmp_path
        )
        assert result.exit_code == 2, (args, result.output)
        assert not (tmp_path / "x.h5").exists()


def test_no_surviving_feature_is_a_one_line_error(pipeline, tmp_path):
    result = invoke(
        [
            "select",
            "--in",
            str(pipeline / "phase2.h5"),
            "--out",
            str(tmp_path / "r.h5"),
            "--definiteness",
            "strict",
            "--definiteness-tol",
            "0",
        ],
        tmp_path,
    )
    assert result.exit_code == 1
    assert "no reward feature survived" in result.stderr
    assert not (tmp_path / "r.h5").exists()


def test_existing_figure_is_not_overwritten(pipeline, tmp_path):
    fig = tmp_path / "f.png"
    fig.write_bytes(b"keep")
    result = invoke(
        [
            "evaluate",
            "--in",
            str(pipeline / "model.h5"),
            "--out",
            str(tmp_path / "e.h5"),
            "--runs",
            "1",
            "--episodes",
            "1",
            "--plot",
            str(fig),
        ],
        tmp_path,
    )
    assert result.exit_code == 1 and "pass --force" in result.stderr
    assert fig.read_bytes() == b"keep" and not (tmp_path / "e.h5").exists()


def test_shell_pipeline_through_stdin_and_stdout(tmp_path):
    cli = f"{sys.executable} -m ocrirl_cli.app --no-progress"
    cmd = (
        f"{cli} demos four-rooms --episodes 6 --out - | {cli} phase1 --in - --out - --fit-expert "
        f"--policy-features rooms | {cli} phase2 --in - --out p2.h5"
    )
    done = subprocess.run(cmd, shell=True, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    art = read_artifact(tmp_path / "p2.h5")
    assert list(art.groups) == ["demos", "phase1", "phase2"]


def test_same_seed_gives_identical_arrays(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    run_pipeline(a)
    run_pipeline(b)
    for out, _ in STAGE_ARGS:
        ga, gb = read_artifact(a / out), read_artifact(b / out)
        for stage in ga.groups:
            assert ga[stage].arrays.keys() == gb[stage].arrays.keys()
            for key in ga[stage].arrays:
                np.testing.assert_array_equal(ga[stage][key], gb[stage][key], err_msg=f"{out}:{stage}/{key}")
            assert ga[stage].info == gb[stage].info


def test_shipped_and_learned_options_agree(tmp_path):
    """The shipped options are what `--learn-options --seed 0` produces, to rounding: they were
    made on another machine, and numpy's exp and BLAS round differently on another CPU (on an
    AMD EPYC without AVX-512, 174 entries of theta differ from the shipped ones by at most
    3.8e-17, 3e-14 relative). The tolerance is 1e-12 on parameters of size up to 2.
    The demonstrations drawn from them are integers and the same: a draw would flip only if its
    uniform number fell within ~1e-14 of a cumulative probability."""
    r1 = invoke(["demos", "four-rooms", "--episodes", "5", "--out", "s.h5"], tmp_path)
    r2 = invoke(["demos", "four-rooms", "--episodes", "5", "--learn-options", "--out", "l.h5"], tmp_path)
    assert r1.exit_code == 0 and r2.exit_code == 0, r2.stderr
    s, l_ = read_artifact(tmp_path / "s.h5"), read_artifact(tmp_path / "l.h5")
    for key in ("expert/theta", "expert/vartheta", "expert/q_omega"):
        np.testing.assert_allclose(l_["demos"][key], s["demos"][key], rtol=0, atol=1e-12, err_msg=key)
    for key in ("state", "action", "option", "termination"):
        np.testing.assert_array_equal(s["demos"][key], l_["demos"][key], err_msg=key)


def test_baselines_and_comparison_on_one_figure(pipeline, tmp_path, monkeypatch):
    import matplotlib.figure
    import matplotlib.image

    drawn = []  # each saved figure: its axes' legend labels and plotted curves
    save = matplotlib.figure.Figure.savefig

    def recording_savefig(fig, *args, **kwargs):
        drawn.append(
            [
                ([t.get_text() for t in ax.get_legend().get_texts()], [line.get_ydata() for line in ax.lines])
                for ax in fig.axes
            ]
        )
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", recording_savefig)
    for method in ("me-irl", "lpal", "cr-irl"):
        result = invoke(
            ["baseline", method, "--in", str(pipeline / "demos.h5"), "--out", str(tmp_path / f"{method}.h5")],
            tmp_path,
        )
        assert result.exit_code == 0, result.stderr
        art = read_artifact(tmp_path / f"{method}.h5")
        assert list(art.groups) == ["demos", "extend"]
        assert art["extend"].params["source"] == method
        assert art["extend"]["reward"].shape == (104, 4)
    result = invoke(
        [
            "evaluate",
            "--in",
            str(pipeline / "model.h5"),
            "--out",
            str(tmp_path / "cmp.h5"),
            "--runs",
            "2",
            "--episodes",
            "3",
            "--compare",
            str(tmp_path / "me-irl.h5"),
            "--compare",
            str(tmp_path / "lpal.h5"),
            "--compare",
            str(tmp_path / "cr-irl.h5"),
            "--plot",
            str(tmp_path / "cmp.png"),
        ],
        tmp_path,
    )
    assert result.exit_code == 0, result.stderr
    g = read_artifact(tmp_path / "cmp.h5")["evaluate"]
    controls = ["control: support", "control: negated"]
    assert g.info["labels"] == ["default", "ocr-irl", *controls, "me-irl", "lpal", "cr-irl"]
    assert g["returns"].shape == (7, 2, 3) and "bc_returns" in g.arrays
    assert [(c["a"], c["b"]) for c in g.info["contrasts"]] == [
        ("ocr-irl", b) for b in ["default", *controls, "me-irl", "lpal", "cr-irl"]
    ]
    # one figure, one panel: the seven learning curves (the mean returns) and behavioural cloning
    assert matplotlib.image.imread(tmp_path / "cmp.png").shape[:2] == (480, 768)
    assert len(drawn) == 1 and len(drawn[0]) == 1
    legend, curves = drawn[0][0]
    assert legend == [*g.info["labels"], "BC"]
    assert len(curves) == 8
    for curve, mean in zip(curves, g["mean"], strict=False):
        np.testing.assert_array_equal(curve, mean)
    np.testing.assert_array_equal(curves[7], [g.info["bc_mean_return"]] * 2)
    result = invoke(
        [
            "evaluate",
            "--in",
            str(pipeline / "model.h5"),
            "--out",
            str(tmp_path / "tr.h5"),
            "--runs",
            "3",
            "--episodes",
            "2",
            "--transfer",
            "--mix",
            "0.5,0.8",
            "--compare",
            str(tmp_path / "me-irl.h5"),
        ],
        tmp_path,
    )
    assert result.exit_code == 0, result.stderr
    g = read_artifact(tmp_path / "tr.h5")["evaluate"]
    assert g.info["labels"] == [
        "default",
        "ocr-irl alpha=0.5",
        "ocr-irl alpha=0.8",
        "control: support alpha=0.5",
        "control: support alpha=0.8",
        "control: negated alpha=0.5",
        "control: negated alpha=0.8",
        "me-irl alpha=0.5",
        "me-irl alpha=0.8",
    ]
    from stages.domains.four_rooms.world import FourRooms

    assert set(g.info["goals"]) <= set(FourRooms().transfer_goals.tolist())


def test_reproduce_four_rooms_writes_the_report(tmp_path):
    result = invoke(
        [
            "reproduce",
            "four-rooms",
            "--dir",
            "rep",
            "--runs",
            "2",
            "--episodes",
            "50",
            "--eval-episodes",
            "2",
            "--noise",
            "0.1",
        ],
        tmp_path,
    )
    assert result.exit_code == 0, result.stderr
    report = (tmp_path / "rep" / "REPORT.md").read_text()
    assert report.count("| agree |") + report.count("| disagree |") + report.count("| inconclusive |") == 8
    for figure in ("four_rooms_original.png", "four_rooms_transfer.png", "four_rooms_noise_0.1.png"):
        assert figure in report and (tmp_path / "rep" / figure).exists()
    again = invoke(["reproduce", "four-rooms", "--dir", "rep"], tmp_path)
    assert again.exit_code == 1 and "pass --force" in again.stderr


def test_car_report_from_synthetic_curves():
    from ocrirl_cli.reproduce import car_report
    from schemas.artifact import Group
    from schemas.models import META

    def group(ocr_first: int, bc: float) -> Group:
        it = np.arange(1, 11)
        original = np.tile(np.where(it >= 8, 0.4, 0.0), (3, 1))
        ocr = np.tile(np.where(it >= ocr_first, 0.4, 0.0), (3, 1))
        arrays = {
            "returns_start": np.stack([original, ocr]),
            "returns_grid": np.stack([original, ocr]) - 0.1,
            "reference_start": np.array([0.4, 0.4]),
            "reference_grid": np.array([0.3, bc]),
        }
        meta = META["evaluate"](
            stage="evaluate",
            program_version="t",
            info={"labels": ["original", "ocr-irl"]},
            params={
                "domain": "car-on-hill",
                "runs": 3,
                "iterations": 10,
                "samples": 10,
                "grid": 1,
                "n_jobs": 1,
            },
        )
        return Group(meta=meta, arrays=arrays)

    report = car_report({0.0: group(1, 0.3), 0.2: group(3, 0.1)}, "d")
    assert (
        "| noise 0: FQI with the recovered reward converges faster than with the original "
        "| car_returns.png | +7 ± 0 iterations | agree |" in report
    )
    assert "runs at 90% of the expert after one iteration: 3/3 | agree |" in report
    assert "0.300 → 0.100 | agree |" in report


def test_four_rooms_evaluation_is_the_same_for_any_number_of_processes(pipeline, tmp_path):
    assert_same_for_any_jobs(pipeline / "model.h5", tmp_path, ["--runs", "3", "--episodes", "3"])


@pytest.mark.parametrize(
    "args, message",
    [
        (["baseline", "me-irl", "--in", "nope.h5"], "does not exist"),
        (["baseline", "lpal", "--in", "text.h5"], "not an HDF5 file"),
        (["baseline", "cr-irl", "--in", "PIPE/demos.h5", "--out", "PIPE/demos.h5"], "pass --force"),
        (["evaluate", "--in", "PIPE/model.h5", "--compare", "nope.h5"], "does not exist"),
        (["evaluate", "--in", "PIPE/model.h5", "--compare", "PIPE/reward.h5"], "needs /extend"),
        (["reproduce", "four-rooms", "--dir", "text.h5"], "is not a folder"),
    ],
)
def test_new_commands_refuse_bad_input(pipeline, tmp_path, args, message):
    (tmp_path / "text.h5").write_text("hello")
    args = [a.replace("PIPE", str(pipeline)) for a in args]
    if "--out" not in args and args[0] != "reproduce":
        args += ["--out", str(tmp_path / "out.h5")]
    before = {p.name: p.read_bytes() for p in pipeline.iterdir() if p.is_file()}
    result = invoke(args, tmp_path)
    assert result.exit_code == 1, (args, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "out.h5").exists()
    assert {p.name: p.read_bytes() for p in pipeline.iterdir() if p.is_file()} == before


def test_baseline_refuses_car_demonstrations(tmp_path):
    result = invoke(["demos", "car-on-hill", "--episodes", "2", "--out", "c.h5"], tmp_path)
    assert result.exit_code == 0
    result = invoke(["baseline", "me-irl", "--in", "c.h5", "--out", "b.h5"], tmp_path)
    assert result.exit_code == 1 and "four rooms" in result.stderr
    assert not (tmp_path / "b.h5").exists()


@pytest.mark.parametrize("domain", ["four-rooms", "car-on-hill"])
def test_reduced_path_on_the_command_line_matches_the_dense_path(tmp_path, domain):
    demos = (
        ["demos", "four-rooms", "--episodes", "30"]
        if domain == "four-rooms"
        else ["demos", "car-on-hill", "--episodes", "8", "--noise", "0.1"]
    )
    fit = ["--fit-expert", "--policy-features", "rooms-xy"] if domain == "four-rooms" else []
    assert invoke([*demos, "--out", "d.h5"], tmp_path).exit_code == 0
    rewards = {}
    for path in ("dense", "reduced"):
        for args in (
            ["phase1", "--in", "d.h5", "--out", f"p1{path}.h5", "--path", path, *fit],
            ["phase2", "--in", f"p1{path}.h5", "--out", f"p2{path}.h5"],
            ["select", "--in", f"p2{path}.h5", "--out", f"r{path}.h5", "--hessian", "theta"],
        ):
            result = invoke(args, tmp_path)
            assert result.exit_code == 0, (args, result.stderr)
        rewards[path] = read_artifact(tmp_path / f"r{path}.h5")
    reduced = rewards["reduced"]
    assert "phi" not in reduced["phase1"].arrays and "psi" not in reduced["phase2"].arrays
    assert reduced["phase1"]["row_space"].shape[1] == rewards["dense"]["phase1"].info["rank"]
    a, b = rewards["dense"]["select"]["reward"], reduced["select"]["reward"]
    sv = rewards["dense"]["phase2"]["singular_values"]
    kept = sv[sv > 1e-10 * sv[0]]
    bound = max(1e-8, 10 * np.finfo(float).eps * kept[0] / kept[-1])  # see test_reduced.py
    assert np.linalg.norm(a - b) / np.linalg.norm(a) < bound
    assert reduced["phase2"].info["projection"] == "truncated"  # auto, at this size


def test_complement_projection_on_the_command_line_matches_the_dense_path(tmp_path):
    """Car on the hill: phase2 --projection complement stores range(Psi)'s complement, select
    projects with it, and the reward is the dense path's."""
    assert (
        invoke(
            ["demos", "car-on-hill", "--episodes", "8", "--noise", "0.1", "--out", "d.h5"], tmp_path
        ).exit_code
        == 0
    )
    for path, extra in (("dense", []), ("reduced", ["--projection", "complement"])):
        for args in (
            ["phase1", "--in", "d.h5", "--out", f"p1{path}.h5", "--path", path],
            ["phase2", "--in", f"p1{path}.h5", "--out", f"p2{path}.h5", *extra],
            ["select", "--in", f"p2{path}.h5", "--out", f"r{path}.h5", "--hessian", "theta"],
        ):
            result = invoke(args, tmp_path)
            assert result.exit_code == 0, (args, result.stderr)
    dense, reduced = read_artifact(tmp_path / "rdense.h5"), read_artifact(tmp_path / "rreduced.h5")
    W = reduced["phase2"]["range_complement"]
    n = len(dense["select"]["reward"])
    assert W.shape[1] + dense["phase2"].info["p2"] == n  # complement and features fill the space
    assert reduced["select"].info["projection"] == "complement"
    a, b = dense["select"]["reward"], reduced["select"]["reward"]
    assert np.linalg.norm(a - b) / np.linalg.norm(a) < 1e-8


def reduced_and_dense_chains(tmp_path) -> tuple[dict, dict]:
    """Car on the hill (8 noisy episodes) through phase 1, phase 2 and select (--hessian theta)
    on the dense and on the reduced path: their artifacts (dense, reduced)."""
    demos = ["demos", "car-on-hill", "--episodes", "8", "--noise", "0.1", "--out", "d.h5"]
    assert invoke(demos, tmp_path).exit_code == 0
    for path in ("dense", "reduced"):
        for args in (
            ["phase1", "--in", "d.h5", "--out", f"p1{path}.h5", "--path", path],
            ["phase2", "--in", f"p1{path}.h5", "--out", f"p2{path}.h5"],
            ["select", "--in", f"p2{path}.h5", "--out", f"r{path}.h5", "--hessian", "theta"],
        ):
            result = invoke(args, tmp_path)
            assert result.exit_code == 0, (args, result.stderr)
    return read_artifact(tmp_path / "rdense.h5"), read_artifact(tmp_path / "rreduced.h5")


def test_auto_projection_falls_back_to_lsqr_and_matches_the_dense_path(tmp_path, monkeypatch):
    """Car on the hill beyond auto's truncated size (lowered to 10 points) with a complement that
    refuses (an impossible residual tolerance): phase 2 notes the fallback, its LSQR probe
    converges, and select's reward by LSQR is the dense path's."""
    import stages.method.complement
    import stages.method.phase2_stage

    monkeypatch.setattr(stages.method.complement.range_complement, "__kwdefaults__", {"check_tol": 0.0})
    monkeypatch.setattr(stages.method.phase2_stage, "TRUNCATED_MAX", 10)
    dense, reduced = reduced_and_dense_chains(tmp_path)
    info = reduced["phase2"].info
    assert info["projection"] == "lsqr" and "range_complement" not in reduced["phase2"].arrays
    assert (
        "auto fell back to lsqr" in info["projection_note"] and "probe converged" in info["projection_note"]
    )
    assert reduced["select"].info["projection"] == "lsqr"
    a, b = dense["select"]["reward"], reduced["select"]["reward"]
    assert np.linalg.norm(a - b) / np.linalg.norm(a) < 1e-8


def test_auto_projection_takes_an_unresolved_complement_that_lsqr_confirms(tmp_path, monkeypatch):
    """Beyond auto's truncated size (lowered to 10 points), a complement whose residual check
    refuses (an impossible tolerance) and an LSQR that is never trusted (LSQR_ERROR_MAX = 0): the
    two agree on the probe, so phase 2 keeps the complement and says why, and select's reward is
    the dense path's (LunarLander's 7,626 points had this case: the truncated fallback took
    longer than 24 min)."""
    import stages.method.complement
    import stages.method.phase2_stage
    import stages.method.reduced

    monkeypatch.setattr(stages.method.complement.range_complement, "__kwdefaults__", {"check_tol": 0.0})
    monkeypatch.setattr(stages.method.phase2_stage, "TRUNCATED_MAX", 10)
    monkeypatch.setattr(stages.method.reduced, "LSQR_ERROR_MAX", 0.0)
    dense, reduced = reduced_and_dense_chains(tmp_path)
    info = reduced["phase2"].info
    assert info["projection"] == "complement" and "range_complement" in reduced["phase2"].arrays
    assert "agrees with the complement" in info["projection_note"]
    assert info["complement_dim"] == reduced["phase2"]["range_complement"].shape[1]
    assert reduced["select"].info["projection"] == "complement"
    a, b = dense["select"]["reward"], reduced["select"]["reward"]
    assert np.linalg.norm(a - b) / np.linalg.norm(a) < 1e-8


def test_auto_projection_refuses_a_complement_that_lsqr_contradicts(tmp_path, monkeypatch):
    """The same, with the unresolved complement replaced by a wrong one (a random orthonormal
    basis of its size): LSQR's probe contradicts it, phase 2 falls back to the truncated
    projection, and select's reward is still the dense path's."""
    import stages.method.complement as cm
    import stages.method.phase2_stage
    import stages.method.reduced

    def wrong(L, Q, check_tol=1e-6):
        W = cm.range_complement(L, Q)
        random = np.linalg.qr(np.random.default_rng(0).normal(size=W.shape))[0]
        raise cm.UnresolvedComplement("the complement of the reward features is not resolved", basis=random)

    monkeypatch.setattr(stages.method.phase2_stage, "range_complement", wrong)
    monkeypatch.setattr(stages.method.phase2_stage, "TRUNCATED_MAX", 10)
    monkeypatch.setattr(stages.method.reduced, "LSQR_ERROR_MAX", 0.0)
    dense, reduced = reduced_and_dense_chains(tmp_path)
    info = reduced["phase2"].info
    assert info["projection"] == "truncated" and "range_complement" not in reduced["phase2"].arrays
    note = info["projection_note"]
    assert "apart on the probe" in note and "fell back to truncated" in note
    a, b = dense["select"]["reward"], reduced["select"]["reward"]
    assert np.linalg.norm(a - b) / np.linalg.norm(a) < 1e-8


def test_phase2_projection_refusal_is_one_line(tmp_path, monkeypatch):
    """A complement that does not resolve (here: an impossible residual tolerance) is a one-line
    error naming the truncated projection, and no file is written."""
    import stages.method.complement

    monkeypatch.setattr(stages.method.complement.range_complement, "__kwdefaults__", {"check_tol": 0.0})
    assert invoke(["demos", "car-on-hill", "--episodes", "4", "--out", "d.h5"], tmp_path).exit_code == 0
    assert invoke(["phase1", "--in", "d.h5", "--out", "p1.h5", "--path", "reduced"], tmp_path).exit_code == 0
    result = invoke(["phase2", "--in", "p1.h5", "--out", "p2.h5", "--projection", "complement"], tmp_path)
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--projection truncated" in lines[0]
    assert not (tmp_path / "p2.h5").exists()


@pytest.mark.parametrize("threshold, chosen, dataset", [(None, "dense", "phi"), (10, "reduced", "row_space")])
def test_auto_path_chooses_by_size(pipeline, tmp_path, monkeypatch, threshold, chosen, dataset):
    import stages.method.phase1_stage

    if threshold is not None:  # 10 points: the fixture's problem is beyond it
        monkeypatch.setattr(stages.method.phase1_stage, "AUTO_DENSE_MAX", threshold)
    args = [
        "phase1",
        "--in",
        str(pipeline / "demos.h5"),
        "--out",
        str(tmp_path / "p.h5"),
        "--fit-expert",
        "--policy-features",
        "rooms-xy",
        "--path",
        "auto",
    ]
    result = invoke(args, tmp_path)
    assert result.exit_code == 0, result.stderr
    art = read_artifact(tmp_path / "p.h5")
    assert art["phase1"].params["path"] == "auto" and art["phase1"].info["path"] == chosen
    assert dataset in art["phase1"].arrays


def test_extend_fills_below_and_stores_its_controls(pipeline, tmp_path):
    art = read_artifact(pipeline / "model.h5")
    g = art["extend"]
    assert g.params["method"] == "min" and (pipeline / "reward.png").stat().st_size > 1000
    visited, pi_omega = g["visited"], art["phase1"]["pi_omega_table"]
    K, S, A = visited.shape
    assert visited.any() and not visited.all()

    def merged(table):  # sum_w pi_Omega(w | s) table[w, s, a], by a loop
        return np.array(
            [[sum(pi_omega[s, w] * table[w, s, a] for w in range(K)) for a in range(A)] for s in range(S)]
        )

    # every unvisited (w, s, a) one visited range below the least visited value
    table = g["reward_option"]
    low, high = table[visited].min(), table[visited].max()
    assert high > low
    np.testing.assert_array_equal(table[~visited], low - (high - low))
    assert table[~visited].max() < table[visited].min()
    np.testing.assert_allclose(g["reward"], merged(table), atol=1e-12)
    # the controls: the support indicator (0 visited, -1 not) and -R, filled the same way
    np.testing.assert_allclose(g["controls/support"], merged(np.where(visited, 0.0, -1.0)), atol=1e-12)
    negated = np.where(visited, -table, -high - (high - low))
    np.testing.assert_allclose(g["controls/negated"], merged(negated), atol=1e-12)
    assert g.info["ranking"]["ocr-irl"]["strict"] >= 0.95
    for args in (["--fill", "zero"], ["--method", "knn"], ["--complete", "optimal-value"]):
        out = tmp_path / f"m{args[1]}.h5"
        result = invoke(["extend", "--in", str(pipeline / "reward.h5"), "--out", str(out), *args], tmp_path)
        assert result.exit_code == 0, result.stderr
    completed = read_artifact(tmp_path / "moptimal-value.h5")["extend"]
    live = np.ones(S, dtype=bool)
    live[FourRooms().goal_state] = False
    for key in ("reward", "controls/support", "controls/negated"):  # Q* - V*: best action worth 0
        np.testing.assert_allclose(completed[key][live].max(axis=1), 0.0, atol=1e-8)
    result = invoke(
        [
            "extend",
            "--in",
            str(pipeline / "reward.h5"),
            "--out",
            str(tmp_path / "x.h5"),
            "--support-radius",
            "1",
        ],
        tmp_path,
    )
    assert result.exit_code == 2 and not (tmp_path / "x.h5").exists()


@pytest.mark.parametrize(
    ("key", "index", "value", "message"),
    [
        ("option", 0, -1, "/demos/option entry 0 is -1: options are 0..3"),
        ("option", 3, 5, "/demos/option entry 3 is 5: options are 0..3"),
        ("state", 2, -1, "/demos/state entry 2 is -1: states are 0..103"),
        ("state", 1, 10**6, "/demos/state entry 1 is 1000000: states are 0..103"),
        ("action", 4, 7, "/demos/action entry 4 is 7: actions are 0..3"),
        ("offsets", 1, 10**9, "/demos/offsets entry 2 is "),
        ("offsets", -1, 10**9, "/demos/offsets must run from 0 to the number of steps"),
        ("termination", 0, False, "/demos/termination entry 0 (the first step of trajectory 0) is 0"),
    ],
)
def test_demonstrations_out_of_the_domain_are_refused_in_one_line(
    pipeline, tmp_path, key, index, value, message
):
    bad = tmp_path / "bad.h5"
    shutil.copy(pipeline / "demos.h5", bad)
    with h5py.File(bad, "r+") as f:
        data = f["demos"][key][...]
        data[index] = value
        del f["demos"][key]
        f["demos"][key] = data
    for args in (["phase1", "--fit-expert", "--policy-features", "rooms-xy"], ["phase1"]):
        result = invoke([*args, "--in", str(bad), "--out", str(tmp_path / "p1.h5")], tmp_path)
        lines = result.stderr.strip().splitlines()
        assert result.exit_code == 1 and len(lines) == 1 and message in lines[0], result.stderr
        assert not (tmp_path / "p1.h5").exists()


def test_the_design_cards_chain_with_defaults_equals_run(tmp_path):
    """`demos four-rooms`, `phase1 --in demos.h5`, phase2, select, extend, evaluate with their
    defaults (only the sizes made small) give the arrays of `run four-rooms`."""
    sizes = {"demos": ["--episodes", "12"], "evaluate": ["--runs", "2", "--episodes", "3"]}
    for stage in ("demos", "phase1", "phase2", "select", "extend", "evaluate"):
        args = ["demos", "four-rooms"] if stage == "demos" else [stage]
        args += ["--in", "demos.h5"] if stage == "phase1" else []
        result = invoke([*args, *sizes.get(stage, [])], tmp_path)
        assert result.exit_code == 0, (stage, result.stderr)
    result = invoke(
        ["run", "four-rooms", "--dir", "r", "--episodes", "12", "--runs", "2", "--eval-episodes", "3"],
        tmp_path,
    )
    assert result.exit_code == 0, result.stderr
    chain, run = read_artifact(tmp_path / "eval.h5"), read_artifact(tmp_path / "r" / "eval.h5")
    assert list(chain.groups) == list(run.groups)
    for stage in chain.groups:
        assert chain[stage].params == run[stage].params
        for key in chain[stage].arrays:
            np.testing.assert_array_equal(chain[stage][key], run[stage][key], err_msg=f"/{stage}/{key}")


def test_an_unwritable_output_folder_is_refused_before_any_work(pipeline, tmp_path):
    result = invoke(["evaluate", "--in", str(pipeline / "model.h5"), "--out", "/proc/eval.h5"], tmp_path)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and "is not writable" in lines[0], result.stderr


def test_a_killed_writers_temporary_file_is_removed_by_the_next_write(pipeline, tmp_path):
    import os

    dead = tmp_path / ".model.h5.999999999.x1y2.tmp"  # no such process
    live = tmp_path / f".model.h5.{os.getpid()}.x1y2.tmp"  # a write in progress: kept
    other = tmp_path / ".other.h5.999999999.x1y2.tmp"  # another target: kept
    for p in (dead, live, other):
        p.write_bytes(b"partial")
    result = invoke(
        ["extend", "--in", str(pipeline / "reward.h5"), "--out", str(tmp_path / "model.h5")], tmp_path
    )
    assert result.exit_code == 0, result.stderr
    assert not dead.exists() and live.exists() and other.exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix == ".tmp") == sorted([live.name, other.name])


def test_an_unexpected_exception_is_one_line_with_its_own_exit_code(pipeline, tmp_path, monkeypatch):
    import ocrirl_cli.phase2 as cli_phase2

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(cli_phase2, "phase2_features", broken)
    result = invoke(
        ["phase2", "--in", str(pipeline / "phase1.h5"), "--out", str(tmp_path / "p2.h5")], tmp_path
    )
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 3 and len(lines) == 1, result.stderr
    assert "ZeroDivisionError: a bug" in lines[0] and "--debug" in lines[0]
    assert not (tmp_path / "p2.h5").exists()


def test_sigterm_ends_a_stage_like_ctrl_c(pipeline, tmp_path):
    import signal
    import time

    out = tmp_path / "eval.h5"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ocrirl_cli.app",
            "evaluate",
            "--in",
            str(pipeline / "model.h5"),
            "--out",
            str(out),
        ]
        + ["--runs", "20", "--episodes", "100000"],
        cwd=tmp_path,
        stderr=subprocess.PIPE,
        text=True,
    )
    # the signal goes once the stage has started (its handler is installed before, in main): a
    # fixed sleep raced the imports on a loaded machine and killed the interpreter before it
    seen, deadline = [], time.monotonic() + 300
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        seen.append(line)
        if not line or "started" in line:
            break
    assert any("started" in line for line in seen), "".join(seen)
    time.sleep(1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    err = "".join(seen) + err
    assert proc.returncode == 130 and "interrupted" in err, err
    assert list(tmp_path.iterdir()) == []


def test_identical_runs_give_identical_digests(tmp_path):
    for name in ("a.h5", "b.h5"):
        result = invoke(["demos", "four-rooms", "--episodes", "3", "--out", name], tmp_path)
        assert result.exit_code == 0, result.stderr
    digests = []
    for name in ("a.h5", "b.h5"):
        with h5py.File(tmp_path / name, "r") as f:
            digests.append(f["demos"].attrs["digest"])
    assert digests[0] == digests[1]


def _edit(path, key, fn):
    with h5py.File(path, "r+") as f:
        data = fn(f[key][...])
        del f[key]
        f[key] = data


@pytest.mark.parametrize(
    ("file", "key", "stage", "message"),
    [
        ("phase1.h5", "demos/reward", "phase2", "/demos was changed after it was written"),
        ("phase2.h5", "phase1/phi", "select", "/phase1 was changed after it was written"),
        ("reward.h5", "select/reward", "extend", "/select was changed after it was written"),
    ],
)
def test_an_edited_group_is_refused_by_the_next_stage(pipeline, tmp_path, file, key, stage, message):
    bad = tmp_path / file
    shutil.copy(pipeline / file, bad)
    _edit(bad, key, lambda a: np.negative(a) if key != "demos/reward" else a + 1)  # every entry changed
    result = invoke([stage, "--in", str(bad), "--out", str(tmp_path / "next.h5")], tmp_path)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "next.h5").exists()
    assert invoke(["inspect", "--verify", str(bad)], tmp_path).exit_code == 1


def test_an_edit_with_a_recomputed_digest_breaks_the_upstream_link(pipeline, tmp_path):
    from schemas.artifact import group_digest

    bad = tmp_path / "phase1.h5"
    shutil.copy(pipeline / "phase1.h5", bad)
    _edit(bad, "demos/reward", lambda a: a + 1)
    digest = group_digest(read_artifact(bad)["demos"])  # the edit made consistent with itself
    with h5py.File(bad, "r+") as f:
        f["demos"].attrs["digest"] = digest
    result = invoke(["phase2", "--in", str(bad), "--out", str(tmp_path / "p2.h5")], tmp_path)
    assert result.exit_code == 1 and "/demos changed after /phase1 was computed from it" in result.stderr
    good = invoke(["inspect", "--verify", str(pipeline / "eval.h5")], tmp_path)
    assert good.exit_code == 0 and "verified" in good.stdout


@pytest.mark.parametrize(("jobs", "unit", "at_least"), [("1", "episodes", 2), ("2", "conditions", 1)])
def test_progress_is_plain_lines_when_stderr_is_not_a_terminal(pipeline, tmp_path, jobs, unit, at_least):
    """In one process the progress comes from inside the SARSA batch (episodes ended); with two,
    from the batches done (conditions)."""
    result = subprocess.run(
        [sys.executable, "-m", "ocrirl_cli.app", "evaluate", "--in", str(pipeline / "model.h5")]
        + ["--out", "e.h5", "--runs", "2", "--episodes", "3", "--jobs", jobs],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    lines = [x for x in result.stderr.splitlines() if x.startswith("evaluate: ")]
    assert lines[0].startswith("evaluate: started") and lines[-1].startswith("evaluate: done")
    middle = [
        re.fullmatch(rf"evaluate: (\d+)%, (\d+)/(\d+) {unit}, about (\d+) s left \(\d+ s\)", x)
        for x in lines[1:-1]
    ]
    assert all(middle), lines
    percents = [int(m[1]) for m in middle]
    assert percents == sorted(percents) and all(0 < p < 100 for p in percents) and len(percents) >= at_least
    for m in middle:  # what is done agrees with the fraction: 100 * done / total, rounded
        assert int(m[1]) == round(100 * int(m[2]) / int(m[3]))


def test_the_time_left_is_the_rest_of_the_work_at_the_pace_so_far():
    from ocrirl_cli.common import time_left

    assert time_left(10.0, 0.25) == 30.0  # a quarter in 10 s: three quarters in 30 s
    assert time_left(7.0, 1.0) == 0.0


def test_the_four_rooms_reward_loads_as_a_checked_table(pipeline):
    from schemas import load_reward_model

    R = load_reward_model(pipeline / "model.h5")
    table = read_artifact(pipeline / "model.h5")["extend"]["reward"]
    s, a = np.repeat(np.arange(104), 4), np.tile(np.arange(4), 104)
    np.testing.assert_array_equal(R(s, a), table[s, a])
    for states, actions, message in (
        ([0, 104], [0, 0], r"states\[1\] = 104 is not an index in 0..103"),
        ([0, 1], [0, 4], r"actions\[1\] = 4 is not an index in 0..3"),
        ([0.5], [0], r"states\[0\] = 0.5 is not an index"),
    ):
        with pytest.raises(ValueError, match=message):
            R(np.array(states), np.array(actions))


def test_workers_end_when_their_parent_is_killed(pipeline, tmp_path):
    import os
    import signal
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "ocrirl_cli.app", "evaluate", "--in", str(pipeline / "model.h5")]
        + ["--out", "e.h5", "--runs", "20", "--episodes", "100000", "--jobs", "2"],
        cwd=tmp_path,
        stderr=subprocess.DEVNULL,
    )

    def children() -> list[int]:
        found = []
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    fields = open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()
                except OSError:
                    continue
                if int(fields[1]) == proc.pid and fields[0] != "Z":
                    found.append(int(entry))
        return found

    deadline = time.time() + 30
    while len(children()) < 2 and time.time() < deadline:
        time.sleep(0.2)
    workers = children()
    assert len(workers) >= 2
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(1.0)
    alive = [
        w
        for w in workers
        if os.path.exists(f"/proc/{w}")
        and "Z" not in open(f"/proc/{w}/stat").read().rsplit(")", 1)[1].split()[0]
    ]
    assert alive == []


def test_help_shows_flags_without_a_placeholder_and_the_enforced_ranges(pipeline, tmp_path):
    result = invoke(["evaluate", "--help"], tmp_path)
    assert result.exit_code == 0
    assert "<bool>" not in result.stdout
    for shown in ("0<=x<=1", "x>=0"):
        assert shown in result.stdout, shown
    out = str(tmp_path / "e.h5")
    assert (
        invoke(
            ["evaluate", "--in", str(pipeline / "model.h5"), "--out", out, "--alpha", "0"], tmp_path
        ).exit_code
        == 2
    )


@pytest.mark.parametrize("version", [np.array([1, 1]), 1.7, "one", 2, True])
def test_a_schema_version_that_is_not_exactly_the_integer_1_is_refused(pipeline, tmp_path, version):
    bad = tmp_path / "demos.h5"
    shutil.copy(pipeline / "demos.h5", bad)
    with h5py.File(bad, "r+") as f:
        f.attrs["schema_version"] = version
    result = invoke(["phase1", "--in", str(bad), "--out", str(tmp_path / "p1.h5")], tmp_path)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and "has schema_version" in lines[0], result.stderr
