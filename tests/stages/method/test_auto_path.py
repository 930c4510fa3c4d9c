"""`phase1 --path auto`: the dense reference path only where its memory and its Hessian test's
work (p k^3, p the Q-features the dense SVD finds) are small."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp

import stages.method.phase1_stage as pipeline


def null_space(n: int, p: int) -> SimpleNamespace:
    """A stand-in for the dense SVD's NullSpace with p Q-features of n points."""
    sv = np.ones(n - p)
    return SimpleNamespace(
        phi=np.zeros((n, p)),
        singular_values=sv,
        singular_values_x1=sv,
        singular_values_x2=sv,
        rank=n - p,
        nullity_x1=p,
        nullity_x2=p,
        pinned=0,
    )


@pytest.mark.parametrize(
    "n, k, p, expected",
    [
        (116, 64, 34, "dense"),
        (61, 1252, 0, "dense"),  # 4-d states, 5^4 RBFs, 2 actions: k > n pins every point
        (1500, 1252, 874, "reduced"),  # the same class on 1,500 steps: select took 860 s dense
        (2744, 1252, 1492, "reduced"),
        (2999, 300, 2999, "dense"),
        (2999, 330, 2999, "reduced"),
        (3001, 8, None, "reduced"),  # beyond AUTO_DENSE_MAX: no dense SVD at all
    ],
)
def test_auto_takes_the_dense_path_only_where_its_work_is_small(monkeypatch, n, k, p, expected):
    taken = []

    def reduced_path(constraints, rank_tol):
        taken.append("reduced")
        raise StopIteration

    def dense_path(*args, rank_tol):
        taken.append("dense svd")
        return null_space(n, p)

    monkeypatch.setattr(pipeline.reduced, "row_space_of", reduced_path)
    monkeypatch.setattr(pipeline.p1, "compatible_q_features", dense_path)
    constraints = SimpleNamespace(a1=SimpleNamespace(shape=(n, k)), materialised=lambda: [])
    if expected == "reduced":
        with pytest.raises(StopIteration):
            pipeline.phase1_basis(constraints, None, None, rank_tol=1e-9, path="auto", max_bytes=1e12)
    else:
        pi = sp.identity(n, format="csr")
        arrays, info = pipeline.phase1_basis(constraints, pi, pi, rank_tol=1e-9, path="auto", max_bytes=1e12)
        assert info["path"] == "dense" and info["p"] == p and arrays["phi"].shape == (n, p)
        assert f"{p:,} x {k:,}^3" in info["auto"]
    assert taken == (
        ["reduced"] if n > 3000 else ["dense svd"] + (["reduced"] if expected == "reduced" else [])
    )
    # the rule, by hand: at most 3,000 points and p k^3 at most 1e11
    assert (n <= 3000 and p * k**3 <= 1e11) == (expected == "dense")


class Reduced(Exception):
    """The reduced path was taken."""


def test_auto_never_forms_the_dense_path_beyond_its_memory(monkeypatch):
    monkeypatch.setattr(pipeline.p1, "compatible_q_features", lambda *a, rank_tol: pytest.fail("dense SVD"))
    monkeypatch.setattr(pipeline.reduced, "row_space_of", lambda c, rank_tol: (_ for _ in ()).throw(Reduced))
    constraints = SimpleNamespace(a1=SimpleNamespace(shape=(2000, 10)), materialised=lambda: [])
    with pytest.raises(Reduced):
        pipeline.phase1_basis(constraints, None, None, rank_tol=1e-9, path="auto", max_bytes=1e6)
