"""Car on the hill's claims of the paper (section 7.2) against the evaluations of several noise
levels: each claim, the figure it is read from, our number and the verdict, for
`ocrirl reproduce car-on-hill` to write into its report."""

from __future__ import annotations

from typing import Any

import numpy as np

from stages.common.report import compare_runs, iterations_to_reach

Claim = tuple[str, str, str, str]  # claim, figure, our number, verdict


def iterations_to_expert(g: Any) -> list[np.ndarray]:
    """Per condition of an /evaluate group, each run's FQI iterations until the return from the
    start reaches 90% of the expert's."""
    target = 0.9 * g["reference_start"][0]
    return [iterations_to_reach(g["returns_start"][m], target) for m in range(len(g.info["labels"]))]


def car_claims(groups: dict[float, Any]) -> list[Claim]:
    """The claims on convergence (against the original reward, and in one iteration without noise),
    against the controls (not in the paper), and on robustness to noise (BC and OCR-IRL)."""
    rows: list[Claim] = []
    for eps, g in groups.items():
        its = iterations_to_expert(g)
        c = compare_runs(its[0], its[1])  # original minus OCR-IRL: positive when OCR-IRL is faster
        rows.append(
            (
                f"noise {eps:g}: FQI with the recovered reward converges faster than with the original",
                "car_returns.png",
                f"{c.text()} iterations",
                c.verdict,
            )
        )
    first = groups[min(groups)]
    one = iterations_to_reach(first["returns_start"][1], 0.9 * first["reference_start"][0])
    rows.append(
        (
            "noise 0: OCR-IRL converges in one iteration",
            "car_returns.png",
            f"runs at 90% of the expert after one iteration: {int(np.sum(one == 1))}/{len(one)}",
            "agree" if np.all(one == 1) else "disagree",
        )
    )
    for eps, g in groups.items():
        its = iterations_to_expert(g)
        for m, label in enumerate(g.info["labels"][2:], start=2):
            c = compare_runs(its[m], its[1])  # control minus OCR-IRL: positive when OCR-IRL is faster
            rows.append(
                (
                    f"noise {eps:g}: the recovered reward beats the {label} (iterations to 90% of the "
                    "expert; not in the paper)",
                    "car_returns.png",
                    f"{c.text()} iterations",
                    c.verdict,
                )
            )
            grid = compare_runs(g["returns_grid"][1][:, -1], g["returns_grid"][m][:, -1])
            rows.append(
                (
                    f"noise {eps:g}: ... and its grid mean return at the last iteration (not in the paper)",
                    "car_returns.png",
                    grid.text(),
                    grid.verdict,
                )
            )
    bc = [g["reference_grid"][1] for g in groups.values()]
    rows.append(
        (
            "BC degrades as the noise grows (grid mean return)",
            "car_returns.png",
            " → ".join(f"{x:.3f}" for x in bc),
            "agree" if bc[-1] < bc[0] else "disagree",
        )
    )
    ocr = [g["returns_grid"][1][:, -1].mean() for g in groups.values()]
    rows.append(
        (
            "OCR-IRL stays robust to noise (grid mean return of its FQI policy, last iteration)",
            "car_returns.png",
            " → ".join(f"{x:.3f}" for x in ocr),
            "agree" if min(ocr) > 0.9 * max(ocr) > 0 else "disagree",
        )
    )
    return rows
