"""Four rooms' claims of the paper (section 7.1) against an evaluation's returns: each claim, the
figure it is read from, our number and the verdict (`stages.common.report.compare_runs`), for
`ocrirl reproduce four-rooms` to write into its report."""

from __future__ import annotations

from typing import Any

import numpy as np

from stages.common.report import compare_runs, per_run_mean

Claim = tuple[str, str, str, str]  # claim, figure, our number, verdict


def auc(g: Any, label: str) -> np.ndarray:
    """The per-run mean return (area under the curve) of condition `label` of an /evaluate group."""
    return per_run_mean(g["returns"][g.info["labels"].index(label)])


def four_rooms_claims(
    original: Any, transfer: Any, noisy: dict[float, Any], figures: dict[str, str]
) -> list[Claim]:
    """The claims on the original task (against the default reward and the baselines), on the
    transfer task, and with noisy experts (one per noise level), from their /evaluate groups."""
    rows: list[Claim] = []
    c = compare_runs(auc(original, "ocr-irl"), auc(original, "default"))
    rows.append(
        (
            "OCR-IRL's reward converges faster than the default reward (mean return over the episodes)",
            figures["original"],
            c.text(),
            c.verdict,
        )
    )
    c = compare_runs(auc(original, "ocr-irl"), auc(original, "me-irl"))
    rows.append(("... and faster than ME-IRL's", figures["original"], c.text(), c.verdict))
    for name in ("lpal", "cr-irl"):
        c = compare_runs(auc(original, "ocr-irl"), auc(original, name))
        claim = (
            "OCR-IRL beats LPAL (state features)"
            if name == "lpal"
            else "the hierarchy helps: OCR-IRL beats CR-IRL, the same method without options "
            "(not in the paper)"
        )
        rows.append((claim, figures["original"], c.text(), c.verdict))
    best = auc(transfer, "ocr-irl alpha=0.8")
    cs = [compare_runs(best, auc(transfer, f"ocr-irl alpha={a}")) for a in ("0.2", "0.5")]
    verdict = (
        "agree"
        if all(x.verdict == "agree" for x in cs)
        else ("disagree" if any(x.verdict == "disagree" for x in cs) else "inconclusive")
    )
    rows.append(
        (
            "transfer: alpha = 0.8 outperforms alpha = 0.2 and 0.5",
            figures["transfer"],
            " / ".join(x.text() for x in cs),
            verdict,
        )
    )
    c = compare_runs(auc(transfer, "ocr-irl alpha=0.8"), auc(transfer, "default"))
    rows.append(
        (
            "transfer: the OCR-IRL mix (alpha = 0.8) learns faster than the default reward",
            figures["transfer"],
            c.text(),
            c.verdict,
        )
    )
    c = compare_runs(auc(transfer, "me-irl alpha=0.8"), auc(transfer, "default"))
    rows.append(
        (
            "transfer: ME-IRL's reward has no effect (alpha = 0.8 against default)",
            figures["transfer"],
            c.text(),
            "agree" if c.verdict == "inconclusive" else "disagree",
        )
    )
    for eps, g in noisy.items():
        c = compare_runs(auc(g, "ocr-irl"), auc(g, "default"))
        rows.append(
            (
                f"noise {eps:g}: OCR-IRL's reward from noisy demonstrations still beats the default",
                figures[f"noise {eps:g}"],
                c.text(),
                c.verdict,
            )
        )
    return rows
