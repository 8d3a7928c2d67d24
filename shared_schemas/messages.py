"""Request and response models for every sampler-service operation.

Structural checks (rank, trailing sizes, finiteness, emptiness) run in pydantic validators.
Checks that need the served model (``d_z``) or the service's limits run in ``Request.check``,
which raises ``ContractError`` naming the field.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from shared_schemas.dims import Limits, ModelDims
from shared_schemas.errors import ContractError
from shared_schemas.fields import FloatArray, Tensor, TensorSpec, WholeNumber

SamplerName = Literal["ddpm", "ddim"]
DOOR_CLASSIFIERS: tuple[str, ...] = ("fully_closed", "fully_open", "half_closed", "half_open")

# other observations of the same object a DiffPush request may carry (most views per field)
MAX_VIEWS = 8

# Accepted shapes of the request tensors; named sizes are resolved from the served model and
# the service's limits (shared_schemas.contract.size_ranges).
# [B, N, 3] batches are accepted too, but JSON Schema cannot say "every cloud has N points"
POINTS = TensorSpec((("points", 3),))
DECODE_LATENTS = TensorSpec((("d_z",), ("clouds", "d_z")))
QUERY_LATENTS = TensorSpec((("d_z",), ("latents", "d_z")))
CONDITION = TensorSpec((("d_z",), (1, "d_z")))
VIEWS = TensorSpec((("d_z",), ("views", "d_z")))
# One obstacle in the schema: it is tested against every latent. [B, 4] / [B, 3] paired row by
# row with B latents are accepted too, but JSON Schema cannot say "as many rows as latents".
OBSTACLE_POSE = TensorSpec(((4,), (1, 4)))
OBSTACLE_SIZE = TensorSpec(((3,), (1, 3)), positive=True)


def _expect(arr: FloatArray, ndims: tuple[int, ...], last: int | None, what: str) -> FloatArray:
    if arr.ndim not in ndims:
        raise ValueError(f"expected {what}, got shape {list(arr.shape)}")
    if arr.size == 0:
        raise ValueError(f"must not be empty, got shape {list(arr.shape)}")
    if last is not None and arr.shape[-1] != last:
        raise ValueError(f"last dimension must be {last}, got shape {list(arr.shape)}")
    return arr


def _check_dz(arr: FloatArray, dims: ModelDims, field: str) -> None:
    if arr.shape[-1] != dims.d_z:
        raise ContractError(
            f"latent size must be d_z={dims.d_z} for this model, got {arr.shape[-1]}", field
        )


class _Base(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)


Seed = Annotated[int, Field(ge=0, lt=2**63), WholeNumber]


class Request(_Base):
    object_type: str = Field(
        "microwave", min_length=1, max_length=64, description="object type o (model selector)"
    )

    def check(self, dims: ModelDims, limits: Limits) -> None:
        """Model- and limit-dependent validation; raises ContractError naming the field."""


class SamplingOptions(Request):
    num_samples: Annotated[int, Field(ge=1), WholeNumber] = Field(
        1, description="trajectories to draw"
    )
    seed: Seed | None = Field(None, description="same seed, same samples")
    steps: Annotated[int, Field(ge=1), WholeNumber] | None = Field(
        None, description="denoising steps; default: the model's training steps (DDPM)"
    )
    sampler: SamplerName = Field("ddpm", description="ddpm (ancestral) or ddim (fast)")

    def check(self, dims: ModelDims, limits: Limits) -> None:
        if self.num_samples > limits.max_samples:
            raise ContractError(
                f"at most {limits.max_samples}, got {self.num_samples}", "num_samples"
            )
        if self.steps is not None and self.steps > limits.max_steps:
            raise ContractError(f"at most {limits.max_steps}, got {self.steps}", "steps")


# --- encoder ---------------------------------------------------------------------------------


class EncodeRequest(Request):
    """Partial point clouds (world frame) -> latent object states."""

    points: Annotated[Tensor, POINTS] = Field(
        description="[N, 3] or [B, N, 3] partial point cloud(s)"
    )
    mirror: bool = Field(
        False,
        description="also encode each cloud reflected through the scene's mirror plane "
        "(mirrored_latents): a second reading of the same observation that DiffPush requests "
        "take as z1_mirrored / zT_mirrored (needs a checkpoint that declares mirror_plane_x)",
    )

    @field_validator("points")
    @classmethod
    def _points(cls, v: FloatArray) -> FloatArray:
        v = _expect(v, (2, 3), 3, "[N, 3] or [B, N, 3]")
        return v[None] if v.ndim == 2 else v

    def check(self, dims: ModelDims, limits: Limits) -> None:
        if self.points.shape[1] > limits.max_points:
            raise ContractError(
                f"at most {limits.max_points} points per cloud, got {self.points.shape[1]}",
                "points",
            )
        if self.points.shape[0] > limits.max_clouds:
            raise ContractError(
                f"at most {limits.max_clouds} clouds, got {self.points.shape[0]}", "points"
            )


class EncodeResponse(_Base):
    latents: Tensor = Field(description="[B, d_z]")
    model_version: str
    door_angles: list[float] | None = Field(
        None,
        description="door angle (rad) read from each cloud: by the checkpoint's door-angle "
        "estimator, else by the encoder's angle head on z (None when it has neither)",
    )
    door_frames: Tensor | None = Field(
        None,
        description="[B, 4, 3] the door's hinge frame read from each latent (the checkpoint's "
        "door-frame head; None without one): rows origin (on the hinge axis), e_r (from the "
        "hinge to the closed door's free edge), e_v (the opening direction), up (the hinge "
        "axis), in the clouds' frame",
    )
    mirrored_latents: Tensor | None = Field(
        None, description="mirror requested: [B, d_z] latents of the reflected clouds"
    )
    mirror_plane_x: float | None = Field(
        None, description="mirror requested: the plane x = c the clouds were reflected through"
    )


class DecodeRequest(Request):
    """Latents -> reconstructed complete point clouds (for visualisation)."""

    latents: Annotated[Tensor, DECODE_LATENTS] = Field(description="[d_z] or [B, d_z]")
    num_points: Annotated[int, Field(ge=1), WholeNumber] = 2048
    seed: Seed | None = None

    @field_validator("latents")
    @classmethod
    def _latents(cls, v: FloatArray) -> FloatArray:
        v = _expect(v, (1, 2), None, "[d_z] or [B, d_z]")
        return v[None] if v.ndim == 1 else v

    def check(self, dims: ModelDims, limits: Limits) -> None:
        _check_dz(self.latents, dims, "latents")
        if self.latents.shape[0] > limits.max_clouds:
            raise ContractError(f"at most {limits.max_clouds} latents", "latents")
        if self.num_points > limits.max_decode_points:
            raise ContractError(f"at most {limits.max_decode_points}", "num_points")


class DecodeResponse(_Base):
    points: Tensor = Field(description="[B, K, 3]")
    model_version: str


# --- DiffPush --------------------------------------------------------------------------------


class _LatentCondition(SamplingOptions):
    @field_validator("z1", "zT", "z1_mirrored", "zT_mirrored", check_fields=False)
    @classmethod
    def _latent(cls, v: FloatArray | None) -> FloatArray | None:
        if v is None:
            return v
        v = _expect(v, (1, 2), None, "[d_z]")
        if v.ndim == 2:
            if v.shape[0] != 1:
                raise ValueError(f"one condition per request, got shape {list(v.shape)}")
            v = v[0]
        return v

    def check(self, dims: ModelDims, limits: Limits) -> None:
        super().check(dims, limits)
        for name in ("z1", "zT", "z1_mirrored", "zT_mirrored"):
            value = getattr(self, name, None)
            if value is not None:
                _check_dz(value, dims, name)


class DiffPushForwardRequest(_LatentCondition):
    """p(q_1, z_2, ..., q_T | o, z_1)."""

    z1: Annotated[Tensor, CONDITION] = Field(description="[d_z] initial latent state")
    z1_mirrored: Annotated[Tensor, CONDITION] | None = Field(
        None,
        description="[d_z] the initial cloud's mirrored reading (EncodeRequest.mirror): half "
        "the samples are drawn from it and reflected back, and every sample's outcome is "
        "predicted from both readings",
    )


class DiffPushBackwardRequest(_LatentCondition):
    """p(z_1, q_1, ..., q_T | o, z_T): the pre-image of z_T."""

    zT: Annotated[Tensor, CONDITION] = Field(description="[d_z] final latent state")
    zT_mirrored: Annotated[Tensor, CONDITION] | None = Field(
        None,
        description="[d_z] the final cloud's mirrored reading (EncodeRequest.mirror): half "
        "the samples are drawn from it and reflected back",
    )


_VIEW_FIELDS = ("frame_latents", "initial_views")


class _OtherViews(_LatentCondition):
    """Other observations than the conditioning ones: they locate the door frame the sampled
    q is placed in and the outcome model reads q in, and (initial_views) join the outcome
    prediction. Each comes with its mirrored reading when the request carries mirrored ones."""

    frame_latents: Annotated[Tensor, VIEWS] | None = Field(
        None,
        description="[V, d_z] latents of other observations of the object (second views of "
        "the initial or the target state): the door frame the samples are placed in and their "
        "outcomes predicted in is estimated from them too; they do not condition the diffusion",
    )
    frame_latents_mirrored: Annotated[Tensor, VIEWS] | None = Field(
        None, description="[V, d_z] the mirrored readings of frame_latents (with z1_mirrored)"
    )
    initial_views: Annotated[Tensor, VIEWS] | None = Field(
        None,
        description="[V, d_z] latents of other views of the initial state: the outcome model "
        "predicts each sample's outcome from each of them too, and pools the predictions",
    )
    initial_views_mirrored: Annotated[Tensor, VIEWS] | None = Field(
        None, description="[V, d_z] the mirrored readings of initial_views (with z1_mirrored)"
    )

    @field_validator(*_VIEW_FIELDS, "frame_latents_mirrored", "initial_views_mirrored")
    @classmethod
    def _views(cls, v: FloatArray | None) -> FloatArray | None:
        if v is None:
            return v
        v = _expect(v, (1, 2), None, "[d_z] or [V, d_z]")
        return v[None] if v.ndim == 1 else v

    def check(self, dims: ModelDims, limits: Limits) -> None:
        super().check(dims, limits)
        mirrored = getattr(self, "z1_mirrored", None) is not None
        for name in _VIEW_FIELDS:
            own, alt = getattr(self, name), getattr(self, f"{name}_mirrored")
            for f, v in ((name, own), (f"{name}_mirrored", alt)):
                if v is not None:
                    _check_dz(v, dims, f)
                    if v.shape[0] > MAX_VIEWS:
                        raise ContractError(f"at most {MAX_VIEWS} views, got {v.shape[0]}", f)
            if own is not None and mirrored and alt is None:
                raise ContractError(
                    f"required with z1_mirrored and {name}: mirrored samples need the "
                    "mirrored readings of the other views too",
                    f"{name}_mirrored",
                )
            if alt is not None and (own is None or not mirrored):
                raise ContractError(f"only with {name} and z1_mirrored", f"{name}_mirrored")
            if own is not None and alt is not None and own.shape != alt.shape:
                raise ContractError(
                    f"must have the shape of {name} {list(own.shape)}, got {list(alt.shape)}",
                    f"{name}_mirrored",
                )


class DiffPushBidirectionalRequest(_OtherViews):
    """p(q_1, z_2, ..., q_{T-1} | o, z_1, z_T)."""

    z1: Annotated[Tensor, CONDITION] = Field(description="[d_z] initial latent state")
    zT: Annotated[Tensor, CONDITION] = Field(description="[d_z] final latent state")
    z1_mirrored: Annotated[Tensor, CONDITION] | None = Field(
        None,
        description="[d_z] the initial cloud's mirrored reading (EncodeRequest.mirror): half "
        "the samples are drawn from it and reflected back, and every sample's outcome is "
        "predicted from both readings",
    )
    zT_mirrored: Annotated[Tensor, CONDITION] | None = Field(
        None, description="[d_z] the final cloud's mirrored reading (see z1_mirrored)"
    )

    outcome_target: float | None = Field(
        None,
        ge=-10.0,
        le=10.0,
        description="door angle (rad) the waypoints are guided towards by the push-outcome "
        "model (with outcome_scale > 0; e.g. the angle read from the target cloud)",
    )
    outcome_scale: float = Field(
        0.0, ge=0.0, le=1e4, description="scale of the outcome guidance towards outcome_target"
    )

    def check(self, dims: ModelDims, limits: Limits) -> None:
        # a mirrored branch conditions on both states: half of one would mix two objects
        if (self.z1_mirrored is None) != (self.zT_mirrored is None):
            missing = "zT_mirrored" if self.zT_mirrored is None else "z1_mirrored"
            raise ContractError("required with the other mirrored reading", missing)
        super().check(dims, limits)
        if self.outcome_scale > 0 and self.outcome_target is None:
            raise ContractError("required with outcome_scale > 0", "outcome_target")


class GuidanceTerm(_Base):
    classifier: str = Field(min_length=1, max_length=64, examples=["fully_closed"])
    scale: float = Field(1.0, ge=0.0, le=1e4, description="classifier-guidance scale")


class GuidedDiffPushRequest(_OtherViews):
    """p(... | o, z_1, c(z_T) = True) by classifier guidance on the final state."""

    z1: Annotated[Tensor, CONDITION] = Field(description="[d_z] initial latent state")
    z1_mirrored: Annotated[Tensor, CONDITION] | None = Field(
        None,
        description="[d_z] the initial cloud's mirrored reading (EncodeRequest.mirror): half "
        "the samples are drawn from it and reflected back, and every sample's outcome is "
        "predicted from both readings",
    )
    guidance: list[GuidanceTerm] = Field(min_length=1, max_length=8)
    outcome_scale: float = Field(
        0.0,
        ge=0.0,
        le=1e4,
        description="also guide the waypoints by the push-outcome model's log-probability that "
        "each guiding predicate holds after the push (0 = off; needs a checkpoint with an "
        "outcome model). Raises single-sample success most; when ranking many samples by "
        "outcome_probabilities it adds little",
    )


class TrajectorySamples(_Base):
    z: Tensor = Field(description="[S, T, d_z] latent states (inpainted ones equal the inputs)")
    q: Tensor = Field(description="[S, T, d_q] gripper waypoints")
    model_version: str
    sampler: SamplerName
    steps: int
    seed: int | None
    final_probabilities: dict[str, list[float]] | None = Field(
        None, description="guided only: each guiding classifier's p(c(z_T)=True) per sample"
    )
    predicted_final_angle: list[float] | None = Field(
        None,
        description="push-outcome model: the door angle (rad) each sample's q_1..q_{T-1} is "
        "predicted to leave, from z_1 (bidirectional: q read in the door frame of z_1 and z_T; "
        "None when the checkpoint has no outcome model)",
    )
    predicted_final_std: list[float] | None = Field(
        None, description="standard deviation (rad) of predicted_final_angle"
    )
    outcome_probabilities: dict[str, list[float]] | None = Field(
        None,
        description="guided only, with an outcome model: each guiding predicate's probability "
        "of holding after executing the sample (rank candidates by the outcome model, not by "
        "the sampled z_T, which a sample can claim without its q achieving it; for ranking "
        "use outcome_log_probabilities)",
    )
    outcome_log_probabilities: dict[str, list[float]] | None = Field(
        None,
        description="the natural log of outcome_probabilities, computed in the log domain: "
        "rank by this. A confident sample's probability rounds to 1.0, so ties among them "
        "would fall to sample order; its log still orders them by their predicted margin",
    )
    branches: list[Literal["observed", "mirrored"]] | None = Field(
        None,
        description="with mirrored readings: the reading each sample was drawn from (the "
        "observed ones first). q is always in the world frame; z of a mirrored sample is the "
        "mirror-image object's (decode it and reflect through mirror_plane_x)",
    )
    mirror_plane_x: float | None = Field(None, description="with mirrored readings: the plane")


# --- classifiers -----------------------------------------------------------------------------


class ClassifyRequest(Request):
    """Door-state predicates on latent states."""

    latents: Annotated[Tensor, QUERY_LATENTS] = Field(description="[d_z] or [B, d_z]")
    classifiers: list[str] | None = Field(
        None, max_length=16, description="names to evaluate; default all"
    )

    @field_validator("latents")
    @classmethod
    def _latents(cls, v: FloatArray) -> FloatArray:
        v = _expect(v, (1, 2), None, "[d_z] or [B, d_z]")
        return v[None] if v.ndim == 1 else v

    def check(self, dims: ModelDims, limits: Limits) -> None:
        _check_dz(self.latents, dims, "latents")
        if self.latents.shape[0] > limits.max_latents:
            raise ContractError(f"at most {limits.max_latents} latents", "latents")


class ClassifyResponse(_Base):
    probabilities: dict[str, list[float]]
    labels: dict[str, list[bool]]
    model_version: str


class CollisionRequest(Request):
    """PairwiseCollision(z, obstacle pose, obstacle box) -> probability of collision.

    Obstacle poses are (x, y, z, yaw) of the box centre in the frame of the point clouds
    that produced ``latents`` (the world frame for clouds from ``sim``).
    """

    latents: Annotated[Tensor, QUERY_LATENTS] = Field(description="[d_z] or [B, d_z]")
    obstacle_pose: Annotated[Tensor, OBSTACLE_POSE] = Field(
        description="[4] x, y, z, yaw: one obstacle for every latent; or [B, 4], one per latent"
    )
    obstacle_size: Annotated[Tensor, OBSTACLE_SIZE] = Field(
        description="[3] full box extents (> 0), or [B, 3] (with [B, 4] poses)"
    )
    # one observation in the schema (for every latent); [B, d_z] paired row by row with B
    # latents is accepted too, as the obstacle rows are
    frame_latents: Annotated[Tensor, CONDITION] | None = Field(
        None,
        description="[d_z] (or [B, d_z], one per latent): an observation of the same object "
        "the door frame is read from (the hinge does not move: a predicted state's observed "
        "state); default: each latent's own",
    )

    @field_validator("latents")
    @classmethod
    def _latents(cls, v: FloatArray) -> FloatArray:
        v = _expect(v, (1, 2), None, "[d_z] or [B, d_z]")
        return v[None] if v.ndim == 1 else v

    @field_validator("frame_latents")
    @classmethod
    def _frame_latents(cls, v: FloatArray | None) -> FloatArray | None:
        if v is None:
            return None
        v = _expect(v, (1, 2), None, "[d_z] or [B, d_z]")
        return v[None] if v.ndim == 1 else v

    @field_validator("obstacle_pose")
    @classmethod
    def _pose(cls, v: FloatArray) -> FloatArray:
        v = _expect(v, (1, 2), 4, "[4] or [B, 4]")
        return v[None] if v.ndim == 1 else v

    @field_validator("obstacle_size")
    @classmethod
    def _size(cls, v: FloatArray) -> FloatArray:
        v = _expect(v, (1, 2), 3, "[3] or [B, 3]")
        if (v <= 0).any():
            raise ValueError("box extents must be positive")
        return v[None] if v.ndim == 1 else v

    @model_validator(mode="after")
    def _batch(self) -> CollisionRequest:
        # one obstacle row stands for every latent (the form the OpenAPI schema describes)
        rows = self.latents.shape[0]
        if rows > 1 and self.obstacle_pose.shape[0] == 1 and self.obstacle_size.shape[0] == 1:
            self.obstacle_pose = np.repeat(self.obstacle_pose, rows, axis=0)
            self.obstacle_size = np.repeat(self.obstacle_size, rows, axis=0)
        sizes = [a.shape[0] for a in (self.latents, self.obstacle_pose, self.obstacle_size)]
        if len(set(sizes)) != 1:
            raise ValueError(
                f"latents, obstacle_pose and obstacle_size need the same batch size, got {sizes}"
            )
        f = self.frame_latents
        if f is not None and f.shape[0] != rows:
            if f.shape[0] != 1:
                raise ValueError(
                    f"frame_latents needs one row or one per latent ({rows}), got {f.shape[0]}"
                )
            self.frame_latents = np.repeat(f, rows, axis=0)  # one observation for every row
        if f is not None and self.frame_latents.shape[1] != self.latents.shape[1]:  # type: ignore[union-attr]
            raise ValueError("frame_latents and latents need the same d_z")
        return self

    def check(self, dims: ModelDims, limits: Limits) -> None:
        _check_dz(self.latents, dims, "latents")
        if self.frame_latents is not None:
            _check_dz(self.frame_latents, dims, "frame_latents")
        if self.latents.shape[0] > limits.max_latents:
            raise ContractError(f"at most {limits.max_latents} queries", "latents")


class CollisionResponse(_Base):
    probability: list[float]
    model_version: str


# --- discovery -------------------------------------------------------------------------------


class ModelInfo(_Base):
    name: str
    kind: str = Field(examples=["encoder", "diffpush", "door_classifier", "collision"])
    version: str
    checksum: str = Field(description="sha256 of the safetensors weights")
    dims: ModelDims
    object_types: list[str]
    extra: dict[str, Any] = Field(default_factory=dict)


class ModelsResponse(_Base):
    models: list[ModelInfo]
    dims: ModelDims
    classifiers: list[str]
    samplers: list[SamplerName]
    default_steps: int
    mirror_plane_x: float | None = Field(
        None,
        description="the plane x = c the training scenes are mirror-symmetric about; set when "
        "EncodeRequest.mirror and the *_mirrored conditions are served",
    )


class HealthResponse(_Base):
    status: Literal["ok", "starting", "degraded"]
    ready: bool
    version: str
    device: str
    uptime_s: float


# --- pub/sub ---------------------------------------------------------------------------------


class PointCloudObservation(_Base):
    """Published on ``dimsam/obs/<object_id>/pointcloud``."""

    object_id: str = Field(min_length=1, max_length=128)
    points: Tensor = Field(description="[N, 3] partial cloud, world frame")
    object_type: str = "microwave"
    stamp: float = 0.0

    @field_validator("points")
    @classmethod
    def _points(cls, v: FloatArray) -> FloatArray:
        return _expect(v, (2,), 3, "[N, 3]")


class LatentMessage(_Base):
    """Published on ``dimsam/latent/<object_id>``."""

    object_id: str
    latent: Tensor = Field(description="[d_z]")
    model_version: str
    stamp: float = 0.0


def as_array(x: Any) -> FloatArray:
    """Helper for clients: any array-like to the float32 layout the contract uses."""
    return np.ascontiguousarray(x, dtype=np.float32)
