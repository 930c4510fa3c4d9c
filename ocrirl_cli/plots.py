"""Figures (matplotlib, Agg backend), written atomically like the artifacts."""

from __future__ import annotations

import numpy as np

from schemas.artifact import atomic_path


def learning_curves_png(
    path: str,
    *,
    mean: np.ndarray,
    std: np.ndarray,
    labels: list[str],
    runs: int,
    title: str,
    reference: tuple[str, float] | None = None,
    ylabel: str = "return under the default reward",
    xlabel: str = "episode",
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
    if reference is not None:
        ax.axhline(reference[1], color="gray", ls=":", lw=1.4, label=reference[0])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(f"{title} (band: mean +- 1 s.e.)")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)


def car_returns_png(path: str, groups: list, *, titles: list[str]) -> None:
    """One panel per noise level: FQI return from (-0.5, 0) against iteration for the original and
    the recovered reward (mean and one standard error over runs), expert and BC as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.6), dpi=120, squeeze=False)
    for ax, g, title in zip(axes[0], groups, titles, strict=True):
        ret = g["returns_start"]  # (m, runs, iterations)
        it = np.arange(1, ret.shape[2] + 1)
        for m, label in enumerate(g.info["labels"]):
            mean, err = ret[m].mean(axis=0), ret[m].std(axis=0) / np.sqrt(ret.shape[1])
            ax.plot(it, mean, label=f"FQI, {label} reward", lw=1.4)
            ax.fill_between(it, mean - err, mean + err, alpha=0.25)
        ax.axhline(g["reference_start"][0], color="k", ls="--", lw=1, label="expert")
        ax.axhline(g["reference_start"][1], color="gray", ls=":", lw=1.4, label="BC")
        ax.set_xlabel("FQI iteration")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("discounted return from (-0.5, 0)")
    axes[0][-1].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    _save(fig, path, plt)


def car_trajectories_png(path: str, groups: list, *, titles: list[str]) -> None:
    """One panel per noise level: expert, BC and OCR-IRL trajectories from (-0.5, 0) in the (p, v) plane."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.6), dpi=120, squeeze=False)
    styles = {"expert": ("k", "-"), "bc": ("tab:gray", ":"), "ocr-irl": ("tab:orange", "--")}
    for ax, g, title in zip(axes[0], groups, titles, strict=True):
        for traj, length, label in zip(
            g["trajectories"], g["trajectory_lengths"], g.info["trajectory_labels"], strict=True
        ):
            color, ls = styles.get(label, ("b", "-"))
            ax.plot(
                traj[: length + 1, 0],
                traj[: length + 1, 1],
                ls=ls,
                color=color,
                marker=".",
                ms=3,
                label=f"{label} ({length} steps)",
            )
        ax.set_xlim(-1.05, 1.05)
        ax.set_ylim(-3.1, 3.1)
        ax.set_xlabel("position p")
        ax.set_title(title)
        ax.legend(fontsize=7, loc="lower right")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("velocity v")
    fig.tight_layout()
    _save(fig, path, plt)


def _save(fig, path: str, plt) -> None:
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)


