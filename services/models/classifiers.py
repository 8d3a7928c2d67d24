"""Door-state classifiers (3-layer MLPs on z): fully_closed, fully_open, half_closed, half_open.

``clean`` heads answer predicate tests on encoder latents. ``noisy`` heads take the noisy
final state of a diffusion trajectory (in DiffPush's normalised space) and the diffusion step,
and drive classifier guidance (Dhariwal & Nichol train their guidance classifiers this way).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from services.models.checkpoint import PretrainedMixin
from services.models.temporal_unet import SinusoidalEmbedding

if TYPE_CHECKING:
    from services.diffusion.guidance import GuidanceFn
    from services.models.diffpush import DiffPush

# name -> (comparison, threshold in rad); see docs/CONVENTIONS.md
DOOR_RULES: dict[str, tuple[str, float]] = {
    "fully_closed": ("<", 0.2),
    "fully_open": (">", 1.4),
    "half_closed": ("<", 1.2),
    "half_open": (">", 1.2),
}


def door_labels(angles: Tensor, names: tuple[str, ...]) -> Tensor:
    """Ground-truth labels [..., len(names)] from door angles."""
    cols = []
    for n in names:
        op, thr = DOOR_RULES[n]
        cols.append(angles < thr if op == "<" else angles > thr)
    return torch.stack(cols, dim=-1).float()


def mlp3(din: int, h: int, dout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(din, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, dout)
    )


@dataclass
class DoorClassifierConfig:
    d_z: int = 256
    hidden: int = 256
    names: tuple[str, ...] = ("fully_closed", "fully_open", "half_closed", "half_open")
    noise_aware: bool = True
    time_dim: int = 32


class DoorClassifiers(nn.Module, PretrainedMixin):
    config_class = DoorClassifierConfig
    kind = "door_classifier"

    def __init__(self, cfg: DoorClassifierConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or DoorClassifierConfig()
        n = len(cfg.names)
        self.register_buffer("z_mean", torch.zeros(cfg.d_z))
        self.register_buffer("z_std", torch.ones(cfg.d_z))
        self.clean = mlp3(cfg.d_z, cfg.hidden, n)
        if cfg.noise_aware:
            self.time = SinusoidalEmbedding(cfg.time_dim)
            self.noisy = mlp3(cfg.d_z + cfg.time_dim, cfg.hidden, n)

    def index(self, name: str) -> int:
        try:
            return self.cfg.names.index(name)
        except ValueError:
            raise KeyError(name) from None

    def logits(self, z: Tensor) -> Tensor:
        """Clean latents (data units) [B, d_z] -> logits [B, n]."""
        return self.clean((z - self.z_mean) / self.z_std)

    def noisy_logits(self, zt_norm: Tensor, t: Tensor) -> Tensor:
        """Noisy normalised z_T [B, d_z] at diffusion step t [B] -> logits [B, n]."""
        return self.noisy(torch.cat([zt_norm, self.time(t)], dim=-1))

    def forward(self, z: Tensor) -> Tensor:
        return torch.sigmoid(self.logits(z))


def door_guidance(
    dp: DiffPush,
    door: DoorClassifiers,
    guidance: Sequence[tuple[str, float]],
    use_noisy: bool | None = None,
) -> GuidanceFn | None:
    """Classifier guidance of DiffPush's z_T towards door predicates: the gradient of
    sum_k s_k log p_k(c_k(z_T) = True) w.r.t. x_t, for `guidance` = [(name, s_k)] (None when
    empty). The noise-aware heads read the noisy z_T (`use_noisy` None: when trained), the
    clean ones the predicted clean z_T (eps treated as constant)."""
    terms = [(door.index(n), float(s)) for n, s in guidance]  # KeyError on unknown
    if not terms:
        return None
    noisy = door.cfg.noise_aware if use_noisy is None else use_noisy
    d = dp.x_dz  # z channels of DiffPush's x

    def fn(x: Tensor, t: Tensor, eps: Tensor) -> Tensor:
        x = x.detach().requires_grad_(True)
        if noisy:
            logits = door.noisy_logits(dp.x_to_nz(x[:, -1, :d]), t)
        else:
            a = dp.schedule.abar(t).to(x).view(-1, 1)
            x0 = (x[:, -1, :d] - (1 - a).sqrt() * eps[:, -1, :d]) / a.sqrt()
            logits = door.logits(dp.unnormalize_z(x0))
        obj = sum(s * nn.functional.logsigmoid(logits[:, i]) for i, s in terms)
        (g,) = torch.autograd.grad(obj.sum(), x)  # type: ignore[union-attr]
        return g

    return fn
