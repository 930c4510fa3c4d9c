"""The reduced kernel against the dense path: with every feature kept (the dominant test on one
Hessian never discards), both give the same reward, on four rooms and on car on the hill."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.testing import assert_allclose

from stages.common.arrays import csr_from
from stages.common.errors import UserError
from stages.learners.rollouts import demos_from
from stages.method import chain_lu as clu
from stages.method import complement as cm
from stages.method import phase1 as p1
from stages.method import reduced as rd
from stages.method import select as sel
from stages.method.phase2 import ABSOLUTE_FLOOR
from stages.method.points import Points, discounted_incidence, tabular_aggregation
from stages.method.row_space import FactoredConstraints, column_blocks, scaled_rows
from stages.method.select_stage import models_from_phase1, select_features
from tests.cli.conftest import invoke


@pytest.fixture(scope="module", params=["four-rooms", "car-on-hill"])
def artifact(request, tmp_path_factory):
    from schemas.artifact import read_artifact

    folder = tmp_path_factory.mktemp(request.param)
    demos = (
        ["demos", "four-rooms", "--episodes", "30"]
        if request.param == "four-rooms"
        else ["demos", "car-on-hill", "--episodes", "8", "--noise", "0.1"]
    )
    phase1 = (
        ["phase1", "--fit-expert", "--policy-features", "rooms-xy"]
        if request.param == "four-rooms"
        else ["phase1"]
    )
    for args, out, src in ((demos, "d.h5", None), (phase1, "p1.h5", "d.h5"), (["phase2"], "p2.h5", "p1.h5")):
        result = invoke([*args, "--out", out, *(["--in", src] if src else [])], folder)
        assert result.exit_code == 0, result.stderr
    return read_artifact(folder / "p2.h5")


def trajectory_parts(art, hessian):
    demos = demos_from(art["demos"].arrays)
    a1, i1 = art["phase1"].arrays, art["phase1"].info
    policy, term = models_from_phase1(a1, i1, demos.state)
    n = len(a1["points/mu"])
    gamma = art["demos"].info["domain"]["gamma"]
    traj, time, spt = demos.trajectory, demos.time, a1["sample_point"]
    w, s, a = demos.option, a1["points/state"][spt], a1["points/action"][spt]
    if hessian == "theta":
        th = sel.trajectory_hessians(
            policy.grad_log_prob(a1["theta"], w, s, a),
            policy.hess_log_prob(a1["theta"], w, s, a),
            traj,
            demos.n_trajectories,
        )
        C = discounted_incidence(spt, traj, time, n_traj=demos.n_trajectories, n_points=n, gamma=gamma)
    else:
        ev = np.flatnonzero(time >= 1)
        th = sel.trajectory_hessians(
            term.grad_log_prob(a1["vartheta"], w[ev - 1], s[ev], demos.termination[ev]),
            term.hess_log_prob(a1["vartheta"], w[ev - 1], s[ev], demos.termination[ev]),
            traj[ev],
            demos.n_trajectories,
        )
        # the returns from step 1 of Pi psi, as select weighs the termination Hessians
        C = discounted_incidence(
            spt, traj, time, n_traj=demos.n_trajectories, n_points=n, gamma=gamma, start=1
        ) @ csr_from(a1, "pi", n)
    return demos, th, C


@pytest.mark.parametrize("hessian", ["theta", "vartheta"])
@pytest.mark.parametrize("baseline", ["weighted", "mean", "none"])
def test_traces_are_linear_in_the_feature(artifact, hessian, baseline):
    _, th, C = trajectory_parts(artifact, hessian)
    psi = artifact["phase2"]["psi"]
    u = rd.trace_vector(th, C, baseline_kind=baseline)
    hs = sel.hessian_summary(th, C @ psi, baseline_kind=baseline)
    assert_allclose(psi.T @ u, hs.trace, atol=1e-10 * np.abs(hs.trace).max())


@pytest.mark.parametrize("hessian", ["theta", "vartheta", "both"])
def test_reduced_reward_equals_dense_with_every_feature_kept(artifact, hessian):
    """Phase 2's cut applied exactly gives the dense reward on both domains. Without the cut, car
    on the hill, whose Psi_raw is well conditioned, gives it too; on four rooms Psi_raw has
    singular values between 1e-8 and 1e-12, and which of them count as features is the
    tolerance's arbitrary choice (module docstring of stages.method.reduced): there only the complement's
    orthogonality to the kept features is checked. With both Hessians the default dominant test
    keeps every feature too (scalarised: no feature is discarded), so the default dense reward is
    the reduced path's."""
    a1, i1 = artifact["phase1"].arrays, artifact["phase1"].info
    psi = artifact["phase2"]["psi"]
    gamma = artifact["demos"].info["domain"]["gamma"]
    n = psi.shape[0]
    zero = np.zeros(n)
    u = {h: zero for h in ("theta", "vartheta")}
    for h in ("theta", "vartheta") if hessian == "both" else (hessian,):
        demos, th, C = trajectory_parts(artifact, h)
        u[h] = rd.trace_vector(th, C, baseline_kind="weighted")
    pair = (u["theta"], u["vartheta"])
    dense, info = select_features(
        demos,
        a1,
        i1,
        psi,
        gamma=gamma,
        baseline="weighted",
        rule="dominant",
        tol=1e-6,
        hessian=hessian,
        lambda_theta=None,
        lambda_vartheta=None,
    )
    assert info["kept"] == psi.shape[1]  # the dominant test keeps every feature
    L = rd.shaping_operator(
        csr_from(a1, "pi", n),
        csr_from(a1, "pi_omega", n),
        a1["points/beta"],
        artifact["phase2"].params["shaping"],
    )
    # the orthonormal complement of Phi: the row space of the Phase-1 constraints
    Q = np.linalg.svd(np.eye(n) - a1["phi"] @ a1["phi"].T)[0][:, : n - a1["phi"].shape[1]]
    # phase 2's own cut (range tolerance and absolute floor), applied exactly by bidiagonalisation
    cut = {"range_tol": artifact["phase2"].params["range_tol"], "floor": ABSOLUTE_FLOOR}
    exact = rd.all_kept_reward(rd.truncated_projection(L, Q, **cut), *pair)
    difference = np.linalg.norm(exact - dense["reward"]) / np.linalg.norm(dense["reward"])
    # both paths resolve the kept direction of smallest singular value only to eps * kappa
    sv = artifact["phase2"]["singular_values"]
    kept = sv[sv > max(cut["range_tol"] * sv[0], ABSOLUTE_FLOOR)]
    bound = max(1e-8, 10 * np.finfo(float).eps * kept[0] / kept[-1])
    print(f"{artifact['demos'].params['domain']}: cut against dense {difference:.2g} (bound {bound:.2g})")
    assert difference < bound
    if artifact["demos"].params["domain"] == "car-on-hill":
        # the exact range, without the cut: equal where the spectrum is well separated (car)
        lsqr = rd.all_kept_reward(rd.lsqr_projection(L, Q), *pair)
        difference = np.linalg.norm(lsqr - dense["reward"]) / np.linalg.norm(dense["reward"])
        assert difference < 1e-8
        complement = rd.all_kept_reward(rd.complement_projection(cm.range_complement(L, Q)), *pair)
        difference = np.linalg.norm(complement - dense["reward"]) / np.linalg.norm(dense["reward"])
        print(f"complement against dense {difference:.2g}")
        assert difference < 1e-8
    else:
        # four rooms' tabular operator L has many null directions and Psi_raw's spectrum decays
        # without a gap from 1e-8 to 1e-16, so its "exact range" is not defined in double
        # precision and the uncut paths' rewards are not compared (which directions count is the
        # rounding's choice). The complement found is still orthogonal to every feature the dense
        # cut keeps, and holds at most the directions the cut drops
        W = cm.range_complement(L, Q)
        print(f"complement: {W.shape[1]} columns, |W^T psi| <= {np.abs(W.T @ psi).max():.2g}")
        assert np.abs(W.T @ psi).max() < 1e-6
        assert W.shape[1] + psi.shape[1] <= n


