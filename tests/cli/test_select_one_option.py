"""select on one-option demonstrations (no termination parameters): --hessian vartheta is a
usage error, --hessian both is theta alone and says so."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.artifact import read_artifact
from tests.cli.conftest import invoke


@pytest.fixture(scope="module")
def one_option(tmp_path_factory):
    """A continuous import without options (the CR-IRL case) through phase2, both paths."""
    folder = tmp_path_factory.mktemp("one-option")
    rng = np.random.default_rng(8)
    T = 300
    states = rng.uniform(-1, 1, size=(T, 2))
    actions = np.where(states[:, 0] + 0.3 * rng.normal(size=T) > 0, 1, 0)
    np.savez(
        folder / "d.npz",
        offsets=np.arange(0, T + 1, 30),
        states=states,
        actions=actions,
        terminated=np.zeros(T // 30, bool),
    )
    steps = [
        ["demos", "import", "d.npz", "--out", "demos.h5", "--rbf-per-dim", "2"],
        ["phase1", "--in", "demos.h5", "--out", "p1.h5"],
        ["phase2", "--in", "p1.h5", "--out", "p2.h5"],
        ["phase1", "--in", "demos.h5", "--out", "r1.h5", "--path", "reduced"],
        ["phase2", "--in", "r1.h5", "--out", "r2.h5"],
        ["phase2", "--in", "r1.h5", "--out", "l2.h5", "--projection", "lsqr"],
    ]
    for args in steps:
        result = invoke(args, folder)
        assert result.exit_code == 0, (args, result.stderr)
    return folder


@pytest.mark.parametrize("phase2", ["p2.h5", "r2.h5"])
def test_one_option_hessian_vartheta_is_a_usage_error_and_both_is_theta(one_option, phase2):
    result = invoke(["select", "--in", phase2, "--out", "v.h5", "--hessian", "vartheta"], one_option)
    assert result.exit_code == 2, result.stderr
    assert "--hessian" in result.stderr and "termination parameters" in result.stderr
    assert not (one_option / "v.h5").exists()
    for hessian in ("both", "theta"):
        out = f"{hessian}-{phase2}"
        result = invoke(["select", "--in", phase2, "--out", out, "--hessian", hessian], one_option)
        assert result.exit_code == 0, result.stderr
        shown = "".join(c for c in result.stdout + result.stderr if c.isalnum())  # the table's words
        assert ("usesthetaalone" in shown) == (hessian == "both")
    both, theta = (read_artifact(one_option / f"{h}-{phase2}")["select"] for h in ("both", "theta"))
    assert both.info["hessian"] == theta.info["hessian"] == "theta"
    assert "theta alone" in both.info["hessian_note"] and "hessian_note" not in theta.info
    assert both.info["active_vartheta"] == 0
    np.testing.assert_array_equal(both["reward"], theta["reward"])


@pytest.mark.parametrize(
    "args, fix",
    [
        (["phase2", "--in", "p1.h5"], "phase1 --path reduced"),
        (["select", "--in", "p2.h5"], "phase1 --path reduced"),
        (["select", "--in", "r2.h5"], "phase2 --projection complement or lsqr"),  # truncated: (n, n)
        (["select", "--in", "l2.h5"], "fewer demonstrations"),
        (["extend", "--in", "theta-p2.h5"], "--k"),
    ],
)
def test_stages_beyond_max_memory_are_refused_in_one_line(one_option, args, fix):
    """Every stage that can be large estimates its peak from the sizes before it computes."""
    if not (one_option / "theta-p2.h5").exists():
        assert (
            invoke(
                ["select", "--in", "p2.h5", "--out", "theta-p2.h5", "--hessian", "theta"], one_option
            ).exit_code
            == 0
        )
    result = invoke([*args, "--out", "big.h5", "--max-memory", "1e-6"], one_option)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1, result.stderr
    assert "--max-memory" in lines[0] and fix in lines[0]
    assert not (one_option / "big.h5").exists()
    assert invoke([*args, "--out", "fits.h5", "--max-memory", "8", "--force"], one_option).exit_code == 0
