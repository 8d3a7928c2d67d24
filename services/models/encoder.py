"""PointNet++-style point cloud encoder in pure PyTorch (no custom CUDA ops).

Partial cloud [B, N, 3] (world frame) -> latent z [B, d_z]. Set abstraction = farthest point
sampling + kNN grouping + shared MLP + max pooling, twice, then a global PointNet layer.
No batch norm anywhere, so a row's latent never depends on the other rows of the batch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from services.models.backend import DEFAULT_BACKEND, Backend, use_fast
from services.models.checkpoint import PretrainedMixin
from services.models.door_frame import DoorFrameHead

# the fast backend batches the subsets of up to this many rows (clouds x subsets): at batch 1
# it halves the time; from 16 rows on the larger intermediates made it slower than a loop
SUBSET_BATCH_ROWS = 8


@dataclass
class EncoderConfig:
    """Defaults: the shipped encoder (checkpoints/microwave/encoder)."""

    d_z: int = 256
    n_points: int = 512  # clouds are randomly subsampled (fixed seed per row) to this many points
    sa1_centers: int = 64
    sa1_k: int = 16
    sa1_mlp: tuple[int, ...] = (32, 64)
    sa2_centers: int = 16
    sa2_k: int = 16
    sa2_mlp: tuple[int, ...] = (64, 128)
    global_mlp: tuple[int, ...] = (256, 256)
    # auxiliary door-angle head: a training signal, and the "at target" test of closed loops
    aux_angle: bool = True
    # auxiliary door-frame head (hinge origin and directions, services/models/door_frame.py):
    # a training signal that makes z locate the hinge to ~cm, which the waypoints need
    aux_frame: bool = True
    # run the set abstractions on the cloud minus its centroid and give the centroid to the
    # head: local features become translation-invariant and the position enters z linearly,
    # instead of surviving two max-pools (the hinge was located to ~2.5 cm without it)
    center_input: bool = True
    # inference: average z over this many fixed random subsets of a larger cloud (each of
    # n_points, seeds 0..k-1), so every observed point is used rather than one subset
    # (4 of 512 of the 1024 observed points: Table I error 0.199 -> 0.148 rad against one
    # subset, same weights)
    test_subsets: int = 4
    # the vertical plane x = this the training scenes are mirror-symmetric about (None: not
    # known to be). z is not averaged over the reflection (it locates the door); what is
    # invariant under it can be read twice (services/models/mirror.py). 0: sim.scene puts the
    # object at x = 0 with symmetric jitter and views, hinges left or right equally often.
    mirror_plane_x: float | None = 0.0

    # what a missing field of a config.json without config_format (format 1) means: the
    # defaults these fields had before they were made the shipped model's (checkpoint.py)
    FORMAT1_DEFAULTS: ClassVar[dict[str, Any]] = dict(
        n_points=256, aux_frame=False, center_input=False, test_subsets=1, mirror_plane_x=None
    )


def farthest_point_sample(xyz: Tensor, m: int) -> Tensor:
    """Indices [B, m] of a farthest-point subset; starts at the point farthest from the centroid
    so the result does not depend on the order of the input points' first element."""
    b, n, _ = xyz.shape
    m = min(m, n)
    centroid = xyz.mean(dim=1, keepdim=True)
    far = ((xyz - centroid) ** 2).sum(-1).argmax(-1)
    dist = torch.full((b, n), float("inf"), device=xyz.device, dtype=xyz.dtype)
    flat = xyz.reshape(b * n, 3)
    offset = torch.arange(b, device=xyz.device) * n
    picked = []
    # the loop is m small kernels: index_select on the flattened cloud and an in-place
    # minimum launch fewer and cheaper ops than advanced indexing (same arithmetic, same picks)
    for _ in range(m):
        picked.append(far)
        c = flat.index_select(0, far + offset).unsqueeze(1)
        torch.minimum(dist, ((xyz - c) ** 2).sum(-1), out=dist)
        far = dist.argmax(-1)
    return torch.stack(picked, 1)


def gather(x: Tensor, idx: Tensor) -> Tensor:
    """x [B, N, C], idx [B, ...] -> [B, ..., C]."""
    b = x.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


def knn(query: Tensor, xyz: Tensor, k: int) -> Tensor:
    k = min(k, xyz.shape[1])
    d = torch.cdist(query, xyz)
    return d.topk(k, dim=-1, largest=False).indices


