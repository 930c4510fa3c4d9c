"""Car on the hill through the command line: a small pipeline, the reward model, bad input."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest

from schemas import ArtifactError, load_reward_model, read_artifact
from stages.method.extend import fill_below
from tests.cli.conftest import assert_same_for_any_jobs, invoke


def test_car_pipeline_artifacts(car_pipeline):
    art = read_artifact(car_pipeline / "eval.h5")
    assert list(art.groups) == ["demos", "phase1", "phase2", "select", "extend", "evaluate"]
    assert art["demos"]["state"].shape[1] == 2
    assert art["phase1"].info["aggregation"] == "knn (10)"
    assert art["evaluate"]["returns_start"].shape == (4, 1, 2)  # original, ocr-irl, two controls
    assert (car_pipeline / "eval.png").stat().st_size > 1000


def test_reward_model_loads_and_evaluates(car_pipeline):
    model = load_reward_model(car_pipeline / "model.h5")
    art = read_artifact(car_pipeline / "model.h5")
    states, actions = art["demos"]["state"], art["demos"]["action"]
    info = art["extend"].info
    assert (model.k, model.sigma_s, model.sigma_a) == (info["k"], info["sigma_s"], info["sigma_a"])
    # the support is every demonstration step with its selected reward: with one neighbour the
    # model gives back exactly the reward at the points the support test keeps (a step whose
    # action holds less than half of its state's 10 nearest demonstrations is a noisy one)
    model.k = 1
    share = np.array(
        [
            np.mean(actions[np.argsort(np.linalg.norm((states - x) / [1, 3], axis=1))[:10]] == u)
            for x, u in zip(states, actions, strict=True)
        ]
    )
    kept = share >= 0.5
    assert 0 < kept.sum() < len(kept)  # the fixture's expert is noisy
    expected = np.where(kept, art["select"]["reward"], fill_below(art["extend"]["values"]))
    np.testing.assert_allclose(model(states, actions), expected, atol=1e-12)
    with pytest.raises(ValueError, match=r"\(m, 2\)"):
        model(np.zeros((2, 3)), np.zeros(2))
    for bad in (0.0, 1.0, 1e9):  # the actions are -4 and 4
        with pytest.raises(ValueError, match=r"actions\[1\] = .* is not an action of the domain"):
            model(states[:2], np.array([4.0, bad]))
    # outside the state box: off the support (the fill value), not an error
    np.testing.assert_array_equal(model(np.array([[5.0, 0.0]]), np.array([4.0])), [model.fill])
    with pytest.raises(ArtifactError, match="needs /extend"):
        load_reward_model(car_pipeline / "reward.h5")


def test_demos_with_another_state_dimension_are_refused(car_pipeline, tmp_path):
    bad = tmp_path / "bad.h5"
    shutil.copy(car_pipeline / "demos.h5", bad)
    with h5py.File(bad, "r+") as f:
        state = f["demos"]["state"][()]
        del f["demos"]["state"]
        f["demos"]["state"] = np.hstack([state, np.zeros((len(state), 1))])
    result = invoke(["phase1", "--in", str(bad), "--out", str(tmp_path / "p1.h5")], tmp_path)
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "demos/state axis 1 has size 3, expected 2" in lines[0]
    assert not (tmp_path / "p1.h5").exists()


def test_car_usage_errors(car_pipeline, tmp_path):
    for args in (
        ["extend", "--in", str(car_pipeline / "reward.h5"), "--method", "zero"],
        ["phase1", "--in", str(car_pipeline / "demos.h5"), "--fit-expert", "--policy-features", "rooms"],
        ["run", "car-on-hill", "--noise", "0,abc"],
    ):
        result = invoke([*args, "--out", str(tmp_path / "x.h5")] if args[0] != "run" else args, tmp_path)
        assert result.exit_code == 2, (args, result.output)
        assert not (tmp_path / "x.h5").exists()


def test_car_evaluation_is_the_same_for_any_number_of_processes(car_pipeline, tmp_path):
    options = ["--runs", "2", "--iterations", "2", "--samples", "300", "--grid", "1"]
    assert_same_for_any_jobs(car_pipeline / "model.h5", tmp_path, options)


def test_phase1_options_reach_the_computation(car_pipeline, tmp_path):
    result = invoke(
        ["phase1", "--in", str(car_pipeline / "demos.h5"), "--out", str(tmp_path / "p.h5"), "--knn", "4"],
        tmp_path,
    )
    assert result.exit_code == 0, result.stderr
    art = read_artifact(tmp_path / "p.h5")
    assert art["phase1"].info["aggregation"] == "knn (4)" and art["phase1"].params["knn"] == 4
    assert np.diff(art["phase1"]["pi/indptr"]).max() == 4  # four neighbours in every row of Pi


def test_dense_path_beyond_its_memory_budget_is_refused(car_pipeline, tmp_path):
    result = invoke(
        [
            "phase1",
            "--in",
            str(car_pipeline / "demos.h5"),
            "--out",
            str(tmp_path / "p.h5"),
            "--max-memory",
            "0.00001",
            "--path",
            "dense",
        ],
        tmp_path,
    )
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert (
        len(lines) == 1
        and "dense path keeps n x n matrices" in lines[0]
        and "--max-memory" in lines[0]
        and "--path reduced" in lines[0]
    )
    assert not (tmp_path / "p.h5").exists()
    # the default, --path auto, takes the reduced path where the dense one would not fit
    args = ["phase1", "--in", str(car_pipeline / "demos.h5"), "--out", str(tmp_path / "p.h5")]
    result = invoke([*args, "--max-memory", "0.00001"], tmp_path)
    assert result.exit_code == 0, result.stderr
    assert read_artifact(tmp_path / "p.h5")["phase1"].info["path"] == "reduced"


def test_car_feature_table_is_rebuilt_from_the_states_not_stored(car_pipeline, tmp_path):
    from stages.domains.car_on_hill.demos import expert_features
    from stages.domains.car_on_hill.stages import spec_from_info
    from stages.method.select_stage import models_from_phase1

    art = read_artifact(car_pipeline / "phase2.h5")
    assert "policy_features" not in art["phase1"].arrays
    states = art["demos"]["state"]
    policy, term = models_from_phase1(art["phase1"].arrays, art["phase1"].info, states)
    table = expert_features(states, spec_from_info(art["demos"].info))  # what phase 1 fitted on
    np.testing.assert_array_equal(policy.features, table)
    np.testing.assert_array_equal(term.features, table)
    # an artifact that stores the table (as before) gives the same reward; files of that time had
    # no content digests (no digest_scheme), so the added table is not an edit they can show
    stored = tmp_path / "stored.h5"
    shutil.copy(car_pipeline / "phase2.h5", stored)
    with h5py.File(stored, "r+") as f:
        f["phase1"]["policy_features"] = table
        for g in f.values():
            del g.attrs["digest_scheme"]
    result = invoke(["select", "--in", str(stored), "--out", "r.h5"], tmp_path)
    assert result.exit_code == 0, result.stderr
    again = read_artifact(tmp_path / "r.h5")
    assert "policy_features" in again["phase1"].arrays
    np.testing.assert_array_equal(
        again["select"]["reward"], read_artifact(car_pipeline / "reward.h5")["select"]["reward"]
    )