def direct(X1: np.ndarray, X2: np.ndarray) -> FactoredConstraints:
    """Constraints given as X1 (k, n) and X2 (k', n): X2 = dbeta^T diag(1) I with dbeta = X2^T."""
    n = X1.shape[1]
    dbeta = sp.csr_matrix(X2.T)
    return FactoredConstraints(sp.csr_matrix(X1.T), lambda: (dbeta, np.ones(n), sp.eye(n, format="csr")))


def test_constraint_row_space_complements_phase1():
    rng = np.random.default_rng(0)
    X1 = rng.normal(size=(5, 30)) * (rng.random((5, 30)) < 0.5)
    X2 = rng.normal(size=(3, 30))
    ns = p1.compatible_q_features(sp.csr_matrix(X1), sp.csr_matrix(X2), rank_tol=1e-10)
    rs = rd.row_space_of(direct(X1, X2), rank_tol=1e-10)
    Q = rs.q
    assert Q.shape[1] + ns.phi.shape[1] == 30
    assert (rs.rank, rs.nullity_x1, rs.nullity_x2, rs.pinned) == (
        ns.rank,
        ns.nullity_x1,
        ns.nullity_x2,
        ns.pinned,
    )
    assert_allclose(Q.T @ ns.phi, 0, atol=1e-12)
    assert_allclose(Q.T @ Q, np.eye(Q.shape[1]), atol=1e-12)


def test_projection_against_a_dense_basis():
    rng = np.random.default_rng(1)
    n = 25
    import scipy.sparse as sp

    pts = Points(
        option=np.zeros(n, dtype=int),
        state=rng.integers(6, size=n),
        action=rng.integers(3, size=n),
        mu=np.ones(n),
        sample_point=np.arange(n),
    )
    agg = tabular_aggregation(pts, pi_at_points=rng.random(n) + 0.1, pi_omega_table=np.ones((6, 1)))
    L = rd.shaping_operator(agg.pi, agg.pi_omega, rng.random(n), "paper")
    Q = np.linalg.qr(rng.normal(size=(n, 4)))[0]
    basis = np.linalg.svd((L @ (np.eye(n) - Q @ Q.T)), full_matrices=False)
    rank = int(np.sum(basis[1] > 1e-10 * basis[1][0]))
    U = basis[0][:, :rank]
    v = rng.normal(size=n)
    assert_allclose(rd.project_onto_features(sp.csr_matrix(L), Q, v), U @ (U.T @ v), atol=1e-10)
    # the exact cut: keep only singular directions above tau = 0.3 * sigma_max
    s = basis[1]
    Ut = basis[0][:, s > 0.3 * s[0]]
    got = rd.project_truncated(sp.csr_matrix(L), Q, v, range_tol=0.3, floor=0.0)
    assert_allclose(got, Ut @ (Ut.T @ v), atol=1e-10)


def random_stochastic(rng, n, width):
    """(n, n) sparse row-stochastic matrix: each row averages itself and width - 1 random points."""
    cols = np.column_stack([np.arange(n), rng.integers(n, size=(n, width - 1))])
    vals = rng.random((n, width)) + 0.1
    import scipy.sparse as sp

    M = sp.csr_matrix((vals.ravel(), (np.repeat(np.arange(n), width), cols.ravel())), shape=(n, n))
    return sp.diags(1 / np.asarray(M.sum(axis=1)).ravel()) @ M


