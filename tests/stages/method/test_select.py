"""Select's kernels against dense per-trajectory matrices, and the trace weights against a
numerical optimiser on the unit sphere."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import minimize

from stages.common.errors import UserError
from stages.method import select as sel
from stages.method.policies import (
    LinearBoltzmann,
    LinearGaussian,
    LinearSigmoid,
    rbf_features,
    tabular_boltzmann,
    uniform_grid,
)
from tests.exact import finite_difference_gradient, finite_difference_hessian


def naive_matrices(model, x, w, s, a, traj, N):
    """Dense M_tau = g g^T + H per trajectory by explicit loops."""
    k = model.n_params
    G = model.grad_log_prob(x, w, s, a).dense()
    H = model.hess_log_prob(x, w, s, a)
    Ms = []
    for tau in range(N):
        steps = np.flatnonzero(traj == tau)
        g = G[steps].sum(axis=0)
        Hs = sum((H.dense(i) for i in steps), np.zeros((k, k)))
        Ms.append(np.outer(g, g) + Hs)
    return np.array(Ms)


MODELS = {
    "linear-boltzmann": LinearBoltzmann(np.random.default_rng(9).normal(size=(5, 2)), 2, 3),
    "tabular-boltzmann": tabular_boltzmann(5, 2, 3, 0.5),
    # rank-one Hessians, with a zero feature so that some parameters stay inactive
    "linear-gaussian": LinearGaussian(
        np.hstack(
            [
                rbf_features(np.random.default_rng(10).uniform(-1, 1, (5, 2)), uniform_grid(2), 0.6),
                np.zeros((5, 1)),
            ]
        ),
        2,
        0.2,
    ),
    "linear-sigmoid": LinearSigmoid(np.random.default_rng(11).normal(size=(5, 3)), 2),
}


def choices(model, rng, T):
    if isinstance(model, LinearGaussian):
        return rng.normal(size=T)
    return rng.integers(2 if isinstance(model, LinearSigmoid) else model.n_actions, size=T)


@pytest.mark.parametrize("name", sorted(MODELS))
@pytest.mark.parametrize("dense_max", [10_000, 0])
@pytest.mark.parametrize("chunk_entries", [4_000_000, 40])
@pytest.mark.parametrize("stack_max", [50_000_000, 0])  # 0: Frobenius norms without the stack
def test_trajectory_hessians_against_dense_loop(name, dense_max, chunk_entries, stack_max, monkeypatch):
    """Traces, Frobenius norms and extreme eigenvalues of the per-trajectory matrices against
    dense matrices summed by loops; small chunks force several padded length batches, and one
    trajectory has no step at all."""
    monkeypatch.setattr(sel, "DENSE_EIG_MAX", dense_max)  # 0 forces the Lanczos path
    monkeypatch.setattr(sel, "CHUNK_ENTRIES", chunk_entries)
    monkeypatch.setattr(sel, "STACK_MAX", stack_max)
    model = MODELS[name]
    rng = np.random.default_rng(0)
    N, T = 5, 23
    traj = np.sort(rng.integers(N - 1, size=T))  # trajectory N - 1 has no step
    w, s, a = rng.integers(2, size=T), rng.integers(5, size=T), choices(model, rng, T)
    x = rng.normal(size=model.n_params)
    th = sel.trajectory_hessians(model.grad_log_prob(x, w, s, a), model.hess_log_prob(x, w, s, a), traj, N)
    Ms = naive_matrices(model, x, w, s, a, traj, N)
    active = np.flatnonzero(np.abs(Ms).sum(axis=(0, 1)) > 0)
    Ms_a = Ms[:, active][:, :, active]
    assert th.n_params >= len(active)
    assert_allclose(th.traces(), np.trace(Ms, axis1=1, axis2=2), atol=1e-10)
    assert_allclose(th.frobenius_sq(), (Ms**2).sum(axis=(1, 2)), rtol=1e-10)
    c = rng.normal(size=N)
    ev = np.linalg.eigvalsh(np.einsum("t,tij->ij", c, Ms_a))
    lo, hi = th.extreme_eigenvalues(c)
    # the inactive parameters add exact zero eigenvalues, which the active restriction drops
    assert_allclose([lo, hi], [min(ev[0], 0) if th.n_params > len(active) else ev[0], ev[-1]], atol=1e-7)


def test_length_batches_cover_every_trajectory_once_within_the_budget(monkeypatch):
    monkeypatch.setattr(sel, "CHUNK_ENTRIES", 30)
    lengths = np.array([5, 0, 3, 9, 1, 3, 2, 40])
    batches = sel.length_batches(lengths, 2)
    assert sorted(np.concatenate(batches).tolist()) == list(range(8))
    for b in batches:
        assert len(b) == 1 or len(b) * max(lengths[b].max(), 1) * 2 <= 30


def test_hessian_summary_and_baselines_against_naive():
    rng = np.random.default_rng(1)
    model = LinearBoltzmann(rng.normal(size=(4, 2)), 1, 3)
    N, T, p = 5, 30, 3
    traj = np.sort(rng.integers(N, size=T))
    traj[:N] = np.arange(N)
    traj.sort()
    w, s, a = np.zeros(T, dtype=int), rng.integers(4, size=T), rng.integers(3, size=T)
    x = rng.normal(size=model.n_params)
    th = sel.trajectory_hessians(model.grad_log_prob(x, w, s, a), model.hess_log_prob(x, w, s, a), traj, N)
    Ms = naive_matrices(model, x, w, s, a, traj, N)
    returns = rng.normal(size=(N, p))
    frob = (Ms**2).sum(axis=(1, 2))
    for kind, b in (
        ("none", np.zeros(p)),
        ("mean", returns.mean(axis=0)),
        ("weighted", (frob[:, None] * returns).sum(axis=0) / frob.sum()),
    ):
        hs = sel.hessian_summary(th, returns, baseline_kind=kind)
        assert_allclose(hs.baseline, b, rtol=1e-10, atol=1e-14)
        for i in range(p):
            Hi = np.einsum("t,tij->ij", (returns[:, i] - b[i]) / N, Ms)
            ev = np.linalg.eigvalsh(Hi)
            assert_allclose(hs.trace[i], np.trace(Hi), atol=1e-10)
            assert_allclose([hs.eig_min[i], hs.eig_max[i]], [ev[0], ev[-1]], atol=1e-9)


def test_classify_rules():
    lo = np.array([-2.0, -1.0, 0.0, -1e-9, -3.0, 0.0])
    hi = np.array([-1.0, 2.0, 1.0, 1.0, 1.0, 0.0])
    strict = sel.classify(lo, hi, rule="strict", tol=1e-6)
    assert strict.tolist() == [sel.NSD, sel.INDEFINITE, sel.PSD, sel.PSD, sel.INDEFINITE, sel.ZERO]
    dominant = sel.classify(lo, hi, rule="dominant", tol=0)
    assert dominant.tolist() == [sel.NSD, sel.PSD, sel.PSD, sel.PSD, sel.NSD, sel.ZERO]


def test_common_sign():
    N, P, Z, X = sel.NSD, sel.PSD, sel.ZERO, sel.INDEFINITE
    ct = np.array([N, P, N, Z, X, P])
    cv = np.array([N, P, P, P, N, Z])
    assert sel.common_sign(ct, cv, "both").tolist() == [1, -1, 0, -1, 0, -1]
    assert sel.common_sign(ct, cv, "theta").tolist() == [1, -1, 1, 1, 0, -1]
    assert sel.common_sign(ct, cv, "vartheta").tolist() == [1, -1, -1, -1, 1, 1]


@pytest.mark.parametrize("seed", range(4))
def test_trace_weights_solve_the_unit_norm_problem(seed):
    rng = np.random.default_rng(seed)
    tt, tv = -np.abs(rng.normal(size=5)) * 10, -np.abs(rng.normal(size=5)) * 0.01
    w = sel.trace_weights(tt, tv)
    lt, lv = 1 / np.linalg.norm(tt), 1 / np.linalg.norm(tv)

    def objective(x):
        u = x / np.linalg.norm(x)
        return lt * u @ tt + lv * u @ tv

    best = min(
        (minimize(objective, rng.normal(size=5), method="BFGS") for _ in range(5)), key=lambda r: r.fun
    )
    assert_allclose(np.linalg.norm(w), 1.0, rtol=1e-12)
    assert_allclose(objective(w), best.fun, atol=1e-8)
    assert_allclose(w, best.x / np.linalg.norm(best.x), atol=1e-4)
    # no termination parameters: w = -tr_theta / ||tr_theta||
    assert_allclose(sel.trace_weights(tt, np.zeros(5)), -tt / np.linalg.norm(tt), rtol=1e-12)
    with pytest.raises(UserError):
        sel.trace_weights(np.zeros(5), np.zeros(5))


def test_select_reward_signs_weights_and_no_survivor():
    psi = np.eye(4)
    hs = sel.HessianSummary(
        trace=np.array([-1.0, 2.0, -3.0, 0.5]),
        eig_min=np.array([-2.0, 0.0, -1.0, -1.0]),
        eig_max=np.array([-0.5, 3.0, 1.0, 1.0]),
        baseline=np.zeros(4),
    )
    zero = sel.HessianSummary(
        trace=np.zeros(4), eig_min=np.zeros(4), eig_max=np.zeros(4), baseline=np.zeros(4)
    )
    out = sel.select_reward(psi, hs, zero, rule="strict", tol=1e-6, hessian="both")
    assert out.kept.tolist() == [True, True, False, False]
    assert out.sign.tolist() == [1, -1, 0, 0]
    expected = -np.array([-1.0, -2.0]) / np.linalg.norm([1.0, 2.0])
    assert_allclose(out.weight[:2], expected)
    assert_allclose(out.reward, psi @ (out.sign * out.weight))
    indefinite = sel.HessianSummary(
        trace=np.ones(4), eig_min=-np.ones(4), eig_max=np.ones(4), baseline=np.zeros(4)
    )
    with pytest.raises(UserError, match="no reward feature survived"):
        sel.select_reward(psi, indefinite, zero, rule="strict", tol=1e-6, hessian="both")


def summary(trace, eig_min, eig_max) -> sel.HessianSummary:
    return sel.HessianSummary(
        trace=np.asarray(trace, float),
        eig_min=np.asarray(eig_min, float),
        eig_max=np.asarray(eig_max, float),
        baseline=np.zeros(len(trace)),
    )


def test_scalarised_sign_agrees_where_both_agree_and_lets_the_larger_scaled_block_decide():
    """diag(H_theta / ||tr_theta||, H_vartheta / ||tr_vartheta||) under the dominant rule, the
    blocks' eigenvalues written out: a feature keeps the common sign where the two Hessians agree,
    and where they are opposite the sign of the block whose scaled extreme eigenvalue is larger."""
    # traces [3, 4] (norm 5) and [0.03, 0.04] (norm 0.05): lambda 1/5 and 20
    theta = summary([3.0, -4.0, 3.0, -4.0], [-1.0, -4.0, -1.0, -4.0], [3.0, 1.0, 3.0, 1.0])
    vartheta = summary([0.03, -0.04, -0.04, 0.03], [-0.01, -0.04, -0.04, -0.01], [0.03, 0.01, 0.01, 0.03])
    # 0: both PSD -> flip; 1: both NSD -> keep;
    # 2: theta PSD (scaled [-0.2, 0.6]), vartheta NSD (scaled [-0.8, 0.2]): -0.8 wins -> keep;
    # 3: theta NSD (scaled [-0.8, 0.2]), vartheta PSD (scaled [-0.2, 0.6]): -0.8 wins -> keep
    assert sel.scalarised_sign(theta, vartheta).tolist() == [-1, 1, 1, 1]
    # a zero termination Hessian (vartheta's traces all zero): theta's own dominant sign
    zero = summary(np.zeros(4), np.zeros(4), np.zeros(4))
    ct = sel.classify(theta.eig_min, theta.eig_max, rule="dominant", tol=0)
    assert sel.scalarised_sign(theta, zero).tolist() == sel.common_sign(ct, ct, "theta").tolist()
    # every feature decided, none discarded: the default test has no dead end
    out = sel.select_reward(np.eye(4), theta, vartheta, rule="dominant", tol=1e-6, hessian="both")
    assert out.kept.all()
    d = sel.disagreements(out.class_theta, out.class_vartheta, out.sign)
    assert d == {"opposite": 2, "decided_by_theta": 1, "decided_by_vartheta": 1}


@pytest.mark.parametrize("rule", ["strict", "dominant"])
@pytest.mark.parametrize("hessian", ["theta", "vartheta", "both"])
def test_no_survivor_hint_never_suggests_the_value_in_force(rule, hessian):
    indefinite = summary(np.ones(3), -np.ones(3), np.ones(3))
    c = sel.classify(indefinite.eig_min, indefinite.eig_max, rule="strict", tol=1e-6)
    message = sel.no_survivor_message(c, c, rule=rule, hessian=hessian)
    assert f"--hessian {hessian}" not in message
    assert f"--definiteness {rule}" not in message
    assert "--hessian" in message
    assert ("--definiteness dominant" in message) == (rule == "strict")
    with pytest.raises(UserError, match="--hessian theta" if hessian != "theta" else "--hessian both"):
        sel.select_reward(np.eye(3), indefinite, indefinite, rule="strict", tol=1e-6, hessian=hessian)


def test_stacked_matrices_and_chunked_eigenvalues_against_naive(monkeypatch):
    monkeypatch.setattr(sel, "CHUNK_ENTRIES", 7 * 36)  # steps summed in chunks that do not divide T
    rng = np.random.default_rng(3)
    model = LinearBoltzmann(rng.normal(size=(5, 2)), 2, 3)
    N, T = 6, 40
    traj = np.sort(np.concatenate([np.arange(N), rng.integers(N, size=T - N)]))
    w, s, a = rng.integers(2, size=T), rng.integers(5, size=T), rng.integers(3, size=T)
    x = rng.normal(size=model.n_params)
    th = sel.trajectory_hessians(model.grad_log_prob(x, w, s, a), model.hess_log_prob(x, w, s, a), traj, N)
    Ms = naive_matrices(model, x, w, s, a, traj, N)
    assert_allclose(th.stack, Ms, atol=1e-12)
    coef = rng.normal(size=(N, 11))
    coef[:, 4] = 0.0
    many = th.extreme_eigenvalues_many(coef, chunk=3)  # chunks that do not divide p
    for i in range(11):
        ev = np.linalg.eigvalsh(np.einsum("t,tij->ij", coef[:, i], Ms))
        expected = [0.0, 0.0] if i == 4 else [ev[0], ev[-1]]
        assert_allclose(many[i], expected, atol=1e-9)


@pytest.mark.parametrize("chunk_entries", [4_000_000, 12])  # 12: batches of one, Gram row blocks
def test_boltzmann_rbf_trajectory_sums_against_per_point_loop_and_finite_differences(
    chunk_entries, monkeypatch
):
    """One option, two actions, RBF features (the continuous imported case): the per-trajectory
    matrices M_tau = g g^T + H_tau that select accumulates from the Hessians' closed-form factors
    (never a per-point block) equal (a) a naive loop summing each point's dense
    -(diag(pi) - pi pi^T) (x) phi phi^T and (b) finite differences of sum_t log pi(a_t|s_t) over
    each trajectory; traces, Frobenius norms (by the Gram matrices, tiled) and extreme
    eigenvalues likewise, with trajectories of unequal length."""
    monkeypatch.setattr(sel, "CHUNK_ENTRIES", chunk_entries)
    monkeypatch.setattr(sel, "STACK_MAX", 0)  # Frobenius norms by the Gram matrices
    rng = np.random.default_rng(21)
    phi = rbf_features(rng.uniform(-1, 1, (14, 2)), uniform_grid(2), 0.8)  # (14, 5): a point per step
    model = LinearBoltzmann(phi, 1, 2, 0.9)
    x = rng.normal(size=model.n_params)
    traj = np.repeat(np.arange(4), [2, 7, 1, 4])
    N, T = 4, len(traj)
    w, s, a = np.zeros(T, dtype=int), np.arange(T), rng.integers(2, size=T)
    th = sel.trajectory_hessians(model.grad_log_prob(x, w, s, a), model.hess_log_prob(x, w, s, a), traj, N)
    assert th.n_params == model.n_params
    pi = model.probs(x, w, s)
    loop, fd = [], []
    for tau in range(N):
        steps = np.flatnonzero(traj == tau)
        H, g = np.zeros((10, 10)), np.zeros(10)
        for t in steps:  # parameter (j, b) at 2 j + b
            cov = np.diag(pi[t]) - np.outer(pi[t], pi[t])
            H -= np.kron(np.outer(phi[t], phi[t]), cov) / 0.9**2
            g += np.kron(phi[t], np.eye(2)[a[t]] - pi[t]) / 0.9
        loop.append(np.outer(g, g) + H)

        def loglik(y, steps=steps):
            return model.log_prob(y, w[steps], s[steps], a[steps]).sum()

        g_fd = finite_difference_gradient(loglik, x)
        fd.append(np.outer(g_fd, g_fd) + finite_difference_hessian(loglik, x))
    loop, fd = np.array(loop), np.array(fd)
    assert_allclose(loop, fd, atol=1e-6)
    assert_allclose(th.stack, loop, atol=1e-12)
    assert_allclose(th.traces(), np.trace(loop, axis1=1, axis2=2), rtol=1e-12)
    assert_allclose(th.frobenius_sq(), (loop**2).sum(axis=(1, 2)), rtol=1e-12)
    H_only = loop - np.einsum("ti,tj->tij", th.g, th.g)
    assert_allclose(th.hessian_frobenius_sq(), (H_only**2).sum(axis=(1, 2)), rtol=1e-12)
    c = rng.normal(size=N)
    ev = np.linalg.eigvalsh(np.einsum("t,tij->ij", c, loop))
    monkeypatch.setattr(sel, "DENSE_EIG_MAX", 0)  # Lanczos on the implicit operator
    assert_allclose(th.extreme_eigenvalues(c), [ev[0], ev[-1]], atol=1e-8)


def test_no_survivor_message_in_full():
    """The one line of a dead end, word for word: each Hessian's classes counted, then only the
    options not in force."""
    ct = np.array([sel.INDEFINITE, sel.INDEFINITE, sel.PSD, sel.ZERO])
    cv = np.array([sel.NSD, sel.INDEFINITE, sel.INDEFINITE, sel.INDEFINITE])
    assert sel.no_survivor_message(ct, cv, rule="strict", hessian="both") == (
        "no reward feature survived the Hessian test (theta classes {'zero': 1, 'nsd': 0, 'psd': 1, "
        "'indefinite': 2}; vartheta classes {'zero': 0, 'nsd': 1, 'psd': 0, 'indefinite': 3}): try "
        "--definiteness dominant, a larger --definiteness-tol, --hessian theta, --hessian vartheta"
    )
    assert sel.no_survivor_message(ct, cv, rule="dominant", hessian="vartheta") == (
        "no reward feature survived the Hessian test (vartheta classes {'zero': 0, 'nsd': 1, 'psd': 0, "
        "'indefinite': 3}): try --hessian both, --hessian theta"
    )
    assert sel.no_survivor_message(ct, cv, rule="dominant", hessian="theta").endswith(
        "try --hessian both, --hessian vartheta"
    )


def test_dense_block_hessians_frobenius_norms_against_a_loop():
    """General dense blocks (`HessianBlocks`, the class no policy here builds but select accepts):
    ||H_tau||_F^2 of the summed blocks per trajectory, the last trajectory without a step."""
    from stages.method.derivatives import HessianBlocks

    rng = np.random.default_rng(12)
    N, T, m, k = 4, 9, 3, 6
    idx = np.array([rng.choice(k, m, replace=False) for _ in range(T)])
    blocks = rng.normal(size=(T, m, m))
    traj = np.sort(rng.integers(N - 1, size=T))
    th = sel.TrajectoryHessians(g=rng.normal(size=(N, k)), hess=HessianBlocks(idx, blocks, k), step_traj=traj)
    dense = np.zeros((N, k, k))
    for t in range(T):
        dense[traj[t]][np.ix_(idx[t], idx[t])] += blocks[t]
    assert_allclose(th.hessian_frobenius_sq(), (dense**2).sum(axis=(1, 2)), rtol=1e-12)


def test_extreme_eigenvalues_by_lanczos_are_the_dense_ones_reproducibly(monkeypatch):
    """Beyond DENSE_EIG_MAX active parameters: Lanczos to 1e-10 from a fixed start, the same
    numbers on every call, the dense eigenvalues where ARPACK does not converge; a zero
    combination, and a single parameter, exactly."""
    model = MODELS["linear-boltzmann"]
    rng = np.random.default_rng(13)
    N, T = 4, 30
    traj = np.sort(rng.integers(N, size=T))
    w, s, a = rng.integers(2, size=T), rng.integers(5, size=T), rng.integers(3, size=T)
    x = rng.normal(size=model.n_params)
    th = sel.trajectory_hessians(model.grad_log_prob(x, w, s, a), model.hess_log_prob(x, w, s, a), traj, N)
    c = rng.normal(size=N)
    ev = np.linalg.eigvalsh(th.combination_dense(c))
    monkeypatch.setattr(sel, "DENSE_EIG_MAX", 0)
    first = th.extreme_eigenvalues(c)
    assert_allclose(first, [ev[0], ev[-1]], rtol=1e-8, atol=1e-8)
    assert [th.extreme_eigenvalues(c) for _ in range(3)] == [first] * 3
    assert th.extreme_eigenvalues(np.zeros(N)) == (0.0, 0.0)

    def no_convergence(*args, **kwargs):
        raise sel.spla.ArpackNoConvergence("no", None, None)

    monkeypatch.setattr(sel.spla, "eigsh", no_convergence)
    assert th.extreme_eigenvalues(c) == (float(ev[0]), float(ev[-1]))
    monkeypatch.setattr(sel, "DENSE_EIG_MAX", 400)
    one = sel.TrajectoryHessians(g=np.array([[2.0], [1.0]]), hess=_NoSteps(), step_traj=np.zeros(0, np.int64))
    assert one.extreme_eigenvalues(np.array([1.0, -2.0])) == (2.0, 2.0)  # 1 x 2^2 - 2 x 1^2: one parameter


class _NoSteps:
    """Per-step Hessians of no step at all (a trajectory sum g g^T alone)."""

    idx = np.zeros((0, 1), np.int64)

    def weighted_sum(self, d):
        return np.zeros((1, 1))

    def traces(self):
        return np.zeros(0)


def test_length_batches_are_as_large_as_the_budget_allows(monkeypatch):
    """Each batch takes the next (longer) trajectory unless the padded size would exceed the budget;
    a trajectory alone above the budget is a batch of its own; a budget met exactly is kept."""
    monkeypatch.setattr(sel, "CHUNK_ENTRIES", 30)
    lengths = np.array([5, 0, 3, 9, 1, 3, 2, 40, 5])
    batches = sel.length_batches(lengths, 2)
    order = np.argsort(lengths, kind="stable")
    assert np.concatenate(batches).tolist() == order.tolist()
    for b, nxt in zip(batches, batches[1:], strict=False):
        longest = max(lengths[b].max(), 1)
        assert len(b) * longest * 2 <= 30
        grown = np.concatenate([b, nxt[:1]])
        assert len(grown) * max(lengths[grown].max(), 1) * 2 > 30
    assert [len(b) for b in sel.length_batches(np.array([3, 3, 3, 3, 3]), 2)] == [5]  # 5 x 3 x 2 = 30
    assert [len(b) for b in sel.length_batches(np.array([20, 20]), 2)] == [1, 1]  # each above the budget


def test_select_reward_with_no_feature_and_with_one():
    """No reward feature: empty selections and a zero reward at every point, with the note; one
    feature: kept with the sign its Hessians give, the reward its trace-weighted column."""
    none = sel.select_reward(
        np.zeros((4, 0)),
        summary(np.zeros(0), np.zeros(0), np.zeros(0)),
        summary(np.zeros(0), np.zeros(0), np.zeros(0)),
        rule="dominant",
        tol=0.0,
        hessian="both",
    )
    np.testing.assert_array_equal(none.kept, np.zeros(0, bool), strict=True)
    for arr in (none.sign, none.weight):
        np.testing.assert_array_equal(arr, np.zeros(0), strict=True)
    for arr in (none.class_theta, none.class_vartheta):
        np.testing.assert_array_equal(arr, np.zeros(0, np.int64), strict=True)
    np.testing.assert_array_equal(none.reward, np.zeros(4), strict=True)
    assert none.note == sel.NO_FEATURE_NOTE
    psi = np.array([[1.0], [-2.0], [0.5]])
    nsd = summary(np.array([3.0]), np.array([-2.0]), np.array([-1.0]))
    one = sel.select_reward(psi, nsd, nsd, rule="dominant", tol=0.0, hessian="both")
    assert one.kept.tolist() == [True] and one.sign.tolist() == [1.0] and one.note is None
    assert_allclose(one.weight, [-1.0])  # -v / ||v|| with v = tr / |tr| + tr / |tr|
    assert_allclose(one.reward, -psi[:, 0])


@pytest.mark.parametrize("k", [6, sel.DENSE_EIG_MAX, sel.DENSE_EIG_MAX + 1])
def test_memory_bytes_is_the_bytes_of_the_arrays_its_docstring_lists(k):
    """The estimate against the float64 arrays it names, summed shape by shape: Psi (n, p) with the
    basis (n, basis), the returns (N, p) twice, five (T', width) step arrays, three CHUNK_ENTRIES
    Gram buffers, and either the (N, k, k) stack with 2 x 64 k x k combinations (k <= DENSE_EIG_MAX)
    or 40 Lanczos vectors of k (beyond)."""
    n, p, basis, N, T, width = 10, 3, 2, 4, 20, 5
    shapes = [(n, p + basis), (N, p), (N, p), *[(T, width)] * 5, *[(sel.CHUNK_ENTRIES,)] * 3]
    shapes += [(N, k, k), (2 * 64, k, k)] if k <= sel.DENSE_EIG_MAX else [(40, k)]
    expected = sum(8 * int(np.prod(shape)) for shape in shapes)
    got = sel.memory_bytes(n_points=n, p=p, n_traj=N, n_steps=T, width=width, k=k, basis=basis)
    assert got == expected
    # the basis defaults to none: the features alone
    without = sel.memory_bytes(n_points=n, p=p, n_traj=N, n_steps=T, width=width, k=k)
    assert without == expected - 8 * n * basis


def test_classify_at_its_boundaries():
    """strict: lambda_max = tol * max|lambda| exactly is NSD and lambda_min = -tol * max|lambda|
    exactly is PSD (tol 0.5, scale 2: the bound is 1); dominant: lambda_max = -lambda_min is not
    below it, so PSD; an unknown rule is refused by name."""
    lo, hi = np.array([-2.0, -1.0, -1.0]), np.array([1.0, 2.0, 1.0])
    assert sel.classify(lo, hi, rule="strict", tol=0.5).tolist() == [sel.NSD, sel.PSD, sel.INDEFINITE]
    assert sel.classify(lo, hi, rule="strict", tol=0.49).tolist() == [sel.INDEFINITE] * 3
    assert sel.classify(lo, hi, rule="dominant", tol=0).tolist() == [sel.NSD, sel.PSD, sel.PSD]
    with pytest.raises(ValueError, match="unknown definiteness rule 'loose': choose strict or dominant"):
        sel.classify(lo, hi, rule="loose", tol=0)


def test_baseline_kinds_against_direct_averages():
    rng = np.random.default_rng(3)
    returns = rng.normal(size=(4, 3))
    frob = np.array([0.1, 0.2, 0.3, 0.4])  # sums to 1
    weighted = sum(frob[i] * returns[i] for i in range(4)) / frob.sum()
    assert_allclose(sel.baseline(returns, frob, "weighted"), weighted, rtol=1e-12)
    assert_allclose(sel.baseline(returns, 2 * frob, "weighted"), weighted, rtol=1e-12)
    assert_allclose(sel.baseline(returns, frob, "mean"), sum(returns) / 4, rtol=1e-12)
    np.testing.assert_array_equal(sel.baseline(returns, frob, "none"), np.zeros(3), strict=True)
    # no trajectory with a nonzero M_tau: no weighting, so the zero baseline, one per feature
    np.testing.assert_array_equal(sel.baseline(returns, np.zeros(4), "weighted"), np.zeros(3), strict=True)
    with pytest.raises(ValueError, match="unknown baseline 'median': choose none, mean or weighted"):
        sel.baseline(returns, frob, "median")


def test_disagreements_against_a_loop_over_the_features():
    rng = np.random.default_rng(4)
    codes = [sel.NSD, sel.PSD, sel.ZERO, sel.INDEFINITE]
    ct, cv = rng.choice(codes, 200), rng.choice(codes, 200)
    sign = rng.choice([-1.0, 1.0], 200)
    opposite = by_theta = by_vartheta = 0
    for t, v, s in zip(ct, cv, sign, strict=True):
        if {int(t), int(v)} == {sel.NSD, sel.PSD}:
            opposite += 1
            theta_keeps = t == sel.NSD  # theta NSD: its sign is +1 (keep), PSD: -1 (flip)
            by_theta += (s > 0) == theta_keeps
            by_vartheta += (s > 0) != theta_keeps
    assert opposite > 0 and by_theta > 0 and by_vartheta > 0
    assert sel.disagreements(ct, cv, sign) == {
        "opposite": opposite,
        "decided_by_theta": by_theta,
        "decided_by_vartheta": by_vartheta,
    }


def test_inverse_norm_is_one_over_the_length_and_zero_for_a_zero_vector():
    assert sel.inverse_norm(np.array([3.0, 4.0])) == 0.2
    assert sel.inverse_norm(np.zeros(3)) == 0.0


def test_scalarised_sign_at_zero_and_at_a_tie():
    """Both blocks zero: +1 (agrees with either sign); a largest eigenvalue of zero above a smallest
    of zero, or one equal to minus the smallest (a tie under the dominant rule), is not NSD: -1.
    Traces of norm 1 (lambda 1) for theta, 0 for vartheta (lambda 0: its block is zero)."""
    theta = summary([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, -1.0], [0.0, 1.0, 0.5, 1.0])
    vartheta = summary(np.zeros(4), np.zeros(4), np.zeros(4))
    assert sel.scalarised_sign(theta, vartheta).tolist() == [1.0, -1.0, -1.0, -1.0]
    # one zero block each: vartheta's own extremes at lambda 1, theta's block zero
    assert sel.scalarised_sign(vartheta, theta).tolist() == [1.0, -1.0, -1.0, -1.0]


def test_trace_weights_with_given_lambdas_and_the_zero_trace_message():
    tt, tv = np.array([3.0, 4.0]), np.array([1.0, -1.0])
    v = 2.0 * tt + 0.5 * tv  # not the default lambdas 1/5 and 1/sqrt(2)
    assert_allclose(sel.trace_weights(tt, tv, lambda_theta=2.0, lambda_vartheta=0.5), -v / np.linalg.norm(v))
    message = (
        "every kept feature has zero Hessian trace, so no weighting is preferred: more demonstrations "
        "or a policy class with fewer parameters (--policy-features) help"
    )
    with pytest.raises(UserError) as e:
        sel.trace_weights(np.zeros(2), np.zeros(2))
    assert str(e.value) == message


def test_length_batches_keep_equal_lengths_in_index_order_and_pad_empty_ones_to_one_step(monkeypatch):
    """A stable sort (the batches do not depend on the platform's sort); an empty trajectory is
    padded to one step: with a budget of 6 and width 2, three of them fit a batch."""
    lengths = np.random.default_rng(5).integers(0, 3, 200)
    batches = sel.length_batches(lengths, 2)
    expected = [i for n in range(3) for i in range(200) if lengths[i] == n]
    assert np.concatenate(batches).tolist() == expected
    monkeypatch.setattr(sel, "CHUNK_ENTRIES", 6)
    assert [b.tolist() for b in sel.length_batches(np.array([0, 1, 0, 1]), 2)] == [[0, 2, 1], [3]]


def block_hessians(rng, N, T, m, k):
    """TrajectoryHessians of random gradients (N, k) and dense step blocks, with the dense
    per-trajectory matrices M_tau summed by a loop."""
    from stages.method.derivatives import HessianBlocks

    idx = np.array([rng.choice(k, m, replace=False) for _ in range(T)])
    blocks = rng.normal(size=(T, m, m))
    blocks = blocks + blocks.transpose(0, 2, 1)
    traj = np.sort(rng.integers(N, size=T))
    g = rng.normal(size=(N, k))
    th = sel.TrajectoryHessians(g=g, hess=HessianBlocks(idx, blocks, k), step_traj=traj)
    Ms = np.array([np.outer(g[i], g[i]) for i in range(N)])
    for t in range(T):
        Ms[traj[t]][np.ix_(idx[t], idx[t])] += blocks[t]
    return th, Ms


@pytest.mark.parametrize("dense_max", [400, 0])
def test_extreme_eigenvalues_of_many_combinations_against_dense_ones(dense_max, monkeypatch):
    """(lambda_min, lambda_max) of sum_tau coef[tau, i] M_tau for every column i, dense or by
    Lanczos (DENSE_EIG_MAX 0), against eigvalsh of the combination summed by a loop: 120
    parameters, so that Lanczos must reach its 1e-10 tolerance to agree; one feature alone, and a
    zero column's (0, 0). 200 trajectories: the combinations have full rank."""
    monkeypatch.setattr(sel, "DENSE_EIG_MAX", dense_max)
    rng = np.random.default_rng(20)
    N, k = 200, 120
    th, Ms = block_hessians(rng, N, 200, 4, k)
    coef = rng.normal(size=(N, 3))
    coef[:, 1] = 0.0
    expected = []
    for i in range(3):
        ev = np.linalg.eigvalsh(sum(coef[t, i] * Ms[t] for t in range(N)))
        expected.append([ev[0], ev[-1]] if coef[:, i].any() else [0.0, 0.0])
    got = th.extreme_eigenvalues_many(coef)
    assert got.shape == (3, 2)
    assert_allclose(got, expected, rtol=1e-10, atol=1e-10)  # Lanczos's own tolerance
    assert_allclose(th.extreme_eigenvalues_many(coef[:, :1]), expected[:1], rtol=1e-10, atol=1e-10)
    for i in (0, 2):
        assert_allclose(th.extreme_eigenvalues(coef[:, i]), expected[i], rtol=1e-10, atol=1e-10)


def test_extreme_eigenvalues_of_one_and_of_no_parameter():
    one = sel.TrajectoryHessians(g=np.array([[2.0], [1.0]]), hess=_NoSteps(), step_traj=np.zeros(0, np.int64))
    # 1 x 2^2 - 2 x 1^2 = 2 and 3 x 2^2 + 1 x 1^2 = 13: one parameter, one eigenvalue
    assert_allclose(one.extreme_eigenvalues_many(np.array([[1.0, 3.0], [-2.0, 1.0]])), [[2, 2], [13, 13]])
    none = sel.TrajectoryHessians(g=np.zeros((2, 0)), hess=_NoSteps(), step_traj=np.zeros(0, np.int64))
    np.testing.assert_array_equal(none.extreme_eigenvalues_many(np.ones((2, 3))), np.zeros((3, 2)))


def test_frobenius_norms_without_the_stack_at_one_step_and_at_none(monkeypatch):
    """||M_tau||_F^2 by ||g||^4 + 2 g^T H g + ||H||_F^2 (STACK_MAX 0) against the dense matrices,
    with a single Hessian step, and with none (||g g^T||_F^2 = ||g||^4)."""
    monkeypatch.setattr(sel, "STACK_MAX", 0)
    rng = np.random.default_rng(21)
    th, Ms = block_hessians(rng, 3, 1, 2, 4)
    assert_allclose(th.frobenius_sq(), (Ms**2).sum(axis=(1, 2)), rtol=1e-12)
    g = np.array([[1.0, 2.0], [0.5, 0.0]])
    bare = sel.TrajectoryHessians(g=g, hess=_NoSteps(), step_traj=np.zeros(0, np.int64))
    assert_allclose(bare.frobenius_sq(), [25.0, 0.0625], rtol=1e-12)  # (1 + 4)^2, (0.25)^2


def test_mark_columns_marks_every_chunk_the_first_row_included(monkeypatch):
    monkeypatch.setattr(sel, "CHUNK_ENTRIES", 4)  # two rows of two entries a chunk
    idx = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [8, 9]])
    where = np.array([[True, False], [False, True], [True, True], [False, False], [False, True]])
    mask = np.zeros(10, dtype=bool)
    sel.mark_columns(mask, idx, where)
    expected = [c in {int(idx[r, j]) for r in range(5) for j in range(2) if where[r, j]} for c in range(10)]
    assert mask.tolist() == expected


