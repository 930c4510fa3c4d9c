"""`ocrirl phase2`: reward features Psi by option reward shaping (paper section 4)."""

from __future__ import annotations

from typing import Annotated, Literal

import typer

from ocrirl_cli.common import Force, InPath, OutPath, handles_errors, make_params, run_stage, summary_table
from schemas.artifact import Artifact
from stages.pipeline import phase2_features


def phase2_stage(
    source: str | Artifact, *, out: str, force: bool, shaping: str, range_tol: float
) -> Artifact:
    params = make_params("phase2", shaping=shaping, range_tol=range_tol)

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        path = art["phase1"].info.get("path", "dense")
        return phase2_features(art["phase1"].arrays, shaping=shaping, range_tol=range_tol, path=path)

    return run_stage("phase2", source=source, out=out, force=force, params=params, compute=compute)


def show(art: Artifact, out: str) -> None:
    i = art["phase2"].info
    summary_table(
        "phase2",
        [
            ("shaping", i["shaping"]),
            ("Q-features p", i["p"]),
            ("reward features", i["p2"] if i["p2"] is not None else "not formed (reduced path)"),
            ("numerically zero, dropped", i["dropped"] if i["dropped"] is not None else "-"),
            ("written", out),
        ],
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
    force: Force = False,
) -> None:
    """Reward features from the Q-features by option reward shaping (Algorithm 1, steps 8-9)."""
    show(phase2_stage(source, out=out, force=force, shaping=shaping, range_tol=range_tol), out)
