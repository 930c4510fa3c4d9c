"""Pydantic models of the artifact groups and the dataset contract of each stage (SPEC section 1).

Every stage group carries one JSON attribute `meta`, a `GroupMeta`: the stage name, the program
version, the parameters it ran with (validated again by the stage's own parameter model), the
SHA-256 digests of the upstream groups it used, the seed, the wall time, and `info`: diagnostics
and descriptions that are not arrays (ranks, tolerances, the domain and policy specifications).

`dataset_specs(stage, domain)` lists the datasets a group must hold: dtype kind, symbolic shape
and whether the values must be finite. Symbolic dimensions bind once per group, so `("n", "p")`
and `("n",)` must agree on `n`; an integer is a fixed size; `None` is free.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model


class Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class GroupMeta(Frozen):
    """Attributes of one stage group; `META[stage]` narrows `params` to the stage's own model."""

    stage: str
    program_version: str
    params: Any
    upstream: dict[str, str] = Field(default_factory=dict)
    seed: int | None = None
    wall_time: float = 0.0
    info: dict[str, Any] = Field(default_factory=dict)


# --- parameters of each stage -------------------------------------------------------------------


class FourRoomsDemosParams(Frozen):
    domain: Literal["four-rooms"]
    episodes: int = Field(gt=0)
    max_steps: int = Field(gt=0)
    learn_options: bool
    oc_episodes: int = Field(gt=0)
    noise: float = Field(default=0.0, ge=0, le=1)


class CarDemosParams(Frozen):
    domain: Literal["car-on-hill"]
    episodes: int = Field(gt=0)
    max_steps: int = Field(gt=0, le=10_000)
    noise: float = Field(ge=0, le=1)
    spread_p: float = Field(ge=0)
    spread_v: float = Field(ge=0)
    learn_experts: bool
    rbf_per_dim: int = Field(ge=2)
    rbf_width: float = Field(gt=0)
    ridge: float = Field(gt=0)
    l2: float = Field(ge=0)


class ImportedDemosParams(Frozen):
    """`ocrirl demos import`: where the demonstrations came from and the expert's fit (tabular
    states, or continuous ones with the RBF grid of the fitted policies)."""

    domain: Literal["tabular", "continuous"]
    source: str  # the imported file's name, as given
    format: Literal["npz", "minari"]
    gamma: float = Field(gt=0, lt=1)
    l2: float = Field(gt=0)  # the expert fit's L2 penalty (> 0: a tabular fit has no optimum without it)
    n_states: int | None = Field(default=None, gt=0)
    n_actions: int | None = Field(default=None, gt=0)
    rbf_per_dim: int | None = Field(default=None, ge=2)
    rbf_width: float | None = Field(default=None, gt=0)
    # how the episodes ended where the file does not say (`--episode-ends`; None: the lengths tell)
    episode_ends: Literal["absorbed", "truncated"] | None = None


DemosParams = Annotated[
    FourRoomsDemosParams | CarDemosParams | ImportedDemosParams, Field(discriminator="domain")
]

# Domains whose states and actions are indices (the reward is an (S, A) table).
TABULAR_DOMAINS = frozenset({"four-rooms", "tabular"})


class Phase1Params(Frozen):
    rank_tol: float = Field(gt=0, lt=1)
    fit_expert: bool
    policy_features: Literal["tabular", "rooms", "rooms-xy", "rbf", "given"]
    l2: float = Field(ge=0)
    knn: int = Field(gt=0)
    path: Literal["dense", "reduced", "auto"] = "dense"


class Phase2Params(Frozen):
    shaping: Literal["paper", "exact"]
    range_tol: float = Field(gt=0, lt=1)
    projection: Literal["auto", "truncated", "complement", "lsqr"] = "auto"  # the reduced path's P_Psi


class SelectParams(Frozen):
    baseline: Literal["none", "mean", "weighted"]
    definiteness: Literal["strict", "dominant"]
    hessian: Literal["theta", "vartheta", "both"]
    definiteness_tol: float = Field(ge=0, lt=1)
    lambda_theta: float | None = None
    lambda_vartheta: float | None = None


