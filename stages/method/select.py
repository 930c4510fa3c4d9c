"""Select: the second-order condition and the trace weights (paper section 5, steps 10-12).

Shapes: N trajectories, p reward features, T steps; k_a active intra-option parameters (those a
demonstration step touches), k'_a active termination parameters.
- `returns` (N, p): R_i(tau) = sum_t gamma^t Psi[point(tau, t), i]; `returns_hat` (N, p):
  Rhat_i(tau) = sum_{t >= 1} gamma^(t-1) Psi[point(tau, t), i].
- Per trajectory, `M_tau = g_tau g_tau^T + H_tau` with g, H the sums over its steps of the
  gradients and Hessians of log pi_{w_t}(a_t|s_t) (theta) or log P(b_t | w_{t-1}, s_t) (vartheta).
- `H_i = (1/N) sum_tau M_tau (R_i(tau) - b_i)`. Every H_i is a combination of the N matrices M_tau,
  which are never formed as a (p, k, k) tensor: traces come from (||g_tau||^2 + tr H_tau) and the
  extreme eigenvalues of each H_i from a dense k_a x k_a matrix when k_a is small, else from Lanczos
  (scipy.sparse.linalg.eigsh) on the implicit operator.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from stages.common.errors import UserError
from stages.method.derivatives import HessianBlocks, KroneckerHessians, RankOneHessians, SparseRows

StepHessians = HessianBlocks | KroneckerHessians | RankOneHessians

DENSE_EIG_MAX = 400  # active parameters up to which H_i is formed densely for its eigenvalues
STACK_MAX = 50_000_000  # entries of the (N, k_a, k_a) stack formed just for Frobenius norms
CHUNK_ENTRIES = 4_000_000  # block entries (steps x m x m, or steps x k_a) materialised at once

ZERO, NSD, PSD, INDEFINITE = 3, 1, 2, 0
NUMERICAL_ZERO = 1e-10  # a feature part, or a projected trace vector, below this of its norm is rounding


def memory_bytes(
    *, n_points: int, p: int, n_traj: int, n_steps: int, width: int, k: int, basis: int = 0
) -> int:
    """Estimated peak memory of select from the sizes alone (bytes): the features Psi (n, p) or the
    reduced path's basis (n, `basis`) as read, with the returns (N, p) twice; per step the gradients'
    and Hessian factors' indices and values and the gathered gradients, five (T', width) arrays
    (width: the entries of a step's gradient, m A); when k <= DENSE_EIG_MAX the (N, k, k) stack of
    the M_tau and two chunks of 64 k x k combinations, else Lanczos vectors; the Gram buffers of
    the Frobenius norms, three CHUNK_ENTRIES arrays."""
    eig = 8 * (n_traj + 128) * k * k if k <= DENSE_EIG_MAX else 8 * 40 * k
    return 8 * (n_points * (p + basis) + 2 * n_traj * p + 5 * n_steps * width + 3 * CHUNK_ENTRIES) + eig


CLASS_NAMES = {ZERO: "zero", NSD: "nsd", PSD: "psd", INDEFINITE: "indefinite"}


@dataclass(frozen=True)
class TrajectoryHessians:
    """The N per-trajectory matrices M_tau = g_tau g_tau^T + H_tau over the active parameters."""

    g: np.ndarray  # (N, k_a)
    hess: StepHessians  # per step, indices into the k_a active parameters
    step_traj: np.ndarray  # (T',) trajectory of each step

    @property
    def n_traj(self) -> int:
        return self.g.shape[0]

    @property
    def n_params(self) -> int:
        return self.g.shape[1]

    def traces(self) -> np.ndarray:
        """(N,) tr M_tau."""
        trh = np.bincount(self.step_traj, weights=self.hess.traces(), minlength=self.n_traj)
        return np.einsum("tk,tk->t", self.g, self.g) + trh

    def frobenius_sq(self) -> np.ndarray:
        """(N,) ||M_tau||_F^2: from the stacked matrices when k_a is small and they are stacked
        already or fit in STACK_MAX entries (the reduced path never needs them), else as
        ||g||^4 + 2 g^T H g + ||H||_F^2 (H_tau = sum_t H_t, ||H_tau||_F^2 by `hessian_frobenius_sq`)."""
        N, k = self.g.shape
        if 0 < k <= DENSE_EIG_MAX and ("stack" in self.__dict__ or N * k * k <= STACK_MAX):
            return np.einsum("tij,tij->t", self.stack, self.stack)
        gg = np.einsum("tk,tk->t", self.g, self.g)
        if len(self.hess.idx) == 0:
            return gg**2
        local_g = self.g[self.step_traj[:, None], self.hess.idx]  # (T', m)
        gHg = np.bincount(self.step_traj, weights=self.hess.quadratic_forms(local_g), minlength=N)
        return gg**2 + 2 * gHg + self.hessian_frobenius_sq()

    def hessian_frobenius_sq(self) -> np.ndarray:
        """(N,) ||H_tau||_F^2. Dense blocks: summed sparsely into an (N, k_a^2) matrix. Rank-one
        (H_tau = V^T diag(c) V over the steps' vectors V) and Kronecker Hessians (H_tau =
        sum_t kron(v_t v_t^T, C_t)): sum_{t,t'} (v_t . v_t')^2 <C_t, C_t'> from the steps' Gram
        matrices (`gram_factors`), trajectories of similar length batched and padded and the Gram
        matrices formed a block of rows at a time (CHUNK_ENTRIES entries each), in
        O(sum_tau T_tau^2 (f + A^2)) with no k_a x k_a matrix per trajectory."""
        N, k = self.g.shape
        h = self.hess
        if isinstance(h, HessianBlocks):
            idx, blocks = h.idx, h.blocks
            cols = (idx[:, :, None] * k + idx[:, None, :]).reshape(len(idx), -1)
            rows = np.repeat(self.step_traj, cols.shape[1])
            Hs = sp.csr_matrix((blocks.ravel(), (rows, cols.ravel())), shape=(N, k * k))
            Hs.sum_duplicates()
            return np.asarray(Hs.multiply(Hs).sum(axis=1)).ravel()
        feat, vecs, width, coef = h.gram_factors()
        lengths = np.bincount(self.step_traj, minlength=N)
        first = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        by_traj = np.argsort(self.step_traj, kind="stable")
        pos = np.empty(len(by_traj), dtype=np.int64)  # each step's place in its trajectory
        pos[by_traj] = np.arange(len(by_traj)) - first[self.step_traj[by_traj]]
        out = np.zeros(N)
        for batch in length_batches(lengths, width):
            t_max = max(int(lengths[batch].max()), 1)
            local = np.full(N, -1)
            local[batch] = np.arange(len(batch))
            mine = np.flatnonzero(local[self.step_traj] >= 0)
            b, t = local[self.step_traj[mine]], pos[mine]
            flat = ((b * t_max + t)[:, None] * width + feat[mine]).ravel()
            D = np.bincount(flat, weights=vecs[mine].ravel(), minlength=len(batch) * t_max * width)
            D = D.reshape(len(batch), t_max, width)  # the steps' vectors, padded with zero rows
            c = np.zeros((len(batch), t_max, coef.shape[1]))
            c[b, t] = coef[mine]
            rows = max(CHUNK_ENTRIES // (len(batch) * t_max), 1)
            for lo in range(0, t_max, rows):
                gram = np.matmul(D[:, lo : lo + rows], D.transpose(0, 2, 1))  # (batch, rows, t_max)
                inner = np.matmul(c[:, lo : lo + rows], c.transpose(0, 2, 1))
                out[batch] += np.einsum("bst,bst->b", gram**2, inner)
        return out

    @cached_property
    def stack(self) -> np.ndarray:
        """(N, k_a, k_a) the per-trajectory matrices M_tau themselves (for small k_a only), summed
        over the steps in chunks so that no (T, m, m)-sized index array is built at once; each
        chunk's sum covers only the trajectories it touches (one range when steps are ordered by
        trajectory, as demonstrations are)."""
        N, k = self.g.shape
        idx = self.hess.idx
        m = max(idx.shape[1], 1)
        chunk = max(CHUNK_ENTRIES // (m * m), 1)
        H = np.zeros(N * k * k)
        for start in range(0, len(idx), chunk):
            sl = slice(start, start + chunk)
            traj = self.step_traj[sl]
            lo, hi = int(traj.min()), int(traj.max()) + 1  # only the trajectories this chunk touches
            flat = ((traj - lo)[:, None, None] * k * k + idx[sl, :, None] * k + idx[sl, None, :]).ravel()
            part = np.bincount(flat, weights=self.hess.block_slice(sl).ravel(), minlength=(hi - lo) * k * k)
            H[lo * k * k : hi * k * k] += part
        return H.reshape(N, k, k) + self.g[:, :, None] * self.g[:, None, :]

    def extreme_eigenvalues_many(self, coef: np.ndarray, *, chunk: int = 64) -> np.ndarray:
        """(p, 2) (lambda_min, lambda_max) of sum_tau coef[tau, i] M_tau for every column i of
        coef (N, p). For k_a <= DENSE_EIG_MAX the N matrices are stacked once and the combinations
        formed and diagonalised `chunk` features at a time (never a p x k x k tensor); otherwise
        Lanczos per feature on the implicit operator."""
        N, p = coef.shape
        k = self.n_params
        out = np.zeros((p, 2))
        if k == 0 or p == 0:
            return out
        if k > DENSE_EIG_MAX:
            return np.array([self.extreme_eigenvalues(coef[:, i]) for i in range(p)]).reshape(p, 2)
        M = self.stack.reshape(N, k * k)
        for start in range(0, p, chunk):
            c = coef[:, start : start + chunk]
            combos = (c.T @ M).reshape(-1, k, k)
            ev = np.linalg.eigvalsh(combos)
            out[start : start + chunk] = ev[:, [0, -1]]
        out[~np.any(coef, axis=0)] = 0.0
        return out

    def combination_dense(self, c: np.ndarray) -> np.ndarray:
        """sum_tau c[tau] M_tau as a dense (k_a, k_a) matrix."""
        return (self.g.T * c) @ self.g + self.hess.weighted_sum(c[self.step_traj])

    def extreme_eigenvalues(self, c: np.ndarray) -> tuple[float, float]:
        """(lambda_min, lambda_max) of sum_tau c[tau] M_tau."""
        k = self.n_params
        if k == 0 or not np.any(c):
            return 0.0, 0.0
        if k <= DENSE_EIG_MAX:
            ev = np.linalg.eigvalsh(self.combination_dense(c))
            return float(ev[0]), float(ev[-1])
        d = c[self.step_traj]

        def matvec(v: np.ndarray) -> np.ndarray:
            v = np.ravel(v)
            return self.g.T @ (c * (self.g @ v)) + self.hess.matvec(d, v)

        op = spla.LinearOperator((k, k), matvec=matvec, dtype=float)
        v0 = np.ones(k) / np.sqrt(k)
        try:
            lmax = spla.eigsh(op, k=1, which="LA", v0=v0, tol=1e-10, return_eigenvectors=False)[0]
            lmin = spla.eigsh(op, k=1, which="SA", v0=v0, tol=1e-10, return_eigenvectors=False)[0]
        except spla.ArpackNoConvergence:
            ev = np.linalg.eigvalsh(self.combination_dense(c))
            return float(ev[0]), float(ev[-1])
        return float(lmin), float(lmax)


def length_batches(lengths: np.ndarray, width: int) -> list[np.ndarray]:
    """Trajectories sorted by length and cut into batches whose padded size (count x longest x
    width) stays within CHUNK_ENTRIES (one trajectory at least per batch)."""
    order = np.argsort(lengths, kind="stable")
    padded = np.maximum(lengths[order], 1) * width
    batches, start = [], 0
    while start < len(order):
        # sorted lengths: a batch [start, stop) costs (stop - start) * padded[stop - 1]
        count = np.arange(1, len(order) - start + 1)
        fits = np.flatnonzero(count * padded[start:] <= CHUNK_ENTRIES)
        stop = start + (int(fits[-1]) + 1 if len(fits) else 1)
        batches.append(order[start:stop])
        start = stop
    return batches


def mark_columns(mask: np.ndarray, idx: np.ndarray, where: np.ndarray) -> None:
    """mask[idx[where]] = True for an (n, m) index table and an (n, m) boolean selection, in row
    chunks of CHUNK_ENTRIES (no (n, m) temporary of gathered indices)."""
    step = max(CHUNK_ENTRIES // max(idx.shape[1], 1), 1)
    for start in range(0, len(idx), step):
        rows = slice(start, start + step)
        mask[idx[rows][where[rows]]] = True


def trajectory_hessians(
    grads: SparseRows,
    hess: StepHessians,
    step_traj: np.ndarray,
    n_traj: int,
) -> TrajectoryHessians:
    """Sum per-step gradients into g_tau and restrict everything to the active parameters."""
    mask = np.zeros(grads.n_cols, dtype=bool)  # a mask, not a sort of n m indices
    mark_columns(mask, grads.idx, grads.vals != 0)
    mark_columns(mask, hess.idx, hess.touched())
    active = np.flatnonzero(mask)
    k_a = len(active)
    if k_a < grads.n_cols:
        remap = np.zeros(grads.n_cols, dtype=np.int64)
        remap[active] = np.arange(k_a)
        grads, hess = SparseRows(remap[grads.idx], grads.vals, k_a), hess.remapped(remap, k_a)
    G = grads.to_csr()
    incidence = sp.csr_matrix(
        (np.ones(len(step_traj)), (step_traj, np.arange(len(step_traj)))), shape=(n_traj, len(step_traj))
    )
    g = np.asarray((incidence @ G).todense()).reshape(n_traj, k_a)
    return TrajectoryHessians(g=g, hess=hess, step_traj=step_traj)


def baseline(returns: np.ndarray, frob_sq: np.ndarray, kind: str) -> np.ndarray:
    """(p,) constant baseline b_i of the Hessian estimator (any constant keeps it unbiased)."""
    if kind == "none":
        return np.zeros(returns.shape[1])
    if kind == "mean":
        return returns.mean(axis=0)
    if kind == "weighted":
        total = frob_sq.sum()
        if total == 0:
            return np.zeros(returns.shape[1])
        return frob_sq @ returns / total
    raise ValueError(f"unknown baseline '{kind}': choose none, mean or weighted")


@dataclass(frozen=True)
class HessianSummary:
    trace: np.ndarray  # (p,)
    eig_min: np.ndarray  # (p,)
    eig_max: np.ndarray  # (p,)
    baseline: np.ndarray  # (p,)


def hessian_summary(th: TrajectoryHessians, returns: np.ndarray, *, baseline_kind: str) -> HessianSummary:
    """Trace and extreme eigenvalues of H_i = (1/N) sum_tau M_tau (R_i(tau) - b_i), every i."""
    N, p = returns.shape
    b = baseline(returns, th.frobenius_sq() if baseline_kind == "weighted" else np.zeros(N), baseline_kind)
    coef = (returns - b) / N  # (N, p)
    trace = th.traces() @ coef
    eig = th.extreme_eigenvalues_many(coef)
    return HessianSummary(trace=trace, eig_min=eig[:, 0], eig_max=eig[:, 1], baseline=b)


def classify(eig_min: np.ndarray, eig_max: np.ndarray, *, rule: str, tol: float) -> np.ndarray:
    """Class of each Hessian: ZERO, NSD, PSD or INDEFINITE.

    strict: NSD when lambda_max <= tol * max|lambda|, PSD when lambda_min >= -tol * max|lambda|;
    dominant (the CR-IRL reference heuristic): NSD when lambda_max < -lambda_min, else PSD.
    """
    scale = np.maximum(np.abs(eig_min), np.abs(eig_max))
    zero = scale == 0
    if rule == "strict":
        nsd = eig_max <= tol * scale
        psd = eig_min >= -tol * scale
    elif rule == "dominant":
        nsd = eig_max < -eig_min
        psd = ~nsd
    else:
        raise ValueError(f"unknown definiteness rule '{rule}': choose strict or dominant")
    out = np.full(len(scale), INDEFINITE, dtype=np.int64)
    out[nsd & ~psd] = NSD
    out[psd & ~nsd] = PSD
    out[zero | (nsd & psd)] = ZERO
    return out


def common_sign(class_theta: np.ndarray, class_vartheta: np.ndarray, hessian: str) -> np.ndarray:
    """(p,) +1 keeps a feature, -1 flips it, 0 discards it: after one common sign every Hessian
    the test uses (`hessian` = theta, vartheta or both) must be negative semidefinite."""
    used = {"theta": [class_theta], "vartheta": [class_vartheta], "both": [class_theta, class_vartheta]}[
        hessian
    ]
    plus = np.all([(c == NSD) | (c == ZERO) for c in used], axis=0)
    minus = np.all([(c == PSD) | (c == ZERO) for c in used], axis=0)
    return np.where(plus, 1.0, np.where(minus, -1.0, 0.0))


def inverse_norm(x: np.ndarray) -> float:
    """1 / ||x||, 0 for a zero vector: the paper's scalarisation weight lambda = 1 / ||tr||."""
    norm = float(np.linalg.norm(x))
    return 1.0 / norm if norm > 0 else 0.0


