"""`phase1 --path auto`: the dense reference path only where its memory and its Hessian test's
work (about n k^3) are small."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

import stages.method.phase1_stage as pipeline


@pytest.mark.parametrize(
    "n, k, expected",
    [
        (116, 64, "dense"),
        (2744, 1252, "reduced"),
        (2999, 300, "dense"),
        (2999, 330, "reduced"),
        (3001, 8, "reduced"),
    ],
)
def test_auto_takes_the_dense_path_only_where_its_work_is_small(monkeypatch, n, k, expected):
    taken = []

    def reduced_path(constraints, rank_tol):
        taken.append("reduced")
        raise StopIteration

    def dense_path(*args, rank_tol):
        taken.append("dense")
        raise StopIteration

    monkeypatch.setattr(pipeline.reduced, "row_space_of", reduced_path)
    monkeypatch.setattr(pipeline.p1, "compatible_q_features", dense_path)
    constraints = SimpleNamespace(a1=SimpleNamespace(shape=(n, k)), materialised=lambda: [])
    with pytest.raises(StopIteration):
        pipeline.phase1_basis(constraints, None, None, rank_tol=1e-9, path="auto", max_bytes=1e12)
    assert taken == [expected]
    assert (n * k**3 <= pipeline.AUTO_DENSE_WORK and n <= pipeline.AUTO_DENSE_MAX) == (expected == "dense")