class ExtendParams(Frozen):
    """`source` names the method whose reward this is: OCR-IRL's own pipeline or a baseline
    (`ocrirl baseline`), whose parameters are in `baseline`."""

    source: Literal["ocr-irl", "me-irl", "lpal", "cr-irl"] = "ocr-irl"
    method: Literal["min", "zero", "knn", "state-reward"]  # the fill of unvisited pairs (`--fill`)
    completion: Literal["none", "optimal-value"] = "none"
    support_radius: float | None = Field(default=None, ge=0)  # car: off-support test, scaled units
    support_share: float | None = Field(default=None, ge=0, le=1)  # an action's least share
    env: str | None = None  # imported tabular: the environment whose table completes the reward
    k: int | None = Field(default=None, gt=0)
    sigma_s: float | None = Field(default=None, gt=0)
    sigma_a: float | None = Field(default=None, gt=0)
    baseline: dict[str, Any] = Field(default_factory=dict)


class FourRoomsEvaluateParams(Frozen):
    domain: Literal["four-rooms"]
    runs: int = Field(gt=0)
    episodes: int = Field(gt=0)
    compare: list[str] = Field(default_factory=list)  # the other reward files, by name
    transfer: bool = False
    mix: list[float] = Field(default_factory=list)  # transfer weights alpha of the recovered reward
    alpha: float = Field(gt=0, le=1)
    temperature: float = Field(gt=0)
    gamma: float = Field(gt=0, le=1)
    max_steps: int = Field(gt=0)


class CarEvaluateParams(Frozen):
    domain: Literal["car-on-hill"]
    runs: int = Field(gt=0)
    iterations: int = Field(gt=0)
    samples: int = Field(gt=0)
    grid: int = Field(gt=0)
    n_jobs: int = Field(gt=0)
    fqi: Literal["refit", "regrow", "random-trees"] = "refit"  # files before --fqi: the reference


class TabularEvaluateParams(Frozen):
    domain: Literal["tabular"]
    env: str  # the gymnasium environment id
    runs: int = Field(gt=0)
    episodes: int = Field(gt=0)
    alpha: float = Field(gt=0, le=1)
    temperature: float = Field(gt=0)
    gamma: float = Field(gt=0, le=1)
    max_steps: int = Field(gt=0)


class ContinuousEvaluateParams(Frozen):
    domain: Literal["continuous"]
    env: str  # the gymnasium environment id
    runs: int = Field(gt=0)
    iterations: int = Field(gt=0)
    samples: int = Field(ge=0)
    rollouts: int = Field(gt=0)
    max_steps: int = Field(gt=0)
    n_jobs: int = Field(gt=0)
    fqi: Literal["refit", "regrow", "random-trees"] = "refit"
    learner: Literal["default", "dqn"] = "default"  # dqn: stable-baselines3 (iterations: its checkpoints)
    steps: int | None = Field(default=None, gt=0)  # dqn: environment steps per condition


EvaluateParams = Annotated[
    FourRoomsEvaluateParams | CarEvaluateParams | TabularEvaluateParams | ContinuousEvaluateParams,
    Field(discriminator="domain"),
]


PARAMS: dict[str, Any] = {
    "demos": DemosParams,
    "phase1": Phase1Params,
    "phase2": Phase2Params,
    "select": SelectParams,
    "extend": ExtendParams,
    "evaluate": EvaluateParams,
}


def _stage_meta(name: str, params: Any) -> type[GroupMeta]:
    """The frozen metadata model of one stage group: GroupMeta with typed parameters."""
    return create_model(f"{name.capitalize()}Meta", __base__=GroupMeta, params=(params, ...))


META: dict[str, type[GroupMeta]] = {stage: _stage_meta(stage, model) for stage, model in PARAMS.items()}