def scalarised_sign(theta: HessianSummary, vartheta: HessianSummary) -> np.ndarray:
    """(p,) +1 or -1 (0 where both Hessians are zero: +1, as agreeing with either sign): the
    dominant rule on the Hessian of the scalarised objective lambda_theta rho + lambda_vartheta
    rho-hat of paper section 5, with the paper's lambda = 1 / ||tr|| over every feature and no
    cross term: the block-diagonal diag(lambda_theta H_theta, lambda_vartheta H_vartheta), whose
    eigenvalues are both blocks'. NSD (kept) when its largest eigenvalue is below minus its
    smallest, else PSD (flipped). Where the two Hessians agree under the dominant rule this is their
    common sign; where they disagree, the block with the larger scaled extreme eigenvalue decides,
    so no feature is discarded and the test has no dead end."""
    lt, lv = inverse_norm(theta.trace), inverse_norm(vartheta.trace)
    top = np.maximum(lt * theta.eig_max, lv * vartheta.eig_max)
    bottom = np.minimum(lt * theta.eig_min, lv * vartheta.eig_min)
    zero = (top == 0) & (bottom == 0)
    return np.where(zero | (top < -bottom), 1.0, -1.0)


def disagreements(class_theta: np.ndarray, class_vartheta: np.ndarray, sign: np.ndarray) -> dict:
    """How many features the two Hessians' classes set opposite (one NSD, the other PSD) and
    whose class `sign` followed there: select's info."""
    opposite = ((class_theta == NSD) & (class_vartheta == PSD)) | (
        (class_theta == PSD) & (class_vartheta == NSD)
    )
    theta_sign = np.where(class_theta == NSD, 1.0, -1.0)
    return {
        "opposite": int(opposite.sum()),
        "decided_by_theta": int(np.sum(opposite & (sign == theta_sign))),
        "decided_by_vartheta": int(np.sum(opposite & (sign == -theta_sign))),
    }


