"""`ocrirl phase1`: the Q-feature basis Phi of the null spaces (paper section 3)."""

from __future__ import annotations

from typing import Annotated, Literal

import typer

from ocrirl_cli.common import (
    Force,
    InPath,
    OutPath,
    handles_errors,
    load_input,
    make_params,
    memory_budget,
    run_stage,
    summary_table,
)
from schemas.artifact import Artifact
from stages.domains import domain_named

Features = Literal["tabular", "rooms", "rooms-xy", "rbf", "given"]


def phase1_stage(
    source: str | Artifact,
    *,
    out: str,
    force: bool,
    rank_tol: float,
    fit_expert: bool | None,
    policy_features: str | None,
    l2: float,
    knn: int = 10,
    max_memory: float | None = None,
    path: str = "auto",
) -> Artifact:
    max_bytes = memory_budget(max_memory)
    if policy_features is not None and fit_expert is False:
        raise typer.BadParameter("--policy-features chooses the class of a fitted expert: drop --own-expert")

    artifact = load_input("phase1", source, out=out, force=force)
    domain = domain_named(artifact["demos"].params["domain"])
    try:
        fit_expert, features = domain.phase1_choices(fit_expert, policy_features, artifact["demos"])
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        return domain.phase1(
            art["demos"],
            features=features,
            fit_expert=fit_expert,
            rank_tol=rank_tol,
            l2=l2,
            knn=knn,
            max_bytes=max_bytes,
            path=path,
        )

    params = make_params(
        "phase1",
        rank_tol=rank_tol,
        fit_expert=fit_expert,
        policy_features=features,
        l2=l2,
        knn=knn,
        path=path,
    )
    return run_stage("phase1", source=artifact, out=out, force=force, params=params, compute=compute)


def show(art: Artifact, out: str) -> None:
    i = art["phase1"].info
    rows = [
        ("expert parameters", i["expert_source"]),
        ("points n", i["n_points"]),
        ("theta size k", i["n_theta"]),
        ("vartheta size k'", i["n_vartheta"]),
        ("arrival rows", f"{i['n_arrivals']} ({i['arrivals_without_estimate']} without Q_Omega estimate)"),
        ("rank (tol)", f"{i['rank']} ({i['rank_tol']:g})"),
        ("null space of X1 alone", i["nullity_x1"]),
        ("null space of X2 alone", i["nullity_x2"]),
        ("Q-features p", i["p"]),
        ("points pinned to zero", i["pinned"]),
        ("path", i["path"] + (f" (--path auto: {i['auto']})" if "auto" in i else "")),
        ("aggregation", i["aggregation"]),
        ("written", out),
    ]
    summary_table("phase1", rows)
    if i["p"] == 0:
        from ocrirl_cli.common import console

        console.print(
            "[yellow]warning:[/] no compatible Q-feature: every point is pinned to zero. "
            + domain_named(art["demos"].params["domain"]).no_feature_hint(i),
            soft_wrap=True,
        )


def command(
    source: InPath = "demos.h5",
    out: OutPath = "phase1.h5",
    rank_tol: Annotated[
        float, typer.Option(help="Rank tolerance, relative to the largest singular value.", min=0, max=1)
    ] = 1e-10,
    fit_expert: Annotated[
        bool | None,
        typer.Option(
            "--fit-expert/--own-expert",
            help="Fit the expert's parametrisation to the demonstrations by L2-regularised maximum "
            "likelihood, or use /demos/expert as it is. Default: fit in four rooms (linear in "
            "--policy-features, as `ocrirl run`), the expert's own in car on the hill.",
            show_default=False,
        ),
    ] = None,
    policy_features: Annotated[
        Features | None,
        typer.Option(
            help="State features of the fitted policy class: four rooms tabular, rooms (one-hot "
            "room) or rooms-xy (room and room-local coordinates; the default); car on the hill rbf "
            "(the Gaussian RBF grid of /demos); imported data tabular or given (the file's state_features)."
        ),
    ] = None,
    l2: Annotated[float, typer.Option(help="L2 penalty of --fit-expert.", min=0)] = 1e-3,
    knn: Annotated[
        int, typer.Option(help="Neighbours of the k-NN estimate of Q_Omega (continuous domains).", min=1)
    ] = 10,
    path: Annotated[
        Literal["dense", "reduced", "auto"],
        typer.Option(
            help="dense: the Q-feature basis Phi (the reference path); reduced: only the "
            "constraints' row space, phase 2 forms no Psi and select keeps every feature "
            "(SPEC section 8); auto (the default): dense up to 3,000 points, within --max-memory and "
            "while the dense Hessian test's work p k^3 (p the Q-features the dense SVD finds, k the "
            "policy parameters) is at most 1e11, else reduced (the choice and why are recorded)."
        ),
    ] = "auto",
    max_memory: Annotated[
        float | None,
        typer.Option(
            help="Memory budget of the dense path in GiB (default: 60% of this machine's); a "
            "larger problem is refused before any large allocation.",
            min=0,
        ),
    ] = None,
    force: Force = False,
) -> None:
    """Q-features that make the expert stationary: the null spaces (Algorithm 1, steps 1-7).

    The basis Phi of the Q-features under which the expert's intra-option policy gradient and
    termination gradient vanish.
    """
    show(
        phase1_stage(
            source,
            out=out,
            force=force,
            rank_tol=rank_tol,
            fit_expert=fit_expert,
            policy_features=policy_features,
            l2=l2,
            knn=knn,
            max_memory=max_memory,
            path=path,
        ),
        out,
    )


command = handles_errors(command)