# --- datasets of each stage ----------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetSpec:
    kinds: str  # numpy dtype kinds accepted: "f" float, "i" signed int, "b" bool
    shape: tuple  # int: fixed size; str: symbol bound once per group; None: free; ... last: any trailing axes
    finite: bool = True


F, INT, B = "f", "i", "b"


def _csr(prefix: str, nnz: str) -> dict[str, DatasetSpec]:
    """A scipy.sparse CSR matrix stored as its three arrays; `nnz` names its entry count."""
    return {
        f"{prefix}/data": DatasetSpec(F, (nnz,)),
        f"{prefix}/indices": DatasetSpec(INT, (nnz,)),
        f"{prefix}/indptr": DatasetSpec(INT, (None,)),
    }


DATASETS: dict[str, dict[str, DatasetSpec]] = {
    "demos": {
        "offsets": DatasetSpec(INT, ("N1",)),
        "option": DatasetSpec(INT, ("T",)),
        "state": DatasetSpec(INT + F, ("T", ...)),
        "action": DatasetSpec(INT + F, ("T",)),
        "termination": DatasetSpec(B, ("T",)),
        "reward": DatasetSpec(F, ("T",)),
        "final_state": DatasetSpec(INT + F, ("N", ...)),
        "absorbed": DatasetSpec(B, ("N",)),
    },
    "phase1": {
        "points/option": DatasetSpec(INT, ("n",)),
        "points/state": DatasetSpec(INT, ("n",)),
        "points/action": DatasetSpec(INT + F, ("n",)),
        "points/mu": DatasetSpec(F, ("n",)),
        "points/beta": DatasetSpec(F, ("n",)),
        "sample_point": DatasetSpec(INT, ("T",)),
        "arrivals/option": DatasetSpec(INT, ("r",)),
        "arrivals/state": DatasetSpec(INT, ("r",)),
        "arrivals/mu1": DatasetSpec(F, ("r",)),
        "arrivals/estimated": DatasetSpec(B, ("r",)),
        "theta": DatasetSpec(F, ("k",)),
        "vartheta": DatasetSpec(F, ("k2",)),
        "pi_omega_table": DatasetSpec(F, ("S", "K")),
        "phi": DatasetSpec(F, ("n", "p")),
        "singular_values": DatasetSpec(F, (None,)),
        "singular_values_x1": DatasetSpec(F, (None,)),
        "singular_values_x2": DatasetSpec(F, (None,)),
        **_csr("pi", "nnz_pi"),
        **_csr("pi_omega", "nnz_pi_omega"),
    },
    "phase2": {
        "psi": DatasetSpec(F, ("n", "p2")),
        "singular_values": DatasetSpec(F, (None,)),
    },
    "select": {
        "reward": DatasetSpec(F, ("n",)),
        "kept": DatasetSpec(B, ("p2",)),
        "sign": DatasetSpec(F, ("p2",)),
        "weight": DatasetSpec(F, ("p2",)),
        "trace_theta": DatasetSpec(F, ("p2",)),
        "trace_vartheta": DatasetSpec(F, ("p2",)),
        "eig_min_theta": DatasetSpec(F, ("p2",)),
        "eig_max_theta": DatasetSpec(F, ("p2",)),
        "eig_min_vartheta": DatasetSpec(F, ("p2",)),
        "eig_max_vartheta": DatasetSpec(F, ("p2",)),
        "class_theta": DatasetSpec(INT, ("p2",)),
        "class_vartheta": DatasetSpec(INT, ("p2",)),
        "baseline_theta": DatasetSpec(F, ("p2",)),
        "baseline_vartheta": DatasetSpec(F, ("p2",)),
    },
    "extend": {},
    "evaluate": {},
}

