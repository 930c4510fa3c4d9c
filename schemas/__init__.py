"""Artifact format of ocrirl: pydantic models of every group and the validated HDF5 layer."""

from schemas.artifact import (
    SCHEMA,
    SCHEMA_VERSION,
    STAGES,
    Artifact,
    ArtifactError,
    Group,
    load_reward_model,
    load_reward_models,
    read_artifact,
    write_artifact,
)

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "STAGES",
    "Artifact",
    "ArtifactError",
    "Group",
    "load_reward_model",
    "load_reward_models",
    "read_artifact",
    "write_artifact",
]
