"""`ocrirl extend`: the recovered reward at state-action pairs no demonstration visited."""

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
    existing_file,
    handles_errors,
    load_input,
    make_params,
    run_stage,
    summary_table,
)
from ocrirl_cli.plots import draw
from schemas.artifact import Artifact
from stages.domains import domain_named


def extend_memory(art: Artifact, k: int) -> int:
    """Estimated peak of extend (bytes) from the sizes: per point (n) its coordinates and k-d trees
    (8 (d + 2) numbers) and k neighbours' distances and indices; per option, state and action
    (tabular: the pi_Omega table's rows S) twelve tables (the reward, its two controls, their
    merges and fills)."""
    p1 = art["phase1"]
    n = len(p1["points/mu"])
    state = art["demos"]["state"]
    d = state.shape[1] if state.ndim == 2 else 1
    table = p1.arrays.get("pi_omega_table")
    rows, K = table.shape if table is not None and table.ndim == 2 else (0, 0)
    A = int(art["demos"].info["domain"].get("n_actions") or 2)
    return 8 * (n * (8 * (d + 2) + 2 * k) + 12 * rows * K * A)


def extend_stage(
    source: str | Artifact,
    *,
    out: str,
    force: bool,
    method: str | None = None,
    k: int | None = None,
    sigma_s: float | None = None,
    sigma_a: float | None = None,
    completion: str = "none",
    support_radius: float | None = None,
    support_share: float | None = None,
    env: str | None = None,
    plot: str | None = None,
    max_memory: float | None = None,
) -> Artifact:
    artifact = load_input("extend", source, out=out, force=force)
    existing_file(plot, force=force, what="figure")
    domain = domain_named(artifact["demos"].params["domain"])
    if plot is not None:
        domain.check_reward_figure(artifact)
    given = [
        name for name, v in (("--k", k), ("--sigma-s", sigma_s), ("--sigma-a", sigma_a)) if v is not None
    ]
    if given and not domain.kernel_settings:
        raise typer.BadParameter(
            f"{', '.join(given)}: {domain.title} extend without a kernel (the share test, the fitted expert "
            "at undemonstrated states); drop the option"
        )
    d = domain.extend_defaults
    method, k = method or d.fill, k or d.k
    sigma_s = d.sigma_s if sigma_s is None else sigma_s  # 0 is refused by ExtendParams, not replaced
    sigma_a = d.sigma_a if sigma_a is None else sigma_a
    try:
        domain.check_extend(
            fill=method, completion=completion, support_radius=support_radius, support_share=support_share
        )
        domain.check_completion_env(completion, env)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    params = make_params(
        "extend",
        method=method,
        k=k,
        sigma_s=sigma_s,
        sigma_a=sigma_a,
        completion=completion,
        support_radius=support_radius,
        support_share=support_share,
        env=env,
    )

    check_memory(extend_memory(artifact, k), max_memory, "extend", "a smaller --k")

    def compute(art: Artifact, progress) -> tuple[dict, dict]:
        return domain.extend(
            art,
            fill=method,
            k=k,
            sigma_s=sigma_s,
            sigma_a=sigma_a,
            completion=completion,
            support_radius=support_radius,
            support_share=support_share,
            env=env,
        )

    art = run_stage("extend", source=artifact, out=out, force=force, params=params, compute=compute)
    if plot is not None:
        reward_png(art, plot)
    return art


def reward_png(art: Artifact, path: str) -> None:
    """The figure of the extended reward (four rooms' maps, car's (p, v) planes per action)."""
    draw(domain_named(art["demos"].params["domain"]).reward_figure(art), path)