# Datasets that depend on the domain recorded in /demos.
DOMAIN_DATASETS: dict[tuple[str, str], dict[str, DatasetSpec]] = {
    ("demos", "four-rooms"): {
        "state": DatasetSpec(INT, ("T",)),
        "action": DatasetSpec(INT, ("T",)),
        "expert/theta": DatasetSpec(F, ("K", "S", "A")),
        "expert/vartheta": DatasetSpec(F, ("K", "S")),
        "expert/q_omega": DatasetSpec(F, ("S", "K")),
    },
    ("demos", "car-on-hill"): {
        "state": DatasetSpec(F, ("T", 2)),
        "action": DatasetSpec(F, ("T",)),
        "final_state": DatasetSpec(F, ("N", 2)),
        "expert/theta": DatasetSpec(F, ("K", "f")),
        "expert/vartheta": DatasetSpec(F, ("K", "f")),
        "expert/centres": DatasetSpec(F, ("m", 2)),
        "expert/pi_omega": DatasetSpec(F, ("T", "K")),
        "expert/subgoal": DatasetSpec(B, ("G", "G")),
        "expert/policy": DatasetSpec(INT, (2, "G", "G")),
    },
    ("demos", "tabular"): {
        "state": DatasetSpec(INT, ("T",)),
        "action": DatasetSpec(INT, ("T",)),
        "final_state": DatasetSpec(INT, ("N",)),
        "expert/theta": DatasetSpec(F, ("K", "S", "A")),
        "expert/vartheta": DatasetSpec(F, ("K", "S")),
        "expert/q_omega": DatasetSpec(F, ("S", "K")),
    },
    ("demos", "continuous"): {
        "state": DatasetSpec(F, ("T", "d")),
        "action": DatasetSpec(INT, ("T",)),
        "final_state": DatasetSpec(F, ("N", "d")),
        "state_bounds": DatasetSpec(F, ("d", 2)),
        "expert/theta": DatasetSpec(F, ("K", "f", "A")),
        "expert/vartheta": DatasetSpec(F, ("K", "f")),
        "expert/omega": DatasetSpec(F, ("f", "K")),
        "expert/pi_omega": DatasetSpec(F, ("T", "K")),
    },
    # the tabular feature tables are small (S, f) and stored; car on the hill's, one row per
    # sample, is recomputed from /demos/state (stages.method.select_stage.models_from_phase1)
    ("phase1", "four-rooms"): {"policy_features": DatasetSpec(F, ("S", "f"))},
    ("phase1", "tabular"): {"policy_features": DatasetSpec(F, ("S", "f"))},
    ("phase1", "continuous"): {"policy_features": DatasetSpec(F, ("n", "f"))},
    ("extend", "continuous"): {
        "support_states": DatasetSpec(F, ("n", "d")),
        "support_actions": DatasetSpec(F, ("n",)),
        "values": DatasetSpec(F, ("n",)),
    },
    ("extend", "four-rooms"): {
        "reward_option": DatasetSpec(F, ("K", "S", "A")),
        "reward": DatasetSpec(F, ("S", "A")),
        "visited": DatasetSpec(B, ("K", "S", "A")),
    },
    ("extend", "tabular"): {
        "reward_option": DatasetSpec(F, ("K", "S", "A")),
        "reward": DatasetSpec(F, ("S", "A")),
        "visited": DatasetSpec(B, ("K", "S", "A")),
    },
    ("extend", "car-on-hill"): {
        "support_states": DatasetSpec(F, ("n", 2)),
        "support_actions": DatasetSpec(F, ("n",)),
        "values": DatasetSpec(F, ("n",)),
    },
    ("evaluate", "four-rooms"): {
        "returns": DatasetSpec(F, ("m", "R", "E")),
        "steps": DatasetSpec(INT, ("m", "R", "E")),
        "mean": DatasetSpec(F, ("m", "E")),
        "std": DatasetSpec(F, ("m", "E")),
        "training_rewards": DatasetSpec(F, ("rewards", "S", "A")),
    },
    ("evaluate", "tabular"): {
        "returns": DatasetSpec(F, ("m", "R", "E")),
        "mean": DatasetSpec(F, ("m", "E")),
        "std": DatasetSpec(F, ("m", "E")),
    },
    ("evaluate", "continuous"): {
        "returns": DatasetSpec(F, ("m", "R", "I")),
        "mean": DatasetSpec(F, ("m", "I")),
        "std": DatasetSpec(F, ("m", "I")),
    },
    ("evaluate", "car-on-hill"): {
        "returns_start": DatasetSpec(F, ("m", "R", "I")),
        "returns_grid": DatasetSpec(F, ("m", "R", "I")),
        "reference_start": DatasetSpec(F, ("q",)),
        "reference_grid": DatasetSpec(F, ("q",)),
        "trajectories": DatasetSpec(F, ("c", "H", 2)),
        "trajectory_lengths": DatasetSpec(INT, ("c",)),
    },
}