def four_rooms_reward_png(
    path: str,
    *,
    reward: np.ndarray,
    reward_option: np.ndarray,
    cells: np.ndarray,
    walls: np.ndarray,
    moves: np.ndarray,
    visited: np.ndarray,
    goal: int,
) -> None:
    """The extended reward as maps: per state the best action's value (colour) and an arrow for it
    where one action is strictly best, visited states ringed; the merged reward R(s, a) first (its
    rings: every demonstrated state), then each option's R_w(s, a) (the option's visited states).

    reward (S, A), reward_option (K, S, A), cells (S, 2) as (row, column), walls (H, W) bool,
    moves (A, 2) the actions' (row, column) steps, visited (K, S, A) bool, goal a state index.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tables = [("merged R(s, a)", reward, visited.any(axis=(0, 2)))]
    tables += [(f"option {w}: R_w(s, a)", t, visited[w].any(axis=1)) for w, t in enumerate(reward_option)]
    fig, axes = plt.subplots(1, len(tables), figsize=(3.3 * len(tables), 3.6), dpi=120, squeeze=False)
    for ax, (title, table, seen) in zip(axes[0], tables, strict=True):
        image = np.full(walls.shape, np.nan)
        image[cells[:, 0], cells[:, 1]] = table.max(axis=1)
        shown = ax.imshow(np.ma.masked_invalid(image), cmap="viridis")
        ax.imshow(np.ma.masked_where(~walls, walls), cmap="gray_r", vmin=0, vmax=1.5)
        top = table.max(axis=1, keepdims=True)
        strict = (table >= top).sum(axis=1) == 1
        best = moves[table.argmax(axis=1)][strict]
        ax.quiver(
            cells[strict, 1], cells[strict, 0], best[:, 1], -best[:, 0], scale=22, width=0.008, color="w"
        )
        ax.scatter(cells[seen, 1], cells[seen, 0], s=46, facecolors="none", edgecolors="tab:red", lw=0.8)
        ax.scatter([cells[goal, 1]], [cells[goal, 0]], marker="*", s=90, color="gold", edgecolors="k")
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.02)
    fig.suptitle(
        "best action's reward (colour; arrow where one action is best); red rings: visited states", fontsize=9
    )
    fig.tight_layout()
    _save(fig, path, plt)


def car_reward_png(
    path: str,
    *,
    grid_p: np.ndarray,
    grid_v: np.ndarray,
    values: np.ndarray,
    actions: np.ndarray,
    demos,
    axis_labels: tuple[str, str] = ("position p", "velocity v"),
) -> None:
    """The extended car reward over the (p, v) plane, one panel per action, the demonstrated
    (s, a) of that action drawn on top. values (A, len(grid_v), len(grid_p)); demos: (states (T, 2),
    actions (T,))."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(actions), figsize=(4.6 * len(actions), 3.8), dpi=120, squeeze=False)
    lo, hi = float(values.min()), float(values.max())
    states, taken = demos
    for ax, u, table in zip(axes[0], actions, values, strict=True):
        shown = ax.pcolormesh(grid_p, grid_v, table, shading="auto", cmap="viridis", vmin=lo, vmax=hi)
        mine = taken == u
        ax.scatter(states[mine, 0], states[mine, 1], s=3, color="tab:red", label=f"demonstrated, a = {u:+g}")
        ax.scatter(states[~mine, 0], states[~mine, 1], s=3, color="w", alpha=0.5, label="other action")
        ax.set_xlabel(axis_labels[0])
        ax.set_title(f"R(s, a = {u:+g})")
        ax.legend(fontsize=7, loc="lower right")
        fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.02)
    axes[0][0].set_ylabel(axis_labels[1])
    fig.tight_layout()
    _save(fig, path, plt)


def reward_table_png(path: str, *, reward: np.ndarray, visited: np.ndarray) -> None:
    """A tabular reward R(s, a) (S, A) as an image, states down, actions across; the pairs a
    demonstration visited are dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    S, A = reward.shape
    fig, ax = plt.subplots(figsize=(max(3.0, 0.5 * A + 2), min(12.0, max(3.0, 0.12 * S + 1.5))), dpi=120)
    im = ax.imshow(reward, aspect="auto", cmap="viridis", interpolation="nearest")
    s, a = np.nonzero(visited)
    ax.scatter(a, s, s=6, c="white", label="demonstrated")
    ax.set_xlabel("action")
    ax.set_ylabel("state")
    ax.set_title("extended reward R(s, a)")
    ax.legend(loc="upper right", fontsize=7)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    _save(fig, path, plt)


FIGURES = {
    "reward_table": reward_table_png,
    "learning_curves": learning_curves_png,
    "car_returns": car_returns_png,
    "four_rooms_reward": four_rooms_reward_png,
    "car_reward": car_reward_png,
}


def draw(figure, path: str) -> None:
    """Draw a domain's `stages.domains.Figure` to the PNG file `path`."""
    FIGURES[figure.kind](path, **figure.data)
