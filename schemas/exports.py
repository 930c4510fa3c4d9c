"""Taking a recovered reward out (`ocrirl export`): plain arrays in an `.npz`, or a `.csv` table.

Tabular domains (four rooms, imported tabular data): `reward` (S, A), the merged reward a learner
uses; `reward_option` (K, S, A) and `visited` (K, S, A); the controls `control_support` and
`control_negated` (S, A) when stored. The CSV holds one row per (state, action): `state,action,
reward,visited` (visited: a demonstration took the action there under some option).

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
        out |= {"reward": g["reward"], "reward_option": g["reward_option"], "visited": g["visited"]}
        return out | controls
    out |= {
        "support_states": g["support_states"],
        "support_actions": g["support_actions"],
        "values": g["values"],
    }
    if "terminal_states" in g.arrays:
        out["terminal_states"] = g["terminal_states"]
    out |= {name: np.asarray(g.info[name]) for name in MODEL_SCALARS if g.info.get(name) is not None}
    return out | controls


def reward_csv(arrays: dict[str, np.ndarray]) -> str:
    """One row per (state, action) of a tabular reward: state,action,reward,visited."""
    if "reward" not in arrays:
        raise ArtifactError(
            "a .csv holds a reward table (tabular domains); the car-on-the-hill model is a kernel "
            "over its support points: export it to .npz"
        )
    S, A = arrays["reward"].shape
    visited = arrays["visited"].any(axis=0)
    lines = ["state,action,reward,visited"]
    lines += [
        f"{s},{a},{float(arrays['reward'][s, a])!r},{int(visited[s, a])}" for s in range(S) for a in range(A)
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
