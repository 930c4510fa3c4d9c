"""`ocrirl select`: Hessian test, trace weights and the option-wise reward (paper section 5)."""

from __future__ import annotations

from typing import Annotated, Literal

import typer

from ocrirl_cli.common import (
    Force,
    InPath,
    MaxMemory,
    OutPath,
    check_memory,
    console,
    handles_errors,
    load_input,
    make_params,
    run_stage,
    summary_table,
)
from schemas.artifact import Artifact
from stages.common.errors import UserError
from stages.learners.rollouts import demos_from
from stages.method.select import CLASS_NAMES, memory_bytes
from stages.method.select_stage import hessian_in_use, select_features


def select_stage(
    source: str | Artifact,
    *,
    out: str,
    force: bool,
    baseline: str,
    definiteness: str,
    hessian: str,
    definiteness_tol: float,
    lambda_theta: float | None,
    lambda_vartheta: float | None,
    max_memory: float | None = None,
) -> Artifact:
    params = make_params(
        "select",
        baseline=baseline,
        definiteness=definiteness,
        hessian=hessian,
        definiteness_tol=definiteness_tol,
        lambda_theta=lambda_theta,
        lambda_vartheta=lambda_vartheta,
    )

    artifact = load_input("select", source, out=out, force=force)
    try:
        hessian_in_use(artifact["phase1"].info, hessian)
    except UserError as err:  # a usage error (exit 2), before any work
        raise typer.BadParameter(str(err).removeprefix("--hessian "), param_hint="--hessian") from None
    dense = "psi" in artifact["phase2"].arrays
    truncated = not dense and artifact["phase2"].info.get("projection") == "truncated"
    fix = (
        "phase1 --path reduced (no Psi)"
        if dense
        else "phase2 --projection complement or lsqr (linear in n)"
        if truncated
        else "fewer demonstrations"
    )
    check_memory(select_memory(artifact), max_memory, "select", fix)

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        demos, p1 = art["demos"], art["phase1"]
        gamma = demos.info["domain"]["gamma"]
        return select_features(
            demos_from(demos.arrays),
            p1.arrays,
            p1.info,
            art["phase2"]["psi"] if "psi" in art["phase2"].arrays else None,
            gamma=gamma,
            baseline=baseline,
            rule=definiteness,
            tol=definiteness_tol,
            hessian=hessian,
            lambda_theta=lambda_theta,
            lambda_vartheta=lambda_vartheta,
            progress=progress,
            shaping=art["phase2"].params["shaping"],
            range_tol=art["phase2"].params["range_tol"],
            complement=art["phase2"].arrays.get("range_complement"),
            projection=art["phase2"].info.get("projection") or "truncated",
        )

    return run_stage("select", source=artifact, out=out, force=force, params=params, compute=compute)