def trace_weights(
    tr_theta: np.ndarray,
    tr_vartheta: np.ndarray,
    *,
    lambda_theta: float | None = None,
    lambda_vartheta: float | None = None,
) -> np.ndarray:
    """w = -v / ||v||, v = lambda_theta tr_theta + lambda_vartheta tr_vartheta, the minimiser of
    lambda_theta w.tr_theta + lambda_vartheta w.tr_vartheta on ||w|| = 1 (paper section 5, with
    the closed form's typo fixed). Default lambdas 1/||tr|| (0 for a zero trace vector)."""

    lt = inverse_norm(tr_theta) if lambda_theta is None else lambda_theta
    lv = inverse_norm(tr_vartheta) if lambda_vartheta is None else lambda_vartheta
    v = lt * tr_theta + lv * tr_vartheta
    norm = np.linalg.norm(v)
    if norm == 0:
        raise UserError(
            "every kept feature has zero Hessian trace, so no weighting is preferred: "
            "more demonstrations or a policy class with fewer parameters (--policy-features) help"
        )
    return -v / norm


@dataclass(frozen=True)
class Selection:
    kept: np.ndarray  # (p,) bool
    sign: np.ndarray  # (p,) +1, -1 or 0
    weight: np.ndarray  # (p,) weight of each signed feature, 0 where discarded
    reward: np.ndarray  # (n,) R = Psi (sign * weight)
    class_theta: np.ndarray
    class_vartheta: np.ndarray
    note: str | None = None  # why the reward is 0 at every point, when it is