def test_select_reward_uses_the_traces_of_the_hessians_it_tests_and_the_given_lambdas():
    """Weights w = -v / ||v|| by hand: v = lambda_theta tr_theta + lambda_vartheta tr_vartheta over
    the kept features, with the traces of the Hessians the test uses only (theta, vartheta or
    both), default lambdas 1 / ||tr||, or the ones given."""
    nsd = summary([3.0, 4.0], [-1.0, -1.0], [-0.5, -0.5])  # both features NSD: sign +1
    nsd_v = summary([1.0, -1.0], [-1.0, -1.0], [-0.5, -0.5])
    tt, tv = np.array([3.0, 4.0]), np.array([1.0, -1.0])

    def unit(v):
        return -v / np.linalg.norm(v)

    for hessian, v in (
        ("theta", tt / 5.0),
        ("vartheta", tv / np.sqrt(2.0)),
        ("both", tt / 5.0 + tv / np.sqrt(2.0)),
    ):
        out = sel.select_reward(np.eye(2), nsd, nsd_v, rule="strict", tol=1e-6, hessian=hessian)
        assert_allclose(out.weight, unit(v), rtol=1e-12, err_msg=hessian)
        assert out.note is None
    given = sel.select_reward(
        np.eye(2), nsd, nsd_v, rule="strict", tol=1e-6, hessian="both", lambda_theta=2.0, lambda_vartheta=0.5
    )
    assert_allclose(given.weight, unit(2.0 * tt + 0.5 * tv), rtol=1e-12)
    # theta's traces zero, vartheta's not: the weights come from vartheta alone
    zero_t = summary([0.0, 0.0], [-1.0, -1.0], [-0.5, -0.5])
    out = sel.select_reward(np.eye(2), zero_t, nsd_v, rule="strict", tol=1e-6, hessian="both")
    assert_allclose(out.weight, unit(tv), rtol=1e-12)


