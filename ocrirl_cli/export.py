"""`ocrirl export`: the recovered reward out of an artifact, as plain arrays (schemas.exports)."""

from __future__ import annotations

from typing import Annotated

import typer

from ocrirl_cli.common import Force, InPath, handles_errors, summary_table
from schemas.artifact import read_artifact
from schemas.exports import reward_arrays, write_export


@handles_errors
def command(
    source: InPath = "model.h5",
    out: Annotated[
        str, typer.Option("--out", "-o", help="reward.npz (every domain) or reward.csv (tabular).")
    ] = "reward.npz",
    force: Force = False,
) -> None:
    """Write the extended reward to .npz (the table, or car's kernel model) or .csv (tabular).

    Tabular: reward (S, A), reward_option (K, S, A) that merges into it with pi_omega (S, K),
    visited (K, S, A), the demonstrated and support masks (S, A), the controls (README's table).
    Continuous states (car on the hill, imported): the support points, their values and the
    model's scalars. In Python,
    `schemas.load_reward_model(path)` gives the reward as a callable R(states, actions).
    """
    art = read_artifact(source, needs=("demos", "extend"), stage="export")
    arrays = reward_arrays(art)
    write_export(arrays, out, force=force)
    shape = arrays["reward"].shape if "reward" in arrays else arrays["values"].shape
    summary_table(
        "export",
        [
            ("domain", str(arrays["domain"])),
            ("reward", f"{'table (S, A)' if 'reward' in arrays else 'kernel support (n,)'} {shape}"),
            ("arrays", ", ".join(k for k in arrays if k not in ("domain", "source"))),
            ("written", out),
        ],
    )
