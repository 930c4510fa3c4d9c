"""Taking a recovered reward out (`ocrirl export`): plain arrays in an `.npz`, or a `.csv` table.

Tabular domains (four rooms, imported tabular data): `reward` (S, A), the merged reward a learner
uses, as `extend` stored it (imported data: placed against the absorbing value); `reward_option`
(K, S, A), the option-wise rewards it merges: `reward = sum_w pi_omega[:, w, None] *
reward_option[w]` with `pi_omega` (S, K), the policy over options of the merge
(`stages.method.extend.option_tables_merging_to`: /extend's option tables placed like the merged
one); `visited` (K, S, A) the demonstrated (option, state, action), `demonstrated` (S, A) the
same merged over options, `support` (S, A) the pairs the reward treats as the expert's (imported
data: after the share test and the generalisation to undemonstrated states; else
`demonstrated`); imported data's `ends` (S,) the absorbing states the demonstrations ended in
(an arrival in any other costs `stages.method.support.terminal_values`, what `evaluate`'s
learner adds at such a step: `TabularReward.transition_reward`); the controls `control_NAME`
(S, A) when stored. The CSV holds one row per
(state, action): `state,action,reward,visited,support` (visited: `demonstrated`).

Car on the hill and imported continuous states (the kernel k-NN model of `/extend`): the
support `support_states` (n, d), `support_actions` (n,), `values` (n,), `terminal_states` and
the model's scalars (`k`, `sigma_s`, `sigma_a`, `state_scale`, `action_scale`,
`support_radius`, `terminal_radius`, `support_share`, `support_k`, where set; imported
continuous data's `actions` and `state_bounds` too); `schemas.load_reward_model` rebuilds the
callable from the artifact.

Every file also holds `domain` (a string) and `source` (the method: ocr-irl or a baseline).
Written atomically: a temporary file beside the target, renamed when complete.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from schemas.artifact import Artifact, ArtifactError, atomic_path, check_output

MODEL_SCALARS = (
    "k",
    "sigma_s",
    "sigma_a",
    "state_scale",
    "action_scale",
    "support_radius",
    "terminal_radius",
    "support_share",
    "support_k",
    "actions",
    "state_bounds",
)


def reward_arrays(art: Artifact) -> dict[str, np.ndarray]:
    """The arrays `ocrirl export` writes, from an artifact holding /demos and /extend."""
    g = art["extend"]
    out = {
        "domain": np.array(art["demos"].params["domain"]),
        "source": np.array(g.params.get("source", "ocr-irl")),
    }
    controls = {f"control_{c}": g[f"controls/{c}"] for c in g.info.get("controls", [])}
    if "reward" in g.arrays:
        return out | tabular_arrays(art) | controls
    out |= {
        "support_states": g["support_states"],
        "support_actions": g["support_actions"],
        "values": g["values"],
    }
    if "terminal_states" in g.arrays:
        out["terminal_states"] = g["terminal_states"]
    out |= {name: np.asarray(g.info[name]) for name in MODEL_SCALARS if g.info.get(name) is not None}
    return out | controls


def merge_weights(art: Artifact, n_options: int, n_states: int) -> np.ndarray:
    """(S, K) the policy over options the merged reward was made with: /phase1's pi_omega_table
    (ones for one option, as a baseline's single table)."""
    if n_options == 1:
        return np.ones((n_states, 1))
    if "phase1" not in art or "pi_omega_table" not in art["phase1"].arrays:
        raise ArtifactError("export: the option tables need /phase1's policy over options (pi_omega_table)")
    return np.asarray(art["phase1"]["pi_omega_table"], float)


def tabular_arrays(art: Artifact) -> dict[str, np.ndarray]:
    """The tabular reward's arrays, consistent with each other (module docstring): the merged
    reward, the option tables that merge into it, the merge's weights, the masks."""
    g = art["extend"]
    raw, reward, visited = g["reward_option"], g["reward"], g["visited"]
    K, S, _ = raw.shape
    pi_omega = merge_weights(art, K, S)
    demonstrated = visited.any(axis=0)
    placed, completed = "termination" in g.info, g.info.get("completion", "none") != "none"
    if "support" in g.arrays:
        support = np.asarray(g["support"], bool)
    elif placed and not completed:  # written before /extend stored it: read off the placement
        from stages.domains.imported.tabular import placed_support

        support = placed_support(
            reward, g.info["termination"]["relation"], g.info["termination"]["step_margin"]
        )
    else:
        support = demonstrated
    option = raw
    if placed or completed:
        from stages.method.extend import option_tables_merging_to

        option = option_tables_merging_to(
            raw, pi_omega, reward, part=support, rows=demonstrated.any(axis=1), affine=not completed
        )
    return {
        "reward": reward,
        "reward_option": option,
        "pi_omega": pi_omega,
        "visited": visited,
        "demonstrated": demonstrated,
        "support": support,
    } | ({"ends": np.asarray(g["ends"], bool)} if "ends" in g.arrays else {})


def reward_csv(arrays: dict[str, np.ndarray]) -> str:
    """One row per (state, action) of a tabular reward: state,action,reward,visited,support."""
    if "reward" not in arrays:
        raise ArtifactError(
            "a .csv holds a reward table (tabular domains); the car-on-the-hill model is a kernel "
            "over its support points: export it to .npz"
        )
    S, A = arrays["reward"].shape
    visited, support = arrays["demonstrated"], arrays["support"]
    lines = ["state,action,reward,visited,support"]
    lines += [
        f"{s},{a},{float(arrays['reward'][s, a])!r},{int(visited[s, a])},{int(support[s, a])}"
        for s in range(S)
        for a in range(A)
    ]
    return "\n".join(lines) + "\n"


def write_export(arrays: dict[str, np.ndarray], target: str | Path, *, force: bool) -> None:
    """Write the arrays to `target` (.npz or .csv, by its suffix), atomically."""
    suffix = Path(target).suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise ArtifactError(f"--out '{target}': export writes .npz or .csv files")
    check_output(target, force=force)
    text = reward_csv(arrays) if suffix == ".csv" else None
    with atomic_path(target) as tmp, open(tmp, "wb") as fh:
        if text is not None:
            fh.write(text.encode())
        else:
            np.savez(fh, **arrays)