def test_select_reward_with_zero_traces_keeps_the_features_and_gives_zero_reward():
    """Every kept feature of zero trace: the features are kept with their signs and classes, the
    weights and the reward at every point are 0, and the note says why."""
    zero_trace = summary([0.0, 0.0, 0.0], [-1.0, 0.0, -1.0], [-0.5, 2.0, 1.0])  # NSD, PSD, indefinite
    psi = np.arange(12.0).reshape(4, 3)
    out = sel.select_reward(psi, zero_trace, zero_trace, rule="strict", tol=1e-6, hessian="theta")
    assert out.kept.tolist() == [True, True, False]
    assert out.sign.tolist() == [1.0, -1.0, 0.0]
    np.testing.assert_array_equal(out.weight, np.zeros(3), strict=True)
    np.testing.assert_array_equal(out.reward, np.zeros(4), strict=True)
    assert out.class_theta.tolist() == [sel.NSD, sel.PSD, sel.INDEFINITE]
    assert out.class_vartheta.tolist() == [sel.NSD, sel.PSD, sel.INDEFINITE]
    assert out.note == sel.NO_TRACE_NOTE and "zero Hessian trace" in out.note


def test_select_reward_names_both_hessians_classes_when_no_feature_survives():
    theta = summary(np.ones(3), -np.ones(3), np.ones(3))  # three indefinite
    vartheta = summary(np.ones(3), [-1.0, 0.5, -1.0], [-0.5, 1.0, 1.0])  # NSD, PSD, indefinite
    with pytest.raises(UserError) as e:
        sel.select_reward(np.eye(3), theta, vartheta, rule="strict", tol=1e-6, hessian="both")
    assert str(e.value) == (
        "no reward feature survived the Hessian test (theta classes {'zero': 0, 'nsd': 0, 'psd': 0, "
        "'indefinite': 3}; vartheta classes {'zero': 0, 'nsd': 1, 'psd': 1, 'indefinite': 1}): try "
        "--definiteness dominant, a larger --definiteness-tol, --hessian theta, --hessian vartheta"
    )
