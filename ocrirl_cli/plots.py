"""Figures (matplotlib, Agg backend), written atomically like the artifacts."""

from __future__ import annotations

import numpy as np

from schemas.artifact import atomic_path


def learning_curves_png(
    path: str, *, mean: np.ndarray, std: np.ndarray, labels: list[str], runs: int, title: str
) -> None:
    """Mean return against episode with a band of one standard error (mean +- std / sqrt(runs))."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    episodes = np.arange(1, mean.shape[1] + 1)
    for m, s, label in zip(mean, std, labels, strict=True):
        err = s / np.sqrt(runs)
        ax.plot(episodes, m, label=label, lw=1.4)
        ax.fill_between(episodes, m - err, m + err, alpha=0.25)
    ax.set_xlabel("episode")
    ax.set_ylabel("return under the default reward")
    ax.set_title(f"{title} (band: mean +- 1 s.e.)")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
