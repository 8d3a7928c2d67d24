"""PairwiseCollision(z, obstacle pose, obstacle box) -> probability that the object in state z
intersects the box. Poses are (x, y, z, yaw) in the frame of the clouds (world frame).

With ``obstacle_frame="door"`` the box is described to the MLP in the door frame a head
predicts from z (services/models/door_frame.py): whether a box is hit is mostly a matter of
where it is relative to the hinge and the door's sweep, which that frame makes explicit; in
world coordinates the MLP memorised the training boxes (train loss ~1e-4, val accuracy 0.68).

`frame_z` (optional, [B, d_z]): the latent of an observation of the same object that the
door frame is read from instead of z. The hinge does not move with the door, so a state
DiffPush predicts is best located by the observation it was predicted from: the frame head
read from a sampled latent put the hinge 2-23 cm off (docs/decisions/0027).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from services.models.checkpoint import PretrainedMixin
from services.models.door_frame import frame_head_for
from services.models.encoder import mlp


@dataclass
class CollisionConfig:
    """Defaults: the shipped model (checkpoints/microwave/collision)."""

    d_z: int = 256
    hidden: int = 256
    obstacle_frame: str = "door"  # "world" or "door" (see the module docstring)
    frame_hidden: int = 256
    frame_uncertainty: bool = True  # door-frame head predicts its variance (see door_frame.py)

    # what a missing field of a config.json without config_format (format 1) means: the
    # defaults these fields had before they were made the shipped model's (checkpoint.py)
    FORMAT1_DEFAULTS: ClassVar[dict[str, Any]] = dict(
        obstacle_frame="world", frame_uncertainty=False
    )


class PairwiseCollision(nn.Module, PretrainedMixin):
    config_class = CollisionConfig
    kind = "collision"

    def __init__(self, cfg: CollisionConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or CollisionConfig()
        for name, n in (("z", cfg.d_z), ("pos", 3), ("size", 3)):
            self.register_buffer(f"{name}_mean", torch.zeros(n))
            self.register_buffer(f"{name}_std", torch.ones(n))
        self.frame_head = frame_head_for(
            cfg.obstacle_frame, "obstacle_frame", cfg.d_z, cfg.frame_hidden, cfg.frame_uncertainty
        )
        h = cfg.hidden
        self.net = mlp([cfg.d_z + 3 + 2 + 3, h, h, h, 1], last_act=False)

    def obstacle_coordinates(
        self, z: Tensor, pose: Tensor, frame_z: Tensor | None = None
    ) -> Tensor:
        """Obstacle (x, y, z, yaw) [B, 4] in the model's frame (world, or the door frame read
        from `frame_z`, by default from z)."""
        if self.frame_head is None:
            return pose
        o, b = self.frame_head(z if frame_z is None else frame_z)
        pos = torch.einsum("bji,bj->bi", b, pose[:, :3] - o)
        yaw = pose[:, 3]
        d = torch.stack([torch.cos(yaw), torch.sin(yaw), torch.zeros_like(yaw)], -1)
        dd = torch.einsum("bji,bj->bi", b, d)  # box x axis in door coordinates
        return torch.cat([pos, torch.atan2(dd[:, 1], dd[:, 0])[:, None]], -1)

    def features(
        self, z: Tensor, pose: Tensor, size: Tensor, frame_z: Tensor | None = None
    ) -> Tensor:
        pose = self.obstacle_coordinates(z, pose, frame_z)
        yaw = pose[:, 3:4]
        # a box is symmetric under a half turn: encode yaw with period pi
        return torch.cat(
            [
                (z - self.z_mean) / self.z_std,
                (pose[:, :3] - self.pos_mean) / self.pos_std,
                torch.sin(2 * yaw),
                torch.cos(2 * yaw),
                (size - self.size_mean) / self.size_std,
            ],
            dim=-1,
        )

    def logits(
        self, z: Tensor, pose: Tensor, size: Tensor, frame_z: Tensor | None = None
    ) -> Tensor:
        return self.net(self.features(z, pose, size, frame_z)).squeeze(-1)

    def forward(
        self, z: Tensor, pose: Tensor, size: Tensor, frame_z: Tensor | None = None
    ) -> Tensor:
        return torch.sigmoid(self.logits(z, pose, size, frame_z))
