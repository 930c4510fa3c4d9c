"""`ocrirl baseline METHOD`: the rewards a researcher would try instead, in OCR-IRL's format.

Each baseline reads demonstrations and writes an artifact holding /demos and an /extend group
with the reward tables, so `ocrirl evaluate --compare FILE` trains on it exactly as on OCR-IRL's
reward (four rooms).
"""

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
    run_stage,
    summary_table,
)
from schemas.artifact import Artifact
from stages.common.errors import UserError
from stages.domains import domain_named
from stages.domains.four_rooms.baselines import cr_irl_four_rooms, lpal_four_rooms, me_irl_four_rooms
from stages.domains.four_rooms.stages import env_from_demos
from stages.learners.rollouts import demos_from

Method = Literal["me-irl", "lpal", "cr-irl"]


def baseline_stage(
    method: str,
    source: str | Artifact,
    *,
    out: str,
    force: bool,
    l2: float = 1e-3,
    rank_tol: float = 1e-10,
    policy_features: str = "rooms-xy",
) -> Artifact:
    artifact = load_input("phase1", source, out=out, force=force)  # needs /demos only
    if not domain_named(artifact["demos"].params["domain"]).has_baselines:
        raise UserError(
            "baselines are implemented for four rooms; car on the hill compares with BC in `evaluate`"
        )
    artifact = Artifact(groups={"demos": artifact["demos"]}, source=artifact.source)
    settings = {
        "me-irl": {"l2": l2, "features": "one-hot states"},
        "lpal": {"features": "one-hot states"},
        "cr-irl": {"rank_tol": rank_tol, "policy_features": policy_features, "l2": l2},
    }[method]
    params = make_params(
        "extend", source=method, method="min" if method == "cr-irl" else "state-reward", baseline=settings
    )

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        demos, env = demos_from(art["demos"].arrays), env_from_demos(art["demos"].info)
        if method == "me-irl":
            return me_irl_four_rooms(demos, env, l2=l2)
        if method == "lpal":
            return lpal_four_rooms(demos, env)
        return cr_irl_four_rooms(
            demos, env, policy_features=env.state_features(policy_features), rank_tol=rank_tol, l2=l2
        )

    return run_stage("extend", source=artifact, out=out, force=force, params=params, compute=compute)


@handles_errors
def command(
    method: Annotated[
        Method,
        typer.Argument(
            help="me-irl (Ziebart 2008), lpal (Syed et al. 2008) or cr-irl "
            "(Metelli et al. 2017: OCR-IRL without options)."
        ),
    ],
    source: InPath = "demos.h5",
    out: OutPath = "baseline.h5",
    l2: Annotated[
        float, typer.Option(help="L2 penalty (ME-IRL weights; CR-IRL's fitted policy).", min=0)
    ] = 1e-3,
    rank_tol: Annotated[float, typer.Option(help="CR-IRL: Phase 1 rank tolerance.", min=0, max=1)] = 1e-10,
    policy_features: Annotated[
        Literal["tabular", "rooms", "rooms-xy"],
        typer.Option(help="CR-IRL: state features of the fitted (single-option) policy."),
    ] = "rooms-xy",
    force: Force = False,
) -> None:
    """A baseline reward from the demonstrations, stored like OCR-IRL's extended reward."""
    art = baseline_stage(
        method, source, out=out, force=force, l2=l2, rank_tol=rank_tol, policy_features=policy_features
    )
    i = art["extend"].info
    summary_table(
        f"baseline {method}", [(k, v) for k, v in i.items() if not isinstance(v, dict)] + [("written", out)]
    )
