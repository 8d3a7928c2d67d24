"""DoorAngleEstimator: partial point cloud -> door angle (rad), a perception model beside z.

The encoder's angle head reads the door angle from z, and z is a compromise between
reconstruction, the hinge frame and the angle: on Table I's held-out target clouds its reading
is off by 0.052 rad on average (seed 0), which is the whole Table I budget. Retraining the
encoder for the angle would change z and with it every model downstream. This is a copy of the
encoder (same backbone, initialised from its weights) fine-tuned on the angle alone, used
where an accurate reading is what matters: the angle a target cloud asks for (which candidate
to execute) and a closed loop's "at target" test. It never changes z.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor

from services.models.encoder import EncoderConfig, PointNet2Encoder


@dataclass
class AngleEstimatorConfig(EncoderConfig):
    """The encoder backbone's fields (copied from the encoder it starts from); the angle head
    is the output, so it is always on, and the door-frame head is not needed."""

    aux_angle: bool = True
    aux_frame: bool = False


class DoorAngleEstimator(PointNet2Encoder):
    config_class = AngleEstimatorConfig
    kind = "angle_estimator"

    def __init__(self, cfg: AngleEstimatorConfig | None = None) -> None:
        cfg = dataclasses.replace(cfg or AngleEstimatorConfig(), aux_angle=True, aux_frame=False)
        super().__init__(cfg)

    def forward(self, points: Tensor, resample: bool = True) -> Tensor:  # type: ignore[override]
        """World-frame partial clouds [B, N, 3] -> door angles [B] (rad)."""
        assert self.angle_head is not None
        return self.angle_head(super().forward(points, resample)).squeeze(-1)

    @classmethod
    def from_encoder(cls, enc: PointNet2Encoder) -> DoorAngleEstimator:
        """An estimator that starts as `enc` and its angle head: before fine-tuning it reads
        exactly what the encoder's head reads."""
        if enc.angle_head is None:
            raise ValueError("the encoder has no angle head to start from (aux_angle=False)")
        fields = {f.name for f in dataclasses.fields(AngleEstimatorConfig)}
        cfg = AngleEstimatorConfig(
            **{k: v for k, v in dataclasses.asdict(enc.cfg).items() if k in fields}
        )
        est = cls(cfg)
        state = {k: v for k, v in enc.state_dict().items() if not k.startswith("frame_head.")}
        est.load_state_dict(state, strict=True)
        return est.to(next(enc.parameters()).device)

    @torch.no_grad()
    def read(self, points: Tensor, batch: int = 256) -> Tensor:
        """Angles [B] of clouds [B, N, 3], in batches, without gradients."""
        return torch.cat([self(points[i : i + batch]) for i in range(0, len(points), batch)])
