"""Energy-based baseline (implicit-BC style): E(z_1, z_T, q_1..q_{T-1}) trained with InfoNCE
against counter-examples, sampled by derivative-free optimisation (iterative resampling).

With only uniform and small-noise counter-examples an InfoNCE loss falls to ~0.002 after a few
hundred steps: in 21 dimensions such negatives are told apart from pushes by their shape
alone, the energy never has to read (z_1, z_T), and its minima found by search are not pushes
(Table I 0.50-0.59 rad, about what not pushing gives). Two harder kinds make it condition on
the observations: real pushes of *other* rows of the batch (right shape, wrong door), and
draws from a Gaussian fitted to all training pushes (the data's shape, no context). The same
Gaussian is where the search starts, so it searches among push-shaped trajectories.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from services.models.checkpoint import PretrainedMixin
from services.models.door_frame import Frame, frame_head_for, from_door


@dataclass
class EBMConfig:
    """Defaults: the shipped baseline (checkpoints/microwave/ebm). Door-frame q like DiffPush
    and regression, counter-examples that only the context tells apart (other rows' pushes,
    draws from a Gaussian over all pushes, near misses at 3 scales), and a search that starts
    from that Gaussian (from uniform draws it finds minima that are not pushes: 0.52 rad with
    the same weights). With these, Table I on held-out assets went from 0.504 / 0.587 rad
    (uniform and small-noise counter-examples only, see the module docstring) to
    0.200 / 0.191 rad (episode seeds 0 / 1)."""

    d_z: int = 256
    d_q: int = 3
    horizon: int = 8
    hidden: int = 256
    bound: float = 3.0  # uniform counter-examples / search box in normalised q units
    n_negatives: int = 64
    # "door": energies of q in the door frame predicted from z, like DiffPush and regression
    q_frame: str = "door"
    frame_hidden: int = 256
    frame_uncertainty: bool = True
    # shares of the counter-examples (the rest are local perturbations of the positive)
    uniform_negatives: float = 0.125
    batch_negatives: float = 0.25  # pushes of other rows of the batch
    prior_negatives: float = 0.25  # draws from the Gaussian over training pushes
    # standard deviations of the local perturbations (normalised units), cycled
    local_sigmas: tuple[float, ...] = (0.05, 0.15, 0.5)
    # the search starts from the Gaussian prior over training pushes (else uniform in bound)
    prior: bool = True
    dfo_iters: int = 8
    dfo_sigma: float = 0.3

    # what a missing field of a config.json without config_format (format 1) means: the
    # defaults these fields had before they were made the shipped model's (checkpoint.py)
    FORMAT1_DEFAULTS: ClassVar[dict[str, Any]] = dict(
        hidden=512,
        n_negatives=128,
        q_frame="world",
        frame_uncertainty=False,
        uniform_negatives=0.5,
        batch_negatives=0.0,
        prior_negatives=0.0,
        local_sigmas=(0.3,),
        prior=False,
        dfo_iters=4,
    )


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
        if cfg.prior or cfg.prior_negatives > 0:
            # N(prior_mean, L L^T) over normalised flattened q, fitted by fit_prior
            self.register_buffer("prior_mean", torch.zeros(dq))
            self.register_buffer("prior_chol", torch.eye(dq))
        self.ctx = nn.Sequential(nn.Linear(2 * cfg.d_z, h), nn.ReLU())
        self.net = nn.Sequential(
            nn.Linear(h + dq, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 1)
        )
        self.frame_head = frame_head_for(
            cfg.q_frame, "q_frame", cfg.d_z, cfg.frame_hidden, cfg.frame_uncertainty
        )

    @property
    def has_prior(self) -> bool:
        return hasattr(self, "prior_chol")

    def context(self, z1: Tensor, zT: Tensor) -> Tensor:
        return self.ctx(
            torch.cat([(z1 - self.z_mean) / self.z_std, (zT - self.z_mean) / self.z_std], -1)
        )

    def energy(self, ctx: Tensor, qn: Tensor) -> Tensor:
        """ctx [B, h], qn [B, K, (T-1)*d_q] normalised -> energies [B, K]."""
        # the first layer on cat([ctx, q]) split in two: the context part once per row
        first = self.net[0]
        h = ctx.shape[-1]
        pre = (ctx @ first.weight[:, :h].T).unsqueeze(1) + qn @ first.weight[:, h:].T + first.bias
        return self.net[1:](pre).squeeze(-1)

    def flat_norm(self, q: Tensor) -> Tensor:
        return ((q[:, : self.cfg.horizon - 1] - self.q_mean) / self.q_std).flatten(1)

    @torch.no_grad()
    def fit_prior(self, q: Tensor) -> None:
        """Fit the Gaussian prior on training pushes q [M, >=T-1, d_q] (the model's q frame)."""
        if not self.has_prior:
            raise ValueError("this EBM has no prior (prior=False, prior_negatives=0)")
        x = self.flat_norm(q)
        if len(x) < 2:
            raise ValueError(f"the prior needs >= 2 pushes, got {len(x)}")
        mean = x.mean(0)
        cov = torch.cov(x.T) + 1e-4 * torch.eye(x.shape[1], device=x.device)
        self.prior_mean.copy_(mean)
        self.prior_chol.copy_(torch.linalg.cholesky(cov))

    def prior_sample(self, shape: tuple[int, ...], generator: torch.Generator | None) -> Tensor:
        d = self.prior_mean.shape[0]
        eps = torch.randn(*shape, d, generator=generator).to(self.prior_mean)
        return (self.prior_mean + eps @ self.prior_chol.T).clamp(-self.cfg.bound, self.cfg.bound)

    def counter_examples(self, pos: Tensor, generator: torch.Generator | None) -> Tensor:
        """[B, K, D] negatives for positives pos [B, D] (normalised)."""
        b, d = pos.shape
        cfg = self.cfg
        k = cfg.n_negatives
        n_uni = int(round(k * cfg.uniform_negatives))
        n_bat = int(round(k * cfg.batch_negatives)) if b > 1 else 0
        n_pri = int(round(k * cfg.prior_negatives))
        n_loc = k - n_uni - n_bat - n_pri
        if n_loc < 0:
            raise ValueError("uniform, batch and prior negative shares must sum to <= 1")
        parts = [((torch.rand(b, n_uni, d, generator=generator) * 2 - 1) * cfg.bound).to(pos)]
        if n_bat:
            # another row's push for each slot: offsets 1..b-1, so never the row itself
            off = torch.randint(1, b, (b, n_bat), generator=generator).to(pos.device)
            rows = (torch.arange(b, device=pos.device)[:, None] + off) % b
            parts.append(pos[rows])
        if n_pri:
            parts.append(self.prior_sample((b, n_pri), generator))
        if n_loc:
            sig = torch.tensor(cfg.local_sigmas, dtype=pos.dtype)
            sig = sig[torch.arange(n_loc) % len(sig)].to(pos)[None, :, None]
            noise = torch.randn(b, n_loc, d, generator=generator).to(pos)
            parts.append(pos.unsqueeze(1) + sig * noise)
        return torch.cat(parts, 1)

    def loss(
        self, z1: Tensor, zT: Tensor, q: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """InfoNCE: the positive against counter_examples. q in the model's q frame (door
        coordinates when q_frame is "door")."""
        pos = self.flat_norm(q)
        cand = torch.cat([pos.unsqueeze(1), self.counter_examples(pos, generator)], 1)
        e = self.energy(self.context(z1, zT), cand)
        return nn.functional.cross_entropy(
            -e, torch.zeros(len(pos), dtype=torch.long, device=pos.device)
        )

    def predict_frame(self, z1: Tensor, zT: Tensor) -> Frame:
        assert self.frame_head is not None
        return self.frame_head.combine(z1, zT)

    @torch.no_grad()
    def sample(
        self,
        z1: Tensor,
        zT: Tensor,
        generators: list[torch.Generator],
        n_candidates: int = 512,
        iters: int | None = None,
        sigma: float | None = None,
    ) -> Tensor:
        """Derivative-free optimisation (Florence et al. 2021): -> q_1..q_{T-1} [B, T-1, d_q]
        in the world frame (placed in the door frame predicted from z_1, z_T if q_frame is
        "door")."""
        b = z1.shape[0]
        if len(generators) != b:
            raise ValueError(f"need one generator per row: {b} rows, {len(generators)} generators")
        iters = self.cfg.dfo_iters if iters is None else iters
        if iters < 1:
            raise ValueError(f"iters must be >= 1, got {iters}")
        s = self.cfg.dfo_sigma if sigma is None else sigma
        d = (self.cfg.horizon - 1) * self.cfg.d_q
        ctx = self.context(z1, zT)
        if self.cfg.prior:
            cand = torch.stack([self.prior_sample((n_candidates,), g) for g in generators])
        else:
            cand = torch.stack(
                [
                    (torch.rand(n_candidates, d, generator=g) * 2 - 1) * self.cfg.bound
                    for g in generators
                ]
            ).to(z1)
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
        q = best.view(b, self.cfg.horizon - 1, self.cfg.d_q) * self.q_std + self.q_mean
        if self.frame_head is not None:
            q = from_door(q, self.predict_frame(z1, zT))
        return q
