"""Model dimensions and service limits.

Dimensions always come from the served model's metadata (``ModelDims`` in ``/v1/models``);
the defaults here only describe the paper's configuration.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ModelDims(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    d_z: int = Field(256, ge=1, description="latent object-state size")
    horizon: int = Field(8, ge=2, description="trajectory length T")
    d_q: int = Field(3, ge=1, description="robot configuration size (gripper position)")
    n_points: int = Field(1024, ge=1, description="points per cloud the encoder was trained on")


class Limits(BaseModel):
    """Hard limits a service enforces; requests past them are rejected, naming the field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_points: int = Field(16384, ge=1)
    max_clouds: int = Field(256, ge=1)
    max_latents: int = Field(4096, ge=1)
    max_samples: int = Field(256, ge=1)
    max_steps: int = Field(1000, ge=1)
    max_decode_points: int = Field(8192, ge=1)
    max_body_bytes: int = Field(64 * 1024 * 1024, ge=1024)
