"""DiffPush: diffusion over push trajectories x = [(z_t, q_t)]_{t=1..T}, conditioned on object type.

Data normalisation (per-dimension mean / std of z and q) lives in buffers, saved with the
weights. Conditioning is by inpainting: given z_1 and / or z_T are written into x at every
denoising step. During training the same given entries are shown clean (with a mask channel)
for a random subset of rows, so one network serves the forward, backward, bidirectional and
unconditional (guided) samplers, exactly as Diffuser conditions on its first state.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from services.diffusion import Inpainting, ddim_sample, ddpm_sample, make_schedule
from services.diffusion.guidance import GuidanceFn
from services.models.checkpoint import PretrainedMixin
from services.models.temporal_unet import TemporalUnet

MODES = ("forward", "backward", "bidirectional", "guided", "unconditional")


@dataclass
class DiffPushConfig:
    d_z: int = 256
    d_q: int = 3
    horizon: int = 8
    dim: int = 48
    dim_mults: tuple[int, ...] = (1, 2, 4)
    n_object_types: int = 1
    n_steps: int = 250
    schedule: str = "cosine"
    clip: float = 6.0  # x0 clip in normalised units
    z_loss_weight: float = 1.0
    # q has 3 of 259 channels: without up-weighting the loss is all z and q is barely learned
    q_loss_weight: float = 30.0


class DiffPush(nn.Module, PretrainedMixin):
    config_class = DiffPushConfig
    kind = "diffpush"

    def __init__(self, cfg: DiffPushConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or DiffPushConfig()
        c = cfg.d_z + cfg.d_q
        self.net = TemporalUnet(c + 1, c, cfg.dim, cfg.dim_mults, cfg.n_object_types)
        self.register_buffer("z_mean", torch.zeros(cfg.d_z))
        self.register_buffer("z_std", torch.ones(cfg.d_z))
        self.register_buffer("q_mean", torch.zeros(cfg.d_q))
        self.register_buffer("q_std", torch.ones(cfg.d_q))
        self.schedule = make_schedule(cfg.schedule, cfg.n_steps)

    # --- normalisation ------------------------------------------------------------------
    def set_normalizer(self, z: Tensor, q: Tensor, min_std: float = 1e-3) -> None:
        """Fit per-dimension statistics on latents z [..., d_z] and configs q [..., d_q]."""
        z = z.reshape(-1, self.cfg.d_z).float()
        q = q.reshape(-1, self.cfg.d_q).float()
        self.z_mean.copy_(z.mean(0))
        self.z_std.copy_(z.std(0).clamp_min(min_std))
        self.q_mean.copy_(q.mean(0))
        self.q_std.copy_(q.std(0).clamp_min(min_std))

    def normalize(self, z: Tensor, q: Tensor) -> Tensor:
        return torch.cat([(z - self.z_mean) / self.z_std, (q - self.q_mean) / self.q_std], dim=-1)

    def normalize_z(self, z: Tensor) -> Tensor:
        return (z - self.z_mean) / self.z_std

    def unnormalize(self, x: Tensor) -> tuple[Tensor, Tensor]:
        d = self.cfg.d_z
        return x[..., :d] * self.z_std + self.z_mean, x[..., d:] * self.q_std + self.q_mean

    # --- network ----------------------------------------------------------------------
    def z_mask(self, b: int, z1: bool | Tensor, zT: bool | Tensor, device) -> Tensor:
        """Per-step 'z is given' indicator [B, T, 1]."""
        m = torch.zeros(b, self.cfg.horizon, 1, device=device)
        m[:, 0, 0] = torch.as_tensor(z1, dtype=torch.float32, device=device)
        m[:, -1, 0] = torch.as_tensor(zT, dtype=torch.float32, device=device)
        return m

    def eps(self, x: Tensor, t: Tensor, cond_mask: Tensor, obj: Tensor | None = None) -> Tensor:
        if obj is None:
            obj = torch.zeros(x.shape[0], dtype=torch.long, device=x.device)
        return self.net(torch.cat([x, cond_mask], dim=-1), t, obj)

    def loss(
        self,
        z: Tensor,
        q: Tensor,
        generator: torch.Generator | None = None,
        obj: Tensor | None = None,
    ) -> Tensor:
        """Denoising loss on a batch of trajectories (data units); random conditioning patterns."""
        x0 = self.normalize(z, q)
        b, T, c = x0.shape
        dev = x0.device
        t = torch.randint(0, self.cfg.n_steps, (b,), generator=generator).to(dev)
        noise = torch.randn(x0.shape, generator=generator).to(dev)
        xt = self.schedule.q_sample(x0, t, noise)
        # conditioning pattern per row: none / z1 / zT / both, equally likely
        pat = torch.randint(0, 4, (b,), generator=generator).to(dev)
        g1, gT = (pat % 2 == 1), (pat >= 2)
        cm = self.z_mask(b, g1, gT, dev)
        known = torch.zeros_like(x0, dtype=torch.bool)
        known[:, 0, : self.cfg.d_z] = g1[:, None]
        known[:, -1, : self.cfg.d_z] = gT[:, None]
        xt = torch.where(known, x0, xt)
        pred = self.eps(xt, t, cm, obj)
        w = torch.ones(c, device=dev)
        w[: self.cfg.d_z] = self.cfg.z_loss_weight
        w[self.cfg.d_z :] = self.cfg.q_loss_weight
        err = ((pred - noise) ** 2) * w * (~known)
        return err.sum() / ((~known).float() * w).sum().clamp_min(1)

    # --- sampling ---------------------------------------------------------------------
    @torch.no_grad()
    def sample(
        self,
        mode: str,
        z1: Tensor | None,
        zT: Tensor | None,
        generators: list[torch.Generator],
        steps: int | None = None,
        sampler: str = "ddpm",
        guidance: GuidanceFn | None = None,
        obj: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        need1 = mode in ("forward", "bidirectional", "guided")
        needT = mode in ("backward", "bidirectional")
        if need1 and z1 is None:
            raise ValueError(f"mode {mode!r} needs z1")
        if needT and zT is None:
            raise ValueError(f"mode {mode!r} needs zT")
        b = len(generators)
        dev = self.z_mean.device
        T, d = self.cfg.horizon, self.cfg.d_z
        shape = (b, T, d + self.cfg.d_q)
        mask = torch.zeros(shape, dtype=torch.bool, device=dev)
        values = torch.zeros(shape, device=dev)
        for given, idx, z in ((need1, 0, z1), (needT, -1, zT)):
            if given:
                assert z is not None
                if z.shape != (b, d):
                    raise ValueError(f"condition must be [{b}, {d}], got {list(z.shape)}")
                mask[:, idx, :d] = True
                values[:, idx, :d] = self.normalize_z(z.to(dev).float())
        cm = self.z_mask(b, need1, needT, dev)
        inpaint = Inpainting(mask, values)

        def eps_fn(x: Tensor, t: Tensor) -> Tensor:
            return self.eps(x, t, cm, obj)

        kw = dict(inpaint=inpaint, guidance=guidance, clip=self.cfg.clip, device=dev)
        if sampler == "ddpm":
            x = ddpm_sample(eps_fn, shape, self.schedule, generators, steps=steps, **kw)
        elif sampler == "ddim":
            x = ddim_sample(eps_fn, shape, self.schedule, generators, steps=steps or 25, **kw)
        else:
            raise ValueError(f"unknown sampler {sampler!r} (ddpm, ddim)")
        z, q = self.unnormalize(x)
        # exact inpainting in data units (normalise / unnormalise round-off must not leak)
        if need1:
            z[:, 0] = z1.to(z)  # type: ignore[union-attr]
        if needT:
            z[:, -1] = zT.to(z)  # type: ignore[union-attr]
        return z, q
