"""Energy-based baseline (implicit-BC style): E(z_1, z_T, q_1..q_{T-1}) trained with InfoNCE
against counter-examples, sampled by derivative-free optimisation (iterative resampling)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from services.models.checkpoint import PretrainedMixin


@dataclass
class EBMConfig:
    d_z: int = 256
    d_q: int = 3
    horizon: int = 8
    hidden: int = 512
    bound: float = 3.0  # counter-examples / search box in normalised q units
    n_negatives: int = 128


class EnergyModel(nn.Module, PretrainedMixin):
    config_class = EBMConfig
    kind = "ebm"

    def __init__(self, cfg: EBMConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or EBMConfig()
        self.register_buffer("z_mean", torch.zeros(cfg.d_z))
        self.register_buffer("z_std", torch.ones(cfg.d_z))
        self.register_buffer("q_mean", torch.zeros(cfg.d_q))
        self.register_buffer("q_std", torch.ones(cfg.d_q))
        h = cfg.hidden
        dq = (cfg.horizon - 1) * cfg.d_q
        self.ctx = nn.Sequential(nn.Linear(2 * cfg.d_z, h), nn.ReLU())
        self.net = nn.Sequential(
            nn.Linear(h + dq, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 1)
        )

    def context(self, z1: Tensor, zT: Tensor) -> Tensor:
        return self.ctx(
            torch.cat([(z1 - self.z_mean) / self.z_std, (zT - self.z_mean) / self.z_std], -1)
        )

    def energy(self, ctx: Tensor, qn: Tensor) -> Tensor:
        """ctx [B, h], qn [B, K, (T-1)*d_q] normalised -> energies [B, K]."""
        c = ctx.unsqueeze(1).expand(-1, qn.shape[1], -1)
        return self.net(torch.cat([c, qn], -1)).squeeze(-1)

    def flat_norm(self, q: Tensor) -> Tensor:
        return ((q[:, : self.cfg.horizon - 1] - self.q_mean) / self.q_std).flatten(1)

    def loss(
        self, z1: Tensor, zT: Tensor, q: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        pos = self.flat_norm(q)
        b, d = pos.shape
        k = self.cfg.n_negatives
        # half uniform counter-examples, half local perturbations of the positive (hard negatives)
        uni = (torch.rand(b, k // 2, d, generator=generator) * 2 - 1) * self.cfg.bound
        loc = pos.unsqueeze(1) + 0.3 * torch.randn(b, k - k // 2, d, generator=generator)
        cand = torch.cat([pos.unsqueeze(1), uni.to(pos), loc.to(pos)], 1)
        e = self.energy(self.context(z1, zT), cand)
        return nn.functional.cross_entropy(-e, torch.zeros(b, dtype=torch.long, device=pos.device))

    @torch.no_grad()
    def sample(
        self,
        z1: Tensor,
        zT: Tensor,
        generators: list[torch.Generator],
        n_candidates: int = 512,
        iters: int = 4,
        sigma: float = 0.3,
    ) -> Tensor:
        """Derivative-free optimisation (Florence et al. 2021): -> q_1..q_{T-1} [B, T-1, d_q]."""
        b = z1.shape[0]
        d = (self.cfg.horizon - 1) * self.cfg.d_q
        ctx = self.context(z1, zT)
        cand = torch.stack(
            [
                (torch.rand(n_candidates, d, generator=g) * 2 - 1) * self.cfg.bound
                for g in generators
            ]
        ).to(z1)
        s = sigma
        for it in range(iters):
            e = self.energy(ctx, cand)
            if it == iters - 1:
                break
            p = torch.softmax(-e, dim=-1).cpu()
            rows = []
            for i, g in enumerate(generators):
                idx = torch.multinomial(p[i], n_candidates, replacement=True, generator=g)
                rows.append(
                    cand[i, idx.to(cand.device)]
                    + s * torch.randn(n_candidates, d, generator=g).to(cand)
                )
            cand = torch.stack(rows).clamp(-self.cfg.bound, self.cfg.bound)
            s *= 0.5
        best = cand[torch.arange(b), e.argmin(-1)]
        return best.view(b, self.cfg.horizon - 1, self.cfg.d_q) * self.q_std + self.q_mean
