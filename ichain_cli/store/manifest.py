"""The store manifest (schemas/store.schema.json): what each stored model is, was fitted on, and scored."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

FORMAT = "ichain-store/1"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)


class OutputType(_Model):
    type: Literal["float", "int", "bool"]
    range: tuple[float, float] | None = None


class ArrayFile(_Model):
    """A plain numpy array beside the models (`.npy`, loaded with allow_pickle=False: it cannot run code)."""

    file: str = Field(description="path of the .npy file, relative to the store")
    sha256: str
    rows: int


class ModelEntry(_Model):
    """One fitted estimator and the facts needed to reuse, trust and score it."""

    role: Literal["forward", "inverse", "activation", "deactivation", "passive", "joint"]
    file: str = Field(description="path of the skops file, relative to the store")
    sha256: str
    estimator: str
    params: dict[str, Any] = Field(default_factory=dict, description="hyper-parameters chosen by cross-validation")
    method: Literal["learned", "numeric"] = Field(
        default="learned", description="inverse only: learned directly, or by inverting the forward model")
    inputs: list[str]
    outputs: list[str]
    output_types: list[OutputType]
    n_samples: int
    data_hash: str = Field(description="sha256 of the training samples and their columns")
    config_hash: str = Field(description="sha256 of the estimator choice, schemas and library versions")
    noise_covariance: list[list[float]] | None = Field(
        default=None, description="residual covariance of out-of-fold predictions (regressors)")
    execution_noise_covariance: list[list[float]] | None = Field(
        default=None, description="robot level forward only: covariance of s(t+1) - command(t) on steps whose "
                                  "command was within reach, how far the robot lands from its target")
    metrics: dict[str, Any] = Field(default_factory=dict, description="cross-validated metrics")
    step_limits: dict[str, float] | None = Field(
        default=None, description="forward only: 99th percentile of |s(t+1) - s(t)| per variable in the training "
                                  "data, what the level can do in one step")
    step_norm: float | None = Field(
        default=None, description="forward only: 99th percentile of the Euclidean norm of (s(t+1) - s(t)) / "
                                  "step_limits: the shape of what the level reaches in one step (1 for a round "
                                  "reach, sqrt(n) for a box)")
    support: ArrayFile | None = Field(
        default=None, description="where planning may trust the model: for activation/deactivation the training "
                                  "inputs at which the edge switched (on, resp. off); for forward models their "
                                  "training inputs (a sample)")

    def files(self) -> list[str]:
        return [self.file] + ([self.support.file] if self.support else [])


class EdgeEntry(_Model):
    """The models of one edge i -> j (or the robot's level, command -> robot)."""

    from_: str = Field(alias="from")
    to: str
    schema_fingerprints: dict[str, str]
    models: dict[str, ModelEntry] = Field(default_factory=dict, description="by role")
    missing: dict[str, str] = Field(default_factory=dict, description="roles not fitted, and why")
    reused: bool = False


class Manifest(_Model):
    format: Literal["ichain-store/1"] = FORMAT
    pipeline: str
    versions: dict[str, str]
    logs: list[str] = Field(default_factory=list, description="the logs learned from")
    edges: dict[str, EdgeEntry] = Field(default_factory=dict)
    passive: dict[str, ModelEntry] = Field(default_factory=dict, description="passive dynamics per object")
    joint: dict[str, ModelEntry] = Field(default_factory=dict, description="several parents active at once (Eq. 4)")
    checksum: str | None = Field(default=None, description="sha256 of the canonical manifest without this field")

    def entries(self) -> Iterator[ModelEntry]:
        for edge in self.edges.values():
            yield from edge.models.values()
        yield from self.passive.values()
        yield from self.joint.values()


def store_json_schema() -> dict[str, Any]:
    schema = Manifest.model_json_schema(by_alias=True)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "ichain.store"
    return schema
