"""The learned expert options shipped in `data/` (SPEC section 7) and their validation.

`data/four_rooms_options.npz` holds `theta` (K, S, A), `vartheta` (K, S), `q_omega` (S, K),
`episode_lengths` and a JSON string `provenance` with the command and seed that made it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from schemas.artifact import ArtifactError, atomic_path
from stages.domains.car_on_hill.experts import OptionExperts
from stages.domains.four_rooms.option_critic import LearnedOptions

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
FOUR_ROOMS_OPTIONS = DATA_DIR / "four_rooms_options.npz"


def load_options(
    path: Path = FOUR_ROOMS_OPTIONS, *, n_states: int, n_actions: int
) -> tuple[LearnedOptions, dict]:
    """Read and check shipped options; returns them and their provenance."""
    if not path.exists():
        raise ArtifactError(
            f"shipped options '{path}' are missing: reinstall from a full checkout, or pass --learn-options"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {key: z[key] for key in z.files}
    except (OSError, ValueError) as exc:
        raise ArtifactError(f"shipped options '{path}' cannot be read: {exc}") from exc
    theta, vartheta, q_omega = arrays["theta"], arrays["vartheta"], arrays["q_omega"]
    K = theta.shape[0]
    if (
        theta.shape != (K, n_states, n_actions)
        or vartheta.shape != (K, n_states)
        or q_omega.shape != (n_states, K)
    ):
        raise ArtifactError(f"shipped options '{path}' do not fit this domain's {n_states} states")
    if not all(np.all(np.isfinite(a)) for a in (theta, vartheta, q_omega)):
        raise ArtifactError(f"shipped options '{path}' hold NaN or Inf")
    options = LearnedOptions(theta, vartheta, q_omega, arrays["episode_lengths"])
    return options, json.loads(str(arrays["provenance"]))


def save_options(options: LearnedOptions, path: Path, provenance: dict) -> None:
    """Write options atomically (temporary file in the target folder, then rename)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(
            f,
            theta=options.theta,
            vartheta=options.vartheta,
            q_omega=options.q_omega,
            episode_lengths=options.episode_lengths,
            provenance=np.array(json.dumps(provenance)),
        )


CAR_EXPERTS = DATA_DIR / "car_on_hill_experts.npz"


def load_car_experts(path: Path = CAR_EXPERTS) -> tuple[OptionExperts, dict]:
    """Read and check the shipped car-on-the-hill option experts (tabulated FQI greedy policies)."""
    if not path.exists():
        raise ArtifactError(
            f"shipped experts '{path}' are missing: reinstall from a full checkout, or pass --learn-experts"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            subgoal, policy, provenance = z["subgoal"], z["policy"], str(z["provenance"])
    except (OSError, ValueError, KeyError) as exc:
        raise ArtifactError(f"shipped experts '{path}' cannot be read: {exc}") from exc
    G = subgoal.shape[0]
    if subgoal.shape != (G, G) or policy.shape != (2, G, G) or subgoal.dtype != bool:
        raise ArtifactError(
            f"shipped experts '{path}' have unexpected shapes {subgoal.shape}, {policy.shape}"
        )
    return OptionExperts(subgoal=subgoal, policy=policy.astype(np.int8)), json.loads(provenance)


def save_car_experts(experts: OptionExperts, path: Path, provenance: dict) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(
            f,
            subgoal=experts.subgoal,
            policy=experts.policy.astype(np.int8),
            provenance=np.array(json.dumps(provenance)),
        )