def mlp(sizes: list[int], last_act: bool = True, act: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear layers of `sizes` with `act` between them (and after the last if last_act)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(act())
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    def __init__(self, centers: int, k: int, in_ch: int, widths: tuple[int, ...]) -> None:
        super().__init__()
        self.centers, self.k = centers, k
        self.mlp = mlp([in_ch + 3, *widths])

    def forward(self, xyz: Tensor, feat: Tensor | None) -> tuple[Tensor, Tensor]:
        cidx = farthest_point_sample(xyz, self.centers)
        new_xyz = gather(xyz, cidx)
        nidx = knn(new_xyz, xyz, self.k)
        rel = gather(xyz, nidx) - new_xyz.unsqueeze(2)  # [B, m, k, 3]
        # scale-free neighbourhoods: divide by the group's radius
        rad = rel.norm(dim=-1).amax(dim=-1, keepdim=True).clamp_min(1e-6).unsqueeze(-1)
        parts = [rel / rad]
        if feat is not None:
            parts.append(gather(feat, nidx))
        h = self.mlp(torch.cat(parts, dim=-1)).amax(dim=2)
        return new_xyz, h


class PointNet2Encoder(nn.Module, PretrainedMixin):
    config_class = EncoderConfig
    kind = "encoder"

    def __init__(self, cfg: EncoderConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or EncoderConfig()
        # world-frame normalisation, fitted on training clouds and saved with the model
        self.register_buffer("center", torch.zeros(3))
        self.register_buffer("scale", torch.ones(()))
        self.sa1 = SetAbstraction(cfg.sa1_centers, cfg.sa1_k, 0, cfg.sa1_mlp)
        self.sa2 = SetAbstraction(cfg.sa2_centers, cfg.sa2_k, cfg.sa1_mlp[-1], cfg.sa2_mlp)
        self.glob = mlp([cfg.sa2_mlp[-1] + 3, *cfg.global_mlp])
        self.head = nn.Sequential(
            nn.Linear(cfg.global_mlp[-1] + (3 if cfg.center_input else 0), cfg.global_mlp[-1]),
            nn.ReLU(),
            nn.Linear(cfg.global_mlp[-1], cfg.d_z),
        )
        self.angle_head = mlp([cfg.d_z, 64, 1], last_act=False) if cfg.aux_angle else None
        self.frame_head = DoorFrameHead(cfg.d_z, 128) if cfg.aux_frame else None
        self.backend: Backend = DEFAULT_BACKEND

    def normalize(self, points: Tensor) -> Tensor:
        return (points - self.center) / self.scale

    def resample(self, points: Tensor, seed: int = 0) -> Tensor:
        """Deterministic down-sampling to cfg.n_points (no-op when already smaller).

        The same random subset as in training (uniform without replacement), drawn from a
        fixed-seed generator per row: deterministic and independent of the batch.
        """
        b, n, _ = points.shape
        if n <= self.cfg.n_points:
            return points
        g = torch.Generator().manual_seed(seed)
        idx = torch.randperm(n, generator=g)[: self.cfg.n_points]
        return points[:, idx.to(points.device)]

    def forward(self, points: Tensor, resample: bool = True) -> Tensor:
        x = self.normalize(points)
        k = self.cfg.test_subsets if resample and points.shape[1] > self.cfg.n_points else 1
        if k > 1:
            subsets = [self.resample(x, s) for s in range(k)]
            if use_fast(self.backend) and k * x.shape[0] <= SUBSET_BATCH_ROWS:
                # rows are independent (no batch norm): a few clouds' k subsets go through as
                # one batch, k times fewer farthest-point iterations (many small kernels)
                return self._encode(torch.cat(subsets)).view(k, x.shape[0], -1).mean(0)
            return torch.stack([self._encode(s) for s in subsets]).mean(0)
        if resample:
            x = self.resample(x)
        return self._encode(x)

    def _encode(self, x: Tensor) -> Tensor:
        """Normalised cloud [B, n, 3] -> z."""
        if self.cfg.center_input:
            c = x.mean(dim=1, keepdim=True)
            x = x - c
        xyz, f = self.sa1(x, None)
        xyz, f = self.sa2(xyz, f)
        g = self.glob(torch.cat([xyz, f], dim=-1)).amax(dim=1)
        if self.cfg.center_input:
            g = torch.cat([g, c.squeeze(1)], dim=-1)
        return self.head(g)
