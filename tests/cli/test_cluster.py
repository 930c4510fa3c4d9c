"""`--cluster`: the runs of an evaluation on a Dask cluster started here, with two worker
processes, give the same arrays as the local run, bit for bit; an unreachable address is refused."""

from __future__ import annotations

import distributed  # the cluster extra, in the test extra
import pytest

from tests.cli.conftest import assert_same_for_any_jobs, invoke


@pytest.fixture(scope="module")
def scheduler():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    ) as cluster:
        yield cluster.scheduler_address


def test_four_rooms_evaluation_on_a_cluster_equals_the_local_run(pipeline, tmp_path, scheduler):
    options = ["--runs", "3", "--episodes", "3"]
    assert_same_for_any_jobs(
        pipeline / "model.h5", tmp_path, options, ways=(["--jobs", "1"], ["--cluster", scheduler])
    )


def test_car_evaluation_on_a_cluster_equals_the_local_run(car_pipeline, tmp_path, scheduler):
    folder = car_pipeline
    options = ["--runs", "2", "--iterations", "2", "--samples", "300", "--grid", "1"]
    assert_same_for_any_jobs(
        folder / "model.h5", tmp_path, options, ways=(["--jobs", "1"], ["--cluster", scheduler])
    )


def test_an_unreachable_scheduler_is_refused_in_one_line(pipeline, tmp_path, monkeypatch):
    import stages.common.parallel

    monkeypatch.setattr(stages.common.parallel, "CONNECT_TIMEOUT", "1s")
    out = tmp_path / "e.h5"
    result = invoke(
        [
            "evaluate",
            "--in",
            str(pipeline / "model.h5"),
            "--out",
            str(out),
            "--runs",
            "2",
            "--episodes",
            "2",
            "--cluster",
            "tcp://127.0.0.1:9",
        ],
        tmp_path,
    )
    assert result.exit_code == 1
    message = result.stderr.strip()
    assert "cannot reach a Dask scheduler at 'tcp://127.0.0.1:9'" in message and "\n" not in message
    assert not out.exists()