NO_FEATURE_NOTE = (
    "phase 2 kept no reward feature (with one demonstrated action at each (option, state) and one "
    "option at each state every within-option advantage and option term vanishes): the reward is 0 "
    "at every point, so the extension alone shapes it, as it does the support control"
)
NO_TRACE_NOTE = (
    "every kept feature has zero Hessian trace, so no weighting is preferred: the reward is 0 at "
    "every point, so the extension alone shapes it, as it does the support control"
)


def select_reward(
    psi: np.ndarray,
    theta: HessianSummary,
    vartheta: HessianSummary,
    *,
    rule: str,
    tol: float,
    hessian: str,
    lambda_theta: float | None = None,
    lambda_vartheta: float | None = None,
) -> Selection:
    """Hessian test, sign flips, trace weights and the reward at the points (steps 11-12).

    With `hessian` both and the dominant rule, a feature's sign is that of the scalarised
    objective's Hessian (`scalarised_sign`: the paper's own resolution of its two objectives,
    section 5); with the strict rule both Hessians must be NSD after one common sign
    (`common_sign`), and with theta or vartheta alone that one."""
    if psi.shape[1] == 0:
        empty, none = np.zeros(0), np.zeros(0, dtype=np.int64)
        return Selection(empty.astype(bool), empty, empty, np.zeros(len(psi)), none, none, NO_FEATURE_NOTE)
    ct = classify(theta.eig_min, theta.eig_max, rule=rule, tol=tol)
    cv = classify(vartheta.eig_min, vartheta.eig_max, rule=rule, tol=tol)
    if hessian == "both" and rule == "dominant":
        sign = scalarised_sign(theta, vartheta)
    else:
        sign = common_sign(ct, cv, hessian)
    kept = sign != 0
    if not kept.any():
        raise UserError(no_survivor_message(ct, cv, rule=rule, hessian=hessian))
    use_t = hessian in ("theta", "both")
    use_v = hessian in ("vartheta", "both")
    tt = sign[kept] * theta.trace[kept] * use_t
    tv = sign[kept] * vartheta.trace[kept] * use_v
    weight = np.zeros(len(sign))
    if not (np.any(tt) or np.any(tv)):
        return Selection(kept, sign, weight, np.zeros(len(psi)), ct, cv, NO_TRACE_NOTE)
    weight[kept] = trace_weights(tt, tv, lambda_theta=lambda_theta, lambda_vartheta=lambda_vartheta)
    reward = psi @ (sign * weight)
    return Selection(kept=kept, sign=sign, weight=weight, reward=reward, class_theta=ct, class_vartheta=cv)


def no_survivor_message(
    class_theta: np.ndarray, class_vartheta: np.ndarray, *, rule: str, hessian: str
) -> str:
    """The one line of a selection in which no feature survived: the classes of the Hessians
    the test used, and only the options that would change the outcome and are not in force
    (a dead end is reachable only with the strict rule, or one Hessian alone)."""
    used = {"theta": [("theta", class_theta)], "vartheta": [("vartheta", class_vartheta)]}
    used["both"] = used["theta"] + used["vartheta"]
    counts = "; ".join(
        f"{name} classes " + str({label: int(np.sum(c == code)) for code, label in CLASS_NAMES.items()})
        for name, c in used[hessian]
    )
    tries = []
    if rule == "strict":
        tries += ["--definiteness dominant", "a larger --definiteness-tol"]
    tries += [f"--hessian {h}" for h in ("both", "theta", "vartheta") if h != hessian]
    return f"no reward feature survived the Hessian test ({counts}): try {', '.join(tries)}"
