"""Phase 2 as a stage (SPEC section 4): reward features Psi by option reward shaping, or on the
reduced path the projection select applies instead (SPEC section 8)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from stages.common.arrays import Arrays, csr_from
from stages.common.errors import UserError
from stages.method import phase2 as p2
from stages.method import reduced
from stages.method.complement import UnresolvedComplement, range_complement


def shaping_operator_of(phase1: Arrays, shaping: str) -> sp.csr_matrix:
    """Phase 2's L (n, n) from the Phase-1 arrays (Pi, PiOmega, beta at the points)."""
    n = len(phase1["points/mu"])
    pi, pi_omega = csr_from(phase1, "pi", n), csr_from(phase1, "pi_omega", n)
    return reduced.shaping_operator(pi, pi_omega, phase1["points/beta"], shaping)


TRUNCATED_MAX = 1000  # points up to which --projection auto applies phase 2's cut exactly
LSQR_PROBE_SEED = 0  # the probe vector of phase 2's LSQR check (a Gaussian vector touches every direction)


# The largest relative difference, on the probe vector, between the projections by an unresolved
# complement and by LSQR that did not converge, below which `--projection auto` takes the
# complement rather than the truncated projection's O(n^3). Two routes with different errors
# that agree this well are each about that accurate: three orders below the support band's
# width (STEP_MARGIN, 1% of the reward's range). LunarLander seed 12 (7,626 points; the suite):
# the complement's residual 3.7e-6, LSQR stopped after 20,000 iterations (condition estimate
# 1.5e8), the two 4.3e-6 apart on the probe and 2.9e-6 on select's reward (Spearman 1 - 2e-9);
# the truncated fallback had not finished select in 24 min.
COMPLEMENT_AGREEMENT = 1e-5


def probe_vector(n: int) -> np.ndarray:
    """(n,) phase 2's fixed Gaussian probe vector (a Gaussian vector touches every direction)."""
    return np.random.default_rng(LSQR_PROBE_SEED).standard_normal(n)


def lsqr_probe(L: sp.spmatrix, Q: np.ndarray) -> reduced.LsqrProjection:
    """LSQR's projection of the probe vector (`probe_vector`): whether select's will converge."""
    return reduced.lsqr_onto_features(L, Q, probe_vector(L.shape[0]))


def complement_agreement(W: np.ndarray, probe: reduced.LsqrProjection) -> float:
    """||P_W v - P_lsqr v|| / ||P_lsqr v|| for the probe vector v (n,), W (n, c): how far the
    complement W's projection (`reduced.complement_projection`) is from LSQR's (`lsqr_probe`)."""
    by_complement = reduced.complement_projection(W)(probe_vector(W.shape[0]))
    scale = max(float(np.linalg.norm(probe.value)), np.finfo(float).tiny)
    return float(np.linalg.norm(by_complement - probe.value)) / scale


def reduced_projection(phase1: Arrays, *, shaping: str, projection: str) -> tuple[Arrays, dict]:
    """Phase 2 on the reduced path forms no Psi. With `complement` it stores an orthonormal basis
    of range(Psi)^perp (n x c, c about the Phase-1 rank; `stages.method.complement.range_complement`);
    with `lsqr` select projects by LSQR (checked here on a probe vector); with `truncated` select
    applies phase 2's cut exactly by bidiagonalisation, O(n m^2). `auto` takes truncated up to
    TRUNCATED_MAX points; beyond, complement, else (its residual check fails, or I - L is not
    stochastic) lsqr, else (LSQR does not converge) the unresolved complement where it agrees
    with LSQR's projection of the probe to COMPLEMENT_AGREEMENT, else truncated; each fallback
    is noted."""
    n = len(phase1["points/mu"])
    notes = []
    unresolved = None  # the basis of a complement whose residual check refused
    chosen = projection
    if projection == "auto":
        chosen = "truncated" if n <= TRUNCATED_MAX else "complement"
    L = shaping_operator_of(phase1, shaping) if chosen in ("complement", "lsqr") else None
    if chosen == "complement":
        try:
            W = range_complement(L, phase1["row_space"])
            return {"range_complement": W}, {"projection": "complement", "complement_dim": int(W.shape[1])}
        except UserError as err:
            if projection != "auto":
                raise
            unresolved = err.basis if isinstance(err, UnresolvedComplement) else None
            notes.append(f"auto fell back to lsqr: {str(err).split('; use')[0].split(': use')[0]}")
            chosen = "lsqr"
    if chosen == "lsqr":
        probe = lsqr_probe(L, phase1["row_space"])
        found = f"{probe.iterations} iterations, condition estimate {probe.cond:.3g}"
        if probe.converged:
            note = "; ".join([*notes, f"LSQR probe converged ({found})"])
            return {}, {"projection": "lsqr", "complement_dim": None, "projection_note": note}
        if projection != "auto":
            raise UserError(f"LSQR did not converge ({found}): use phase2 --projection truncated")
        if unresolved is not None:
            apart = complement_agreement(unresolved, probe)
            if apart <= COMPLEMENT_AGREEMENT:
                notes.append(
                    f"LSQR did not converge ({found}) but agrees with the complement on the probe "
                    f"to {apart:.2g}: auto took the complement"
                )
                info = {"projection": "complement", "complement_dim": int(unresolved.shape[1])}
                return {"range_complement": unresolved}, info | {"projection_note": "; ".join(notes)}
            notes.append(f"the complement and LSQR are {apart:.2g} apart on the probe")
        notes.append(f"auto fell back to truncated: LSQR did not converge ({found})")
    note = "; ".join(notes) or None
    return {}, {"projection": "truncated", "complement_dim": None, "projection_note": note}


def phase2_features(
    phase1: Arrays, *, shaping: str, range_tol: float, path: str = "dense", projection: str = "auto"
) -> tuple[Arrays, dict]:
    """Reward features Psi by option reward shaping (Algorithm 1, steps 8-9). On the reduced
    path no Psi is formed: select projects onto its span (`reduced_projection`)."""
    n = len(phase1["points/mu"])
    if path == "reduced":
        arrays, proj = reduced_projection(phase1, shaping=shaping, projection=projection)
        return arrays, {
            "shaping": shaping,
            "p": n - phase1["row_space"].shape[1],
            "p2": None,
            "dropped": None,
            "range_tol": range_tol,
            "path": "reduced",
            **proj,
        }
    raw = p2.shaped_reward_features(
        phase1["phi"],
        pi=csr_from(phase1, "pi", n),
        pi_omega=csr_from(phase1, "pi_omega", n),
        beta=phase1["points/beta"],
        shaping=shaping,
    )
    rf = p2.orthonormal_range(raw, range_tol=range_tol)
    info = {
        "shaping": shaping,
        "p": int(raw.shape[1]),
        "p2": int(rf.psi.shape[1]),
        "dropped": rf.dropped,
        "range_tol": range_tol,
        "path": "dense",
    }
    return {"psi": rf.psi, "singular_values": rf.singular_values}, info