def operator_with_blocks(rng, n, blocks):
    """L = I - Pi + diag(beta)(Pi - PiOmega) with Pi, PiOmega averaging inside `blocks` separate
    groups of points: L then has `blocks` null directions (the groups' indicators)."""
    import scipy.sparse as sp

    size = n // blocks
    pi = sp.block_diag([random_stochastic(rng, size, 4) for _ in range(blocks)], format="csr")
    pi_omega = sp.block_diag([random_stochastic(rng, size, 3) for _ in range(blocks)], format="csr")
    return rd.shaping_operator(pi, pi_omega, rng.random(n), "paper")


def assert_complement_is_the_dense_left_null_space(L, Q):
    """range_complement(L, Q) against the left null space of L P (P = I - Q Q^T) by a dense SVD:
    as many columns, orthonormal, the same projector. Returns (W, U, rank) of the SVD."""
    n = L.shape[0]
    U, sv, _ = np.linalg.svd(L.toarray() @ (np.eye(n) - Q @ Q.T))
    rank = int(np.sum(sv > 1e-10 * sv[0]))
    W = cm.range_complement(L, Q)
    assert W.shape[1] == n - rank
    assert_allclose(W.T @ W, np.eye(n - rank), atol=1e-10)
    assert_allclose(W @ W.T, U[:, rank:] @ U[:, rank:].T, atol=1e-9)
    return W, U, rank


@pytest.mark.parametrize("r", [0, 1, 4])
@pytest.mark.parametrize("blocks", [1, 3])
def test_range_complement_against_a_dense_left_null_space(r, blocks):
    """W spans the left null space of L P, computed densely by SVD, for a shaping operator with
    one and with three null directions."""
    rng = np.random.default_rng(2)
    n = 48
    L = operator_with_blocks(rng, n, blocks)
    assert np.sum(np.linalg.svd(L.toarray(), compute_uv=False) < 1e-12) == blocks
    Q = np.linalg.qr(rng.normal(size=(n, r)))[0] if r else np.zeros((n, 0))
    W, U, rank = assert_complement_is_the_dense_left_null_space(L, Q)
    v = rng.normal(size=n)
    assert_allclose(rd.complement_projection(W)(v), U[:, :rank] @ (U[:, :rank].T @ v), atol=1e-9)


def test_range_complement_refuses_a_shaping_operator_that_is_not_markov():
    rng = np.random.default_rng(3)
    n = 30
    pi, pi_omega = random_stochastic(rng, n, 4), random_stochastic(rng, n, 3)
    L = rd.shaping_operator(pi, pi_omega, np.full(n, 3.0), "paper")  # "beta" = 3: negative entries
    with pytest.raises(UserError, match="not I minus a stochastic matrix"):
        cm.range_complement(L, np.zeros((n, 0)))


def nearly_closed_chain(rng: np.random.Generator, escape: float) -> np.ndarray:
    """L = I - P (80, 80) for a chain of two random cycles of 40 states: the first closed, the
    second left only from its first state, with probability `escape` (L is then singular to
    about `escape` beyond its closed class, as CartPole's truncated episodes make it)."""
    n = 80
    P = np.zeros((n, n))
    for block in (slice(0, 40), slice(40, 80)):
        P[block, block] = rng.random((40, 40)) * (rng.random((40, 40)) < 0.2) + np.roll(np.eye(40), 1, axis=1)
    P /= P.sum(axis=1, keepdims=True)
    P[40] *= 1 - escape
    P[40, 0] += escape
    return np.eye(n) - P


def test_lsqr_projects_where_the_complement_refuses():
    """A chain left with probability 1e-13 stretches the complement's solves by 1e13, so its
    residual check refuses; the range of L P still has a gap (its smallest kept singular value is
    about 0.1, the dropped ones below 1e-15), and LSQR finds the projection onto it: checked
    against the left singular vectors of a dense SVD."""
    rng = np.random.default_rng(3)
    L = nearly_closed_chain(rng, 1e-13)
    n = L.shape[0]
    _, sl, Vt = np.linalg.svd(L)
    assert sl[-2] < 1e-12  # the near-singular direction beyond the closed class
    # the constraints' row space holds L's near-null right vector, as on CartPole
    Q = np.linalg.qr(np.column_stack([Vt[-2], rng.normal(size=(n, 5))]))[0]
    Ua, sa, _ = np.linalg.svd(L @ (np.eye(n) - Q @ Q.T))
    keep = sa > 1e-10 * sa[0]
    assert sa[keep][-1] > 1e-2 and sa[~keep].max() < 1e-14  # a gap: the exact range is defined
    v = rng.normal(size=n)
    expected = Ua[:, keep] @ (Ua[:, keep].T @ v)
    with pytest.raises(UserError, match="not resolved"):
        cm.range_complement(sp.csr_matrix(L), Q)
    out = rd.lsqr_onto_features(sp.csr_matrix(L), Q, v)
    assert out.converged and out.iterations < n
    assert_allclose(out.value, expected, atol=1e-11)


def test_lsqr_says_it_has_not_converged_on_a_spectrum_without_a_gap():
    """Singular values from 1 down to 1e-16 in geometric steps (four rooms' Psi_raw decays so):
    LSQR's condition estimate makes tol x cond far above LSQR_ERROR_MAX, and the projection
    refuses, naming the truncated one."""
    rng = np.random.default_rng(4)
    n = 60
    U, V = (np.linalg.qr(rng.normal(size=(n, n)))[0] for _ in range(2))
    L = sp.csr_matrix(U @ np.diag(np.logspace(0, -16, n)) @ V.T)
    out = rd.lsqr_onto_features(L, np.zeros((n, 0)), rng.normal(size=n))
    assert not out.converged and out.cond * rd.LSQR_TOL > rd.LSQR_ERROR_MAX
    with pytest.raises(UserError, match="--projection truncated"):
        rd.project_onto_features(L, np.zeros((n, 0)), rng.normal(size=n))