def show(art: Artifact, out: str) -> None:
    g = art["extend"]
    i = g.info
    if "values" in g.arrays:
        rows = [
            ("method", "kernel k-NN" + (", off-support pairs filled below" if i["method"] == "min" else "")),
            ("support points", i["n_support"]),
            ("k", i["k"]),
            ("sigma_S / sigma_A (scaled units)", f"{i['sigma_s']:g} / {i['sigma_a']:g}"),
        ]
        if i.get("support_radius") is not None:
            rows.append(("support radius (scaled state units)", f"{i['support_radius']:.4g}"))
        if i.get("support_share"):
            share = f"{i['support_share']:.3g} of {i['support_k']}"
            rows.append(("least share of an action's neighbours", share))
        if i.get("endings") is not None:
            e = i["endings"]
            ended = f"{e['confirmed']} of {e['demonstrated']} (another within the terminal radius)"
            rows.append(("demonstrated endings kept", ended))
    else:
        rows = [
            ("fill", i["method"]),
            ("completion", i.get("completion", "none")),
            ("visited (w, s, a)", i["visited"]),
            ("filled (w, s, a)", i["filled"]),
        ]
    for label, r in i.get("ranking", {}).items():
        rows.append(
            (
                f"{label}: demonstrated action ranked highest",
                f"{100 * r['strict']:.0f}% of demonstrated states ({100 * r['tie']:.0f}% ties)",
            )
        )
    r = g["values"] if "values" in g.arrays else g["reward"]
    summary_table("extend", [*rows, ("reward range", f"[{r.min():.4g}, {r.max():.4g}]"), ("written", out)])


@handles_errors
def command(
    source: InPath = "reward.h5",
    out: OutPath = "model.h5",
    method: Annotated[
        Literal["min", "zero", "knn"],
        typer.Option(
            "--fill",
            "--method",
            help="min (default): pairs no demonstration visited (four rooms) or that lie off the "
            "demonstrations' support (car, see --support-radius) get one visited range below the "
            "least visited value; zero: unvisited (w, s, a) get 0 (four rooms); knn: Gaussian-kernel "
            "k-NN alone, no support test.",
        ),
    ] = None,
    completion: Annotated[
        Literal["none", "optimal-value"],
        typer.Option(
            "--complete",
            help="Four rooms, or imported tabular data with --env: optimal-value shapes the merged "
            "reward R by its own optimal value on the known model (Q*_R - V*_R: the same optimal "
            "policies, dense guidance); the controls alike.",
        ),
    ] = "none",
    support_radius: Annotated[
        float | None,
        typer.Option(
            help="Car, --fill min: a query (s, a) is on the support when a demonstration of action a "
            "lies within this distance in scaled state units (p, v/3); default twice the median "
            "distance between neighbouring demonstrations of one action.",
            min=0,
        ),
    ] = None,
    support_share: Annotated[
        float | None,
        typer.Option(
            help="--fill min: a pair (s, a) is also off the support when action a holds less than "
            "this share of the demonstrations at s (tabular: of option w's steps at s; car and "
            "continuous: of the k demonstrations nearest to s) — a noisy expert's rare actions; "
            "default 1/|A|, 0 turns the test off.",
            min=0,
            max=1,
        ),
    ] = None,
    k: Annotated[
        int | None, typer.Option("--k", help="Neighbours of the kernel k-NN (default 4 / 10).", min=1)
    ] = None,
    sigma_s: Annotated[
        float | None,
        typer.Option(
            help="Kernel width in state coordinates: grid cells (default 1) or per-dimension "
            "scaled units (default 0.05).",
            min=0,
        ),
    ] = None,
    sigma_a: Annotated[
        float | None,
        typer.Option(
            help="Kernel width in action coordinates: one-hot (default 1) or scaled to [-1, 1] "
            "(default 0.25).",
            min=0,
        ),
    ] = None,
    env: Annotated[
        str | None,
        typer.Option(
            help="Imported tabular data: a gymnasium toy-text environment (FrozenLake, CliffWalking, "
            "Taxi) whose transition table is the model of --complete optimal-value.",
        ),
    ] = None,
    plot: Annotated[
        str | None, typer.Option(help="Write the figure of the extended reward to this PNG file.")
    ] = None,
    max_memory: MaxMemory = None,
    force: Force = False,
) -> None:
    """The reward at unvisited (option, state, action) and merged over options (paper 6, 7.2).

    Carries the option-wise reward to every (option, state, action) and merges it over options
    with the policy over options. Beside it, the two controls every evaluation trains on, extended
    the same way: the support indicator (0 on the demonstrations, the fill elsewhere) and -R.
    """
    show(
        extend_stage(
            source,
            out=out,
            force=force,
            method=method,
            k=k,
            sigma_s=sigma_s,
            sigma_a=sigma_a,
            completion=completion,
            support_radius=support_radius,
            support_share=support_share,
            env=env,
            plot=plot,
            max_memory=max_memory,
        ),
        out,
    )
    if plot:
        console.print(f"figure: {plot}")