def select_memory(art: Artifact) -> int:
    """`stages.method.select.memory_bytes` from the artifact's sizes (k: phase 1's theta size, the
    largest of the active parameters; a step's gradient width: k / K for one option's block)."""
    p1, p2g = art["phase1"], art["phase2"]
    pol = p1.info["policy"]
    k = max(int(p1.info["n_theta"]), int(p1.info["n_vartheta"]))
    psi = p2g.arrays.get("psi")
    basis = p2g.arrays.get("range_complement")
    columns = 0 if basis is None else 2 * basis.shape[1]
    if psi is None and basis is None:
        r = p1["row_space"].shape[1]
        if p2g.info.get("projection") == "lsqr":  # Q read, and LSQR's few vectors
            columns = r + 8
        else:  # the truncated projection: Q and the bidiagonalisation's two (n, n) Lanczos arrays
            columns = r + 2 * len(p1["points/mu"]) + 1
    return memory_bytes(
        n_points=len(p1["points/mu"]),
        p=0 if psi is None else psi.shape[1],
        n_traj=len(art["demos"]["offsets"]) - 1,
        n_steps=len(art["demos"]["action"]),
        width=max(k // max(int(pol["n_options"]), 1), 1),
        k=k,
        basis=columns,
    )


def show(art: Artifact, out: str, *, features: int = 12) -> None:
    if art["select"].info.get("path") == "reduced":
        i = art["select"].info
        summary_table(
            "select (reduced path)",
            [
                ("Hessian test", i["hessian_test"]),
                *([("note", i["hessian_note"])] if i.get("hessian_note") else []),
                *([("warning", i["note"])] if i.get("note") else []),
                ("active theta / vartheta", f"{i['active_theta']} / {i['active_vartheta']}"),
                ("reward range", f"[{i['reward_min']:.4g}, {i['reward_max']:.4g}]"),
                ("written", out),
            ],
        )
        return
    g = art["select"]
    i = g.info
    summary_table(
        "select",
        [
            ("reward features", i["p2"]),
            ("kept", i["kept"]),
            ("sign flipped", i["flipped"]),
            ("active theta / vartheta", f"{i['active_theta']} / {i['active_vartheta']}"),
            *([("note", i["hessian_note"])] if i.get("hessian_note") else []),
            *([("warning", i["note"])] if i.get("note") else []),
            *hessian_rows(i),
            ("reward range", f"[{i['reward_min']:.4g}, {i['reward_max']:.4g}]"),
            ("written", out),
        ],
    )
    from rich.table import Table

    table = Table(title=f"per feature (first {features})", title_justify="left")
    for col in ("i", "tr theta", "class theta", "tr vartheta", "class vartheta", "sign", "weight"):
        table.add_column(col, justify="right")
    for k in range(min(features, len(g["sign"]))):
        table.add_row(
            str(k),
            f"{g['trace_theta'][k]:.3g}",
            CLASS_NAMES[int(g["class_theta"][k])],
            f"{g['trace_vartheta'][k]:.3g}",
            CLASS_NAMES[int(g["class_vartheta"][k])],
            f"{g['sign'][k]:+.0f}",
            f"{g['weight'][k]:.3g}",
        )
    if features:
        console.print(table)


def hessian_rows(info: dict) -> list[tuple[str, str]]:
    """The summary's rows on the two Hessians: how many termination Hessians are zero (the
    feature's return does not depend on the terminations) and how the opposite classes were
    decided (files written before 0.3.0 have neither)."""
    rows = []
    if "termination_hessian_zero" in info and info.get("hessian") != "theta":
        rows.append(("vartheta Hessians zero", f"{info['termination_hessian_zero']} (Pi psi = 0)"))
    d = info.get("disagreements")
    if d and d["opposite"] and info.get("hessian") == "both":
        rows.append(
            (
                "theta / vartheta opposite",
                f"{d['opposite']}: theta's class kept {d['decided_by_theta']}, vartheta's "
                f"{d['decided_by_vartheta']} ({info['resolution'].split(':')[0]})",
            )
        )
    return rows


@handles_errors
def command(
    source: InPath = "phase2.h5",
    out: OutPath = "reward.h5",
    baseline: Annotated[
        Literal["none", "mean", "weighted"],
        typer.Option(
            help="Baseline of the Hessian estimator: none, mean, or weighted "
            "(by ||g g^T + H||_F^2, as the CR-IRL reference intends)."
        ),
    ] = "weighted",
    definiteness: Annotated[
        Literal["strict", "dominant"],
        typer.Option(
            help="strict: NSD/PSD up to --definiteness-tol, indefinite "
            "features discarded; dominant: the CR-IRL heuristic, negative when "
            "lambda_max < -lambda_min (with --hessian both: of diag(H_theta / ||tr_theta||, "
            "H_vartheta / ||tr_vartheta||), paper section 5's scalarisation)."
        ),
    ] = "dominant",
    hessian: Annotated[
        Literal["theta", "vartheta", "both"],
        typer.Option(help="Which Hessians the test uses: theta, vartheta or both."),
    ] = "both",
    definiteness_tol: Annotated[
        float, typer.Option(help="Relative eigenvalue tolerance of the strict test.", min=0, max=1)
    ] = 1e-6,
    lambda_theta: Annotated[
        float | None, typer.Option(help="Weight of tr_theta (default 1/||tr_theta||).")
    ] = None,
    lambda_vartheta: Annotated[
        float | None, typer.Option(help="Weight of tr_vartheta (default 1/||tr_vartheta||).")
    ] = None,
    max_memory: MaxMemory = None,
    force: Force = False,
) -> None:
    """Hessian test and trace weights: the option-wise reward (Algorithm 1, steps 10-12).

    Keeps the features whose policy Hessians are negative semidefinite and weighs them by their
    traces. The termination Hessians weigh the returns of each feature's expected value over the
    actions (the terminations never change an action); where the two Hessians' classes are
    opposite, the dominant rule decides on the scalarised objective (paper section 5).
    """
    show(
        select_stage(
            source,
            out=out,
            force=force,
            baseline=baseline,
            definiteness=definiteness,
            hessian=hessian,
            definiteness_tol=definiteness_tol,
            lambda_theta=lambda_theta,
            lambda_vartheta=lambda_vartheta,
            max_memory=max_memory,
        ),
        out,
    )