def test_closed_classes_against_reachability():
    """A class is closed when every state it reaches reaches it back: brute force on the
    transitive closure of a small random chain with absorbing pockets."""
    rng = np.random.default_rng(4)
    n = 25
    import scipy.sparse as sp

    P = (rng.random((n, n)) < 0.08).astype(float) + np.eye(n) * 0.1
    P[:5] = 0
    P[:5, :5] = rng.random((5, 5)) + 0.1  # a closed pocket
    P[7] = 0
    P[7, 7] = 1.0  # an absorbing state
    P /= P.sum(axis=1, keepdims=True)
    reach = (P > 0).astype(int)
    for _ in range(n):
        reach = ((reach + reach @ reach) > 0).astype(int)
    closed = [i for i in range(n) if all(reach[j, i] for j in range(n) if reach[i, j])]
    classes = {frozenset(j for j in range(n) if reach[i, j]) for i in closed}
    E = clu.closed_classes(sp.csr_matrix(P)).toarray()
    got = {frozenset(np.flatnonzero(E[:, c])) for c in range(E.shape[1])}
    assert got == classes
    assert frozenset(range(5)) in got and frozenset([7]) in got


@pytest.mark.parametrize("fmt", ["csr", "csc", "coo"])
def test_line_sum_norm_against_scipy(fmt):
    """||A||_1 and ||A||_inf against scipy's norm, with empty first and last rows and columns."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    A = sp.random(30, 20, density=0.2, random_state=7, format="lil") * 2.0 - sp.random(
        30, 20, density=0.2, random_state=8, format="lil"
    )
    A = sp.lil_matrix(A)
    A[0, :] = 0
    A[-1, :] = 0
    A[:, 0] = 0
    A[:, -1] = 0
    A = A.asformat(fmt)
    for ord in (1, np.inf):
        assert cm.line_sum_norm(A, ord) == pytest.approx(spla.norm(A, ord), rel=1e-14)
    assert cm.line_sum_norm(sp.csr_matrix((4, 3)), 1) == 0.0


def layered_chain(rng, sizes, n_transient, shuffle):
    """(n, n) sparse row-stochastic P: components of `sizes` states, each strongly connected (a
    ring plus random edges inside); the first `n_transient` also move to random states of later
    components, the others are closed; states in the order `shuffle` (a permutation)."""
    import scipy.sparse as sp

    n, starts = sum(sizes), np.cumsum([0, *sizes])
    P = np.zeros((n, n))
    for k, size in enumerate(sizes):
        block = slice(starts[k], starts[k + 1])
        inner = np.roll(np.eye(size), 1, axis=1) + (rng.random((size, size)) < 0.3) * rng.random((size, size))
        P[block, block] = inner
        if k < n_transient:
            later = rng.integers(starts[k + 1], n, size=(size, 2))
            P[np.repeat(np.arange(starts[k], starts[k + 1]), 2), later.ravel()] += 0.5
    P /= P.sum(axis=1, keepdims=True)
    return sp.csr_matrix(P[np.ix_(shuffle, shuffle)])


def test_chain_components_in_topological_order_against_reachability():
    """Components, their order and closedness against the transitive closure: every edge goes
    from a component to itself or a later one, and the closed ones (no edge leaves) come last."""
    rng = np.random.default_rng(20)
    sizes = [7, 1, 12, 3, 9, 1, 5, 4]
    n = sum(sizes)
    P = layered_chain(rng, sizes, n_transient=5, shuffle=rng.permutation(n))
    reach = (P.toarray() > 0).astype(int) + np.eye(n, dtype=int)
    for _ in range(n):
        reach = ((reach @ reach) > 0).astype(int)
    comp = clu.chain_components(P)
    same = reach.astype(bool) & reach.T.astype(bool)
    assert np.array_equal(same, comp.labels[:, None] == comp.labels[None, :])
    rank = np.empty(len(comp.order), dtype=int)
    rank[comp.order] = np.arange(len(comp.order))
    i, j = P.nonzero()
    assert np.all(rank[comp.labels[i]] <= rank[comp.labels[j]])
    leaves = {comp.labels[a] for a, b in zip(i, j, strict=True) if comp.labels[a] != comp.labels[b]}
    assert set(np.flatnonzero(comp.closed)) == set(range(len(comp.order))) - leaves
    assert not comp.closed[comp.order[:-3]].any() and comp.closed[comp.order[-3:]].all()


def layered_bordered_system(rng):
    """(K, components): the bordered K = [[L^T, E], [E^T, 0]] of a shuffled layered chain with
    transient components feeding closed ones (L = I - P)."""
    import scipy.sparse as sp

    sizes = [2, 8, 1, 1, 3, 9, 2, 4, 5]
    n = sum(sizes)
    P = layered_chain(rng, sizes, n_transient=6, shuffle=rng.permutation(n))
    L = sp.eye(n, format="csr") - P
    comp = clu.chain_components(P)
    E = clu.class_indicators(comp)
    return sp.bmat([[L.T, E], [E.T, None]], format="csc"), comp


def test_block_triangular_lu_solves_the_bordered_system(monkeypatch):
    """With components factored alone from 6 states (so several blocks, small ones merged): the
    permuted K is block lower triangular over the groups, and solve gives K x = b's dense
    solution in that order."""
    monkeypatch.setattr(clu, "BLOCK_ALONE", 6)
    rng = np.random.default_rng(21)
    K, comp = layered_bordered_system(rng)
    lu = clu.BlockTriangularLU(K, comp, threads=2)
    assert len(lu.groups) >= 4
    Kp = lu.matrix.toarray()
    assert np.array_equal(Kp, K.toarray()[np.ix_(lu.perm, lu.perm)])
    for first, last in lu.groups:
        assert not Kp[first:last, last:].any()
    b = rng.normal(size=(K.shape[0], 5))
    x = lu.solve(np.asfortranarray(b[lu.perm]))
    assert_allclose(x, np.linalg.solve(Kp, b[lu.perm]), rtol=1e-10, atol=1e-12)


class CountingSolves:
    """A block factor that counts its solves."""

    def __init__(self, lu):
        self.lu, self.calls = lu, 0

    def solve(self, rhs):
        self.calls += 1
        return self.lu.solve(rhs)


def test_block_triangular_lu_skips_the_blocks_a_border_column_leaves_at_zero(monkeypatch):
    """b = [0; I] (the stationary distributions' columns): every block before the last has a zero
    right-hand side and is not solved, and x is still the dense solution (zero on those blocks,
    the classes' stationary distributions on the last); a b with rows in every block solves them
    all."""
    monkeypatch.setattr(clu, "BLOCK_ALONE", 6)
    rng = np.random.default_rng(23)
    K, comp = layered_bordered_system(rng)
    n = len(comp.labels)
    d = K.shape[0] - n
    lu = clu.BlockTriangularLU(K, comp, threads=1)
    assert len(lu.groups) >= 3
    lu.lus = [CountingSolves(f) for f in lu.lus]
    b = np.zeros((n + d, d), order="F")
    b[n:] = np.eye(d)
    x = lu.solve(b)
    assert [f.calls for f in lu.lus] == [0] * (len(lu.lus) - 1) + [1]
    assert_allclose(x, np.linalg.solve(lu.matrix.toarray(), b), rtol=1e-10, atol=1e-12)
    assert not x[: lu.groups[-1][0]].any()
    lu.solve(np.asfortranarray(rng.normal(size=(n + d, 2))))
    assert [f.calls for f in lu.lus] == [1] * (len(lu.lus) - 1) + [2]


@pytest.mark.parametrize(
    ("n_columns", "split_at"), [(40, None), (40, 13), (40, 16), (40, 0), (40, 40), (5, 3)]
)
def test_over_column_chunks_covers_every_column_once_without_straddling_the_split(
    monkeypatch, n_columns, split_at
):
    monkeypatch.setattr(clu, "SOLVE_COLUMNS", 8)
    seen = []
    clu.over_column_chunks(seen.append, n_columns, threads=1, split_at=split_at)
    columns = [j for cs in seen for j in range(*cs.indices(n_columns))]
    assert sorted(columns) == list(range(n_columns))
    assert all(0 < cs.stop - cs.start <= 8 for cs in seen)
    if split_at is not None:
        assert not any(cs.start < split_at < cs.stop for cs in seen)


@pytest.mark.parametrize("alone", [6, 10**9])
def test_range_complement_of_a_chain_with_transient_components(alone, monkeypatch):
    """A shaping operator whose chain has transient components feeding three closed ones:
    W against the dense left null space of L P, factored by blocks (components alone from 6
    states) and as one block."""
    monkeypatch.setattr(clu, "BLOCK_ALONE", alone)
    rng = np.random.default_rng(22)
    sizes = [6, 2, 9, 1, 7, 5, 3, 6]
    n = sum(sizes)
    shuffle = rng.permutation(n)
    pi = layered_chain(rng, sizes, n_transient=5, shuffle=shuffle)
    pi_omega = layered_chain(rng, sizes, n_transient=5, shuffle=shuffle)
    L = rd.shaping_operator(pi, pi_omega, rng.random(n), "paper")
    assert_complement_is_the_dense_left_null_space(L, np.linalg.qr(rng.normal(size=(n, 4)))[0])


def option_constraints(seed: int, *, terminations: bool = True, zero_x1: bool = False):
    """A factory of car-like factored constraints: 3 options with 5 parameters each, every
    sample's gradient on its option's block (some samples without gradient, option 2 with fewer
    samples than parameters), X2 = dbeta^T diag(mu1) B of low rank with a parameter no arrival
    reaches."""
    rng = np.random.default_rng(seed)
    n, r = 400, 300
    w = rng.choice([0, 1], size=n)
    w[rng.choice(n, 3, replace=False)] = 2  # option 2: 3 samples, 5 parameters
    G = np.zeros((n, 15))
    for i in range(n):
        G[i, 5 * w[i] : 5 * w[i] + 5] = rng.normal(size=5) * (rng.random(5) < 0.7)
    G[rng.choice(np.flatnonzero(w < 2), 20, replace=False)] = 0.0  # samples without gradient
    G[:, 3] = 0.0  # a parameter no gradient reaches
    if zero_x1:
        G[:] = 0.0
    mu = rng.random(n) + 0.1
    dbeta = rng.normal(size=(r, 4)) @ rng.normal(size=(4, 12))  # rank 4
    dbeta[:, 7] = 0.0
    mu1 = rng.random(r) + 0.1
    B = sp.random(r, n, density=0.02, random_state=seed, format="csr")

    def make() -> FactoredConstraints:
        idx = 5 * w[:, None] + np.arange(5)  # every entry of the option's block, zeros stored
        vals = G[np.arange(n)[:, None], idx]
        a1 = scaled_rows(
            sp.csr_matrix((vals.ravel(), idx.ravel(), np.arange(0, 5 * n + 1, 5)), shape=(n, 15)), mu
        )
        factors = (lambda: (sp.csr_matrix(dbeta), mu1, B)) if terminations else None
        return FactoredConstraints(a1, factors)

    return make


@pytest.mark.parametrize("dense_graph_max", [4096, 0])
def test_column_blocks_against_brute_force_connectivity(monkeypatch, dense_graph_max):
    import stages.method.row_space as row_space

    monkeypatch.setattr(row_space, "DENSE_GRAPH_MAX", dense_graph_max)
    make = option_constraints(2)
    A1 = make().a1
    row_block, cols = column_blocks(A1)
    dense = A1.toarray() != 0
    # brute force: two rows are linked when they share a column, to a fixed point
    reach = (dense.astype(int) @ dense.T.astype(int)) > 0
    while True:
        nxt = (reach.astype(int) @ reach.astype(int)) > 0
        if (nxt == reach).all():
            break
        reach = nxt
    has = dense.any(axis=1)
    assert np.array_equal(row_block < 0, ~has)
    for i in np.flatnonzero(has)[:60]:
        same = np.flatnonzero(reach[i] & has)
        assert set(same) == set(np.flatnonzero(row_block == row_block[i]))
        assert set(cols[row_block[i]]) == set(np.flatnonzero(dense[same].any(axis=0)))
    assert A1.nnz > np.count_nonzero(dense)  # explicit zeros, one column with nothing else
    assert len(cols) == 3 and sorted(len(c) for c in cols) == [4, 5, 5]


@pytest.mark.parametrize("dense_graph_max", [4096, 0])  # the dense and the sparse column graph
def test_column_blocks_survive_many_repeated_edges(monkeypatch, dense_graph_max):
    """256 rows on columns (0, 1) and one on (1, 2): one block of three columns (an edge counted
    256 times must not wrap around in a small integer type)."""
    import stages.method.row_space as row_space

    monkeypatch.setattr(row_space, "DENSE_GRAPH_MAX", dense_graph_max)
    rows = np.r_[np.repeat(np.arange(256), 2), 256, 256]
    cols = np.r_[np.tile([0, 1], 256), 1, 2]
    A1 = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(258, 4))
    row_block, blocks = column_blocks(A1)
    assert len(blocks) == 1 and list(blocks[0]) == [0, 1, 2]
    assert list(row_block[:257]) == [0] * 257 and row_block[257] == -1


@pytest.mark.parametrize("case", ["both", "no terminations", "zero X1"])
def test_block_qr_equals_the_svd_route(monkeypatch, case):
    """Beyond QR_ROW_SPACE_MIN points the row space comes from the block QR (row_space.py):
    the same rank, singular values and projector as the SVD of the stacked dense matrix, with
    uncovered rows, a block with fewer rows than columns and zero parameters of X2."""
    make = option_constraints(5, terminations=case != "no terminations", zero_x1=case == "zero X1")
    svd_route = rd.row_space_of(make(), rank_tol=1e-10)
    monkeypatch.setattr(rd, "QR_ROW_SPACE_MIN", 10)
    block_route = rd.row_space_of(make(), rank_tol=1e-10)
    expected_rank = {"both": 4 + 5 + 3 + 4, "no terminations": 4 + 5 + 3, "zero X1": 4}[case]
    assert block_route.rank == svd_route.rank == expected_rank
    assert len(block_route.singular_values) == len(svd_route.singular_values)
    assert_allclose(block_route.singular_values, svd_route.singular_values, rtol=1e-10, atol=1e-13)
    assert_allclose(block_route.q @ block_route.q.T, svd_route.q @ svd_route.q.T, atol=1e-12)
    assert_allclose(block_route.q.T @ block_route.q, np.eye(expected_rank), atol=1e-12)
    # X1's spectrum exactly from the blocks' R factors; X2's from its Gram matrix (above 1e-7)
    assert_allclose(block_route.singular_values_x1, svd_route.singular_values_x1, rtol=1e-10, atol=1e-13)
    if case != "no terminations":
        big = svd_route.singular_values_x2 > 1e-7 * svd_route.singular_values_x2[0]
        assert_allclose(block_route.singular_values_x2[big], svd_route.singular_values_x2[big], rtol=1e-8)
    assert (block_route.nullity_x1, block_route.nullity_x2, block_route.pinned) == (
        svd_route.nullity_x1,
        svd_route.nullity_x2,
        svd_route.pinned,
    )


@pytest.mark.parametrize("width", [4, 6])  # option blocks side by side, and overlapping ranges
def test_termination_columns_from_column_ranges_equal_the_sparse_route(monkeypatch, width):
    """dbeta given as the SparseRows of dense features (each arrival on its option's columns
    start_w .. start_w + m - 1) is formed range by range; the same row space as the same dbeta
    as CSR (column slices) and as the SVD route, with a range no arrival uses."""
    from stages.method.derivatives import SparseRows
    from stages.method.row_space import column_ranges

    rng = np.random.default_rng(11)
    make = option_constraints(6)
    a1 = make().a1
    n, r = a1.shape[0], 250
    w = rng.choice([0, 2], size=r)  # option 1's range: no arrival
    idx = (4 * w[:, None] + np.arange(width)).astype(np.int32)  # width 6: ranges overlap
    vals = rng.normal(size=(r, 3)) @ rng.normal(size=(3, width))
    vals[:, 1] = 0.0  # a column within every range that stays zero
    rows = SparseRows(idx, vals, 4 * 2 + width)
    mu1, B = rng.random(r) + 0.1, sp.random(r, n, density=0.02, random_state=3, format="csr")
    assert column_ranges(rows) is not None and column_ranges(SparseRows(idx[:, ::-1], vals, 14)) is None
    csr = rows.to_csr()

    def factored(dbeta):
        return FactoredConstraints(a1.copy(), lambda: (dbeta, mu1, B))

    svd_route = rd.row_space_of(factored(csr), rank_tol=1e-10)
    monkeypatch.setattr(rd, "QR_ROW_SPACE_MIN", 10)
    by_ranges, by_slices = (rd.row_space_of(factored(d), rank_tol=1e-10) for d in (rows, csr))
    for got in (by_ranges, by_slices):
        assert got.rank == svd_route.rank
        assert_allclose(got.singular_values, svd_route.singular_values, rtol=1e-10, atol=1e-13)
        assert_allclose(got.q @ got.q.T, svd_route.q @ svd_route.q.T, atol=1e-12)
    assert_allclose(by_ranges.singular_values_x2, by_slices.singular_values_x2, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("density", [0.02, 0.6])  # the sparse and the dense product
def test_termination_gradient_condition_against_a_naive_product(density):
    import scipy.sparse as sp

    rng = np.random.default_rng(6)
    r, k, n = 30, 10, 25
    dbeta = sp.csr_matrix(rng.normal(size=(r, k)) * (rng.random((r, k)) < density))
    mu1, B = rng.random(r), sp.csr_matrix(rng.normal(size=(r, n)) * (rng.random((r, n)) < 0.2))
    X2 = p1.termination_gradient_condition(dbeta, mu1, B)
    assert isinstance(X2, np.ndarray) == (density > p1.DENSE_PRODUCT_DENSITY)
    X2 = X2 if isinstance(X2, np.ndarray) else X2.toarray()
    naive = np.zeros((k, n))
    for row in range(r):
        naive += mu1[row] * np.outer(dbeta.toarray()[row], B.toarray()[row])
    assert_allclose(X2, naive, atol=1e-12)


def test_backward_error_is_the_normwise_formula_column_by_column():

    rng = np.random.default_rng(3)
    K = sp.random(30, 30, density=0.3, random_state=4, format="csr") + sp.eye(30)
    b = rng.standard_normal((30, 4))
    x = np.linalg.solve(K.toarray(), b) + 1e-6 * rng.standard_normal((30, 4))
    r = b - K @ x
    k_norm = max(np.abs(K.toarray()).sum(axis=1))
    naive = max(
        np.max(np.abs(r[:, j])) / (k_norm * np.max(np.abs(x[:, j])) + np.max(np.abs(b[:, j])))
        for j in range(4)
    )
    got = cm.backward_error(float(spla.norm(K, np.inf)), x, r, np.abs(b).max(axis=0))
    assert got == pytest.approx(naive, rel=1e-12)
    assert got > cm.REFINE_ABOVE  # a perturbed solution is refined
    exact = np.linalg.solve(K.toarray(), b)
    assert cm.backward_error(k_norm, exact, b - K @ exact, np.abs(b).max(axis=0)) < cm.REFINE_ABOVE


def test_compact_columns_in_place_equals_fancy_indexing():
    from stages.method.row_space import _compact_columns

    A = np.asfortranarray(np.random.default_rng(1).normal(size=(7, 9)))
    keep = np.array([1, 0, 0, 1, 1, 0, 1, 0, 1], dtype=bool)
    expected = A[:, keep].copy()
    got = _compact_columns(A, keep)
    assert np.shares_memory(got, A) and got.flags.f_contiguous
    np.testing.assert_array_equal(got, expected)


def test_block_matrix_of_padded_rows_equals_the_dense_submatrix():
    """Rows stored exactly on their block's columns (padded CSR) are copied as they are; other
    layouts (a stored column outside the block list, unequal rows) take the general path."""
    from stages.method.row_space import _block_matrix, _stores_exactly

    rng = np.random.default_rng(12)
    n, m = 40, 3
    w = rng.integers(0, 2, n)
    idx = w[:, None] * m + np.arange(m)
    A1 = sp.csr_matrix((rng.normal(size=n * m), idx.ravel(), np.arange(0, n * m + 1, m)), shape=(n, 2 * m))
    for c in (0, 1):
        rows, cols = np.flatnonzero(w == c), np.arange(c * m, c * m + m)
        assert _stores_exactly(A1, rows, cols, step=7)
        got = _block_matrix(A1, rows, cols)
        assert got.flags.f_contiguous
        assert_allclose(got, A1.toarray()[rows][:, cols], rtol=0, atol=0)
    rows = np.flatnonzero(w == 0)
    assert not _stores_exactly(A1, rows, np.array([0, 1, 3]), step=7)
    ragged = A1.copy()
    ragged.data[idx.ravel() == 1] = 0.0
    ragged.eliminate_zeros()
    assert not _stores_exactly(ragged, rows, np.array([0, 2]), step=7)
    assert_allclose(_block_matrix(ragged, rows, np.array([0, 2])), ragged.toarray()[rows][:, [0, 2]], atol=0)


def test_chunked_solve_and_residual_against_dense_algebra(monkeypatch):
    """Columns solved SOLVE_COLUMNS at a time equal a dense solve, whatever the chunk size, and
    the chunked residual equals b - K x formed densely."""
    import scipy.sparse.linalg as spla

    rng = np.random.default_rng(13)
    m, c = 60, 23
    K = sp.random(m, m, density=0.08, random_state=4, format="csc") + sp.eye(m, format="csc") * 3.0
    b = np.asfortranarray(rng.normal(size=(m, c)))
    lu = spla.splu(K)
    exact = np.linalg.solve(K.toarray(), b)
    for chunk in (1, 5, 32):
        monkeypatch.setattr(clu, "SOLVE_COLUMNS", chunk)
        x = clu.solve_by_chunks(lu, b)
        assert x.flags.f_contiguous and x.shape == b.shape
        assert_allclose(x, exact, rtol=1e-12, atol=1e-13)
        residual = b.copy(order="F")
        cm.subtract_product(K, x, residual)
        assert_allclose(residual, b - K.toarray() @ x, rtol=0, atol=1e-13)


def test_threaded_chunked_solves_equal_one_thread_bit_for_bit(monkeypatch):
    import scipy.sparse.linalg as spla

    rng = np.random.default_rng(14)
    m, c = 400, 70
    K = sp.random(m, m, density=0.02, random_state=5, format="csc") + sp.eye(m, format="csc") * 3.0
    b = np.asfortranarray(rng.normal(size=(m, c)))
    lu = spla.splu(K)
    monkeypatch.setattr(clu, "SOLVE_COLUMNS", 8)
    one = clu.solve_by_chunks(lu, b, threads=1)
    for threads in (2, 3):
        np.testing.assert_array_equal(clu.solve_by_chunks(lu, b, threads=threads), one)
    assert_allclose(one, np.linalg.solve(K.toarray(), b), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("condition", [1e2, 1e4, 1e8])
def test_orthonormal_columns_span_the_columns_and_are_orthonormal(condition, monkeypatch):
    """SVQB (shifted first beyond the Gram matrix's reach, cond 1e8): against the projector of a
    Householder QR, with singular values spread over `condition`, to eps * condition (how well
    any backward-stable basis fixes the direction of the smallest singular value); in row blocks
    of 700, the last one shorter."""
    monkeypatch.setattr(cm, "ROW_BLOCK", 700)
    rng = np.random.default_rng(15)
    n, c = 3000, 12
    U = np.linalg.qr(rng.normal(size=(n, c)))[0]
    V = np.linalg.qr(rng.normal(size=(c, c)))[0]
    B = np.asfortranarray(U @ np.diag(np.geomspace(1.0, 1.0 / condition, c)) @ V.T)
    Qr = np.linalg.qr(B)[0]
    W = cm.orthonormal_columns(B.copy(order="F"))
    assert W.shape == (n, c)
    assert_allclose(W.T @ W, np.eye(c), atol=1e-13)
    assert_allclose(W @ (W.T @ U), Qr @ (Qr.T @ U), atol=max(1e-12, 50 * np.finfo(float).eps * condition))


@pytest.mark.parametrize("condition", [1e6, 1e9, 1e12])
def test_orthonormal_columns_of_badly_scaled_ill_conditioned_columns_without_householder(
    condition, monkeypatch
):
    """Columns scaled from 1e-1 to 1e10 (as phase 2's solutions at 935,289 car points) over
    singular values spread across `condition` (beyond the Gram matrix's reach from 1e5 on): the
    scaled and shifted passes give W orthonormal to rounding level with every column of B in
    its span to rounding level (the backward error of a Householder QR), without falling back
    to Householder (made to fail here)."""
    rng = np.random.default_rng(17)
    n, c = 4000, 14
    U = np.linalg.qr(rng.normal(size=(n, c)))[0]
    V = np.linalg.qr(rng.normal(size=(c, c)))[0]
    scales = np.geomspace(1e-1, 1e10, c)[rng.permutation(c)]
    B = np.asfortranarray(U @ np.diag(np.geomspace(1.0, 1.0 / condition, c)) @ V.T * scales)

    def no_householder(*args, **kwargs):
        raise AssertionError("Householder fallback used")

    monkeypatch.setattr(rd.scipy.linalg, "qr", no_householder)
    W = cm.orthonormal_columns(B.copy(order="F"))
    assert W.shape == (n, c)
    assert_allclose(W.T @ W, np.eye(c), atol=1e-13)
    leftover = np.linalg.norm(B - W @ (W.T @ B), axis=0) / np.linalg.norm(B, axis=0)
    assert leftover.max() < 1e-13


def test_orthonormal_columns_fall_back_to_householder_for_rank_deficient_columns():
    """A column that repeats another one (B numerically rank-deficient): the Gram matrix stays
    out of reach after the shifted pass, and the Householder QR of B gives W, orthonormal with
    B's columns in its span."""
    rng = np.random.default_rng(18)
    B = rng.normal(size=(500, 6))
    B[:, 4] = B[:, 1] * 3.0
    W = cm.orthonormal_columns(np.asfortranarray(B))
    assert_allclose(W.T @ W, np.eye(6), atol=1e-13)
    assert np.linalg.norm(B - W @ (W.T @ B)) < 1e-12 * np.linalg.norm(B)


def test_solve_refined_builds_solves_and_refines_chunk_by_chunk(monkeypatch):
    """Against a dense solve, for any chunk size and number of threads (bitwise equal across
    threads), with the right-hand sides built column by column on demand."""
    import scipy.sparse.linalg as spla

    rng = np.random.default_rng(16)
    m, c = 300, 45
    K = (sp.random(m, m, density=0.03, random_state=6, format="csc") + sp.eye(m, format="csc") * 2.0).tocsc()
    b = rng.normal(size=(m, c))
    lu = spla.splu(K)
    exact = np.linalg.solve(K.toarray(), b)
    built = []

    def columns(cs):
        built.append(cs)
        return np.asfortranarray(b[:, cs])

    for chunk in (1, 7, 32):
        monkeypatch.setattr(clu, "SOLVE_COLUMNS", chunk)
        one = cm.solve_refined(lu, K, columns, c, threads=1)
        assert one.flags.f_contiguous and one.shape == (m, c)
        assert_allclose(one, exact, rtol=1e-12, atol=1e-13)
        np.testing.assert_array_equal(cm.solve_refined(lu, K, columns, c, threads=3), one)
    assert max(len(range(*cs.indices(c))) for cs in built) <= 32


@pytest.mark.parametrize(("r", "c", "d"), [(10, 4, 3), (10, 9, 5), (6, 6, 2), (5, 0, 4)])
def test_combine_in_place_equals_the_product_beside_the_stationary_columns(monkeypatch, r, c, d):
    """[sol[:n, :r] C, sol[:n, r:]] written over sol (also when the target and source columns
    overlap, c + d > r), in row blocks smaller than n."""
    monkeypatch.setattr(cm, "ROW_BLOCK", 7)
    rng = np.random.default_rng(17)
    n = 40
    sol = np.asfortranarray(rng.normal(size=(n + d, r + d)))
    C = rng.normal(size=(r, c))
    expected = np.hstack([sol[:n, :r] @ C, sol[:n, r:]])
    assert_allclose(cm.combine_in_place(sol, C, n=n, r=r), expected, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("order", ["C", "F"])
def test_touched_zeros_are_writable_zeros_of_the_shape_and_order(order):
    from stages.common.arrays import touched_zeros

    z = touched_zeros((37, 5), order=order)
    assert z.shape == (37, 5) and z.dtype == np.float64 and z.flags.writeable and z.flags.owndata
    assert z.flags.c_contiguous if order == "C" else z.flags.f_contiguous
    assert not np.any(z) and not np.signbit(z).any()
