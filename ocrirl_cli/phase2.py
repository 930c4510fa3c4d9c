"""`ocrirl phase2`: reward features Psi by option reward shaping (paper section 4)."""

from __future__ import annotations

from typing import Annotated, Literal

import typer

from ocrirl_cli.common import (
    Force,
    InPath,
    MaxMemory,
    OutPath,
    check_memory,
    handles_errors,
    load_input,
    make_params,
    run_stage,
    summary_table,
)
from schemas.artifact import Artifact
from stages.method import phase2 as p2
from stages.method.phase2_stage import phase2_features


def phase2_stage(
    source: str | Artifact,
    *,
    out: str,
    force: bool,
    shaping: str,
    range_tol: float,
    projection: str = "auto",
    max_memory: float | None = None,
) -> Artifact:
    params = make_params("phase2", shaping=shaping, range_tol=range_tol, projection=projection)
    artifact = load_input("phase2", source, out=out, force=force)
    p1 = artifact["phase1"]
    n, reduced = len(p1["points/mu"]), p1.info.get("path", "dense") == "reduced"
    need = p2.memory_bytes(
        n,
        p1["phi"].shape[1] if not reduced else 0,
        reduced=reduced,
        nnz=n + len(p1["pi/data"]) + len(p1["pi_omega/data"]),
        rank=p1["row_space"].shape[1] if reduced else 0,
    )
    fix = "phase1 --path reduced (linear in n)" if not reduced else "fewer demonstrations"
    check_memory(need, max_memory, f"phase 2 on {n:,} points", fix)

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        path = art["phase1"].info.get("path", "dense")
        return phase2_features(
            art["phase1"].arrays, shaping=shaping, range_tol=range_tol, path=path, projection=projection
        )

    return run_stage("phase2", source=artifact, out=out, force=force, params=params, compute=compute)


def show(art: Artifact, out: str) -> None:
    i = art["phase2"].info
    summary_table(
        "phase2",
        [
            ("shaping", i["shaping"]),
            ("Q-features p", i["p"]),
            ("reward features", i["p2"] if i["p2"] is not None else "not formed (reduced path)"),
            ("numerically zero, dropped", i["dropped"] if i["dropped"] is not None else "-"),
            *(
                [
                    (
                        "projection (reduced path)",
                        i["projection"]
                        + (f", {i['complement_dim']} complement vectors" if i.get("complement_dim") else ""),
                    )
                ]
                if i.get("path") == "reduced"
                else []
            ),
            *([("note", i["projection_note"])] if i.get("projection_note") else []),
            ("written", out),
        ],
    )
    if i["p2"] == 0:
        from ocrirl_cli.common import console

        console.print(
            "[yellow]warning:[/] no reward feature: every column of Psi is numerically zero, so "
            "`select` has nothing to weigh. Phase 1 found "
            f"{i['p']} Q-feature(s); a smaller policy class (phase1 --fit-expert --policy-features "
            "rooms-xy) or more demonstrations give more."
        )


@handles_errors
def command(
    source: InPath = "phase1.h5",
    out: OutPath = "phase2.h5",
    shaping: Annotated[
        Literal["paper", "exact"],
        typer.Option(
            help="paper: (I - Pi) Phi + beta (Pi - PiOmega) Phi, the paper's "
            "formula; exact: (I - Pi) Phi alone, exact potential-based shaping "
            "(SPEC section 4)."
        ),
    ] = "paper",
    range_tol: Annotated[float, typer.Option(help="Relative tolerance of the range basis.")] = 1e-10,
    projection: Annotated[
        Literal["auto", "truncated", "complement", "lsqr"],
        typer.Option(
            help="Reduced path only: how select projects onto the features' span. truncated: "
            "the range tolerance's cut, exactly (O(n^2) memory, O(n^3) time); complement: the exact "
            "range through its orthogonal complement (one sparse LU, close to linear in n; refuses "
            "when its residual check fails); lsqr: the exact range by LSQR (linear in n an "
            "iteration; refuses when a probe does not converge); auto: truncated up to 1,000 "
            "points, else complement, else lsqr, else truncated."
        ),
    ] = "auto",
    max_memory: MaxMemory = None,
    force: Force = False,
) -> None:
    """Reward features from the Q-features by option reward shaping (Algorithm 1, steps 8-9)."""
    show(
        phase2_stage(
            source,
            out=out,
            force=force,
            shaping=shaping,
            range_tol=range_tol,
            projection=projection,
            max_memory=max_memory,
        ),
        out,
    )