# Datasets checked when present: the control rewards of `extend` (absent from baselines' groups
# and from files written before the controls existed).
OPTIONAL_DATASETS: dict[tuple[str, str], dict[str, DatasetSpec]] = {
    ("demos", "tabular"): {"state_features": DatasetSpec(F, ("S", None))},
    ("extend", "four-rooms"): {f"controls/{c}": DatasetSpec(F, ("S", "A")) for c in ("support", "negated")},
    ("extend", "tabular"): {f"controls/{c}": DatasetSpec(F, ("S", "A")) for c in ("support", "negated")}
    | {"support": DatasetSpec(B, ("S", "A")), "ends": DatasetSpec(B, ("S",))},
    ("extend", "continuous"): {f"controls/{c}": DatasetSpec(F, ("n",)) for c in ("support", "negated")}
    | {"terminal_states": DatasetSpec(F, (None, "d"))},
    ("evaluate", "tabular"): {"terminated": DatasetSpec(B, ("m", "R", "E"))},
    ("evaluate", "continuous"): {"terminated_share": DatasetSpec(F, ("m", "R", "I"))},
    ("extend", "car-on-hill"): {f"controls/{c}": DatasetSpec(F, ("n",)) for c in ("support", "negated")}
    | {"terminal_states": DatasetSpec(F, (None, 2))},
}


# The reduced path (SPEC section 8) keeps no feature basis: phase 1 stores the constraints' row
# space instead of Phi, phase 2 no Psi, select the reward and its two trace vectors.
REDUCED_DATASETS: dict[str, dict[str, DatasetSpec]] = {
    "phase1": {"row_space": DatasetSpec(F, ("n", "rank"))},
    "phase2": {},
    "select": {
        "reward": DatasetSpec(F, ("n",)),
        "trace_vector_theta": DatasetSpec(F, ("n",)),
        "trace_vector_vartheta": DatasetSpec(F, ("n",)),
    },
}
# phase 2 on the reduced path with the complement projection stores range(Psi)'s complement
PROJECTION_DATASETS = {("phase2", "complement"): {"range_complement": DatasetSpec(F, ("n", "c"))}}
DENSE_ONLY = {
    "phase1": {"phi"},
    "phase2": {"psi", "singular_values"},
    "select": set(DATASETS["select"]) - {"reward"},
}


def dataset_specs(
    stage: str, domain: str, path: str = "dense", projection: str | None = None
) -> dict[str, DatasetSpec]:
    """The datasets a stage group of a domain must hold (domain entries refine common ones); on
    the reduced path the feature bases give way to REDUCED_DATASETS (and PROJECTION_DATASETS)."""
    specs = DATASETS[stage] | DOMAIN_DATASETS.get((stage, domain), {})
    if path == "reduced" and stage in REDUCED_DATASETS:
        specs = {k: v for k, v in specs.items() if k not in DENSE_ONLY[stage]} | REDUCED_DATASETS[stage]
        specs |= PROJECTION_DATASETS.get((stage, projection), {})
    return specs


# Which groups each stage reads (its input must hold them) — the pipeline order of SPEC section 1.
NEEDS: dict[str, tuple[str, ...]] = {
    "demos": (),
    "phase1": ("demos",),
    "phase2": ("demos", "phase1"),
    "select": ("demos", "phase1", "phase2"),
    "extend": ("demos", "phase1", "phase2", "select"),
    "evaluate": ("demos", "extend"),
}
