"""DiffPush: diffusion over push trajectories x = [(z_t, q_t)]_{t=1..T}, conditioned on object type.

Data normalisation (per-dimension mean / std of z and q) lives in buffers, saved with the
weights. Conditioning is by inpainting: given z_1 and / or z_T are written into x at every
denoising step. During training the same given entries are shown clean (with a mask channel)
for a random subset of rows, so one network serves the forward, backward, bidirectional and
unconditional (guided) samplers, exactly as Diffuser conditions on its first state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from services.diffusion import Inpainting, make_schedule, make_scheduler, sample
from services.diffusion.guidance import GuidanceFn
from services.models.checkpoint import PretrainedMixin
from services.models.door_frame import Frame, frame_head_for, from_door, to_door
from services.models.temporal_unet import TemporalUnet

MODES = ("forward", "backward", "bidirectional", "guided", "unconditional")


@dataclass
class DiffPushConfig:
    """Defaults: the shipped model (checkpoints/microwave/diffpush)."""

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
    # q has 3 of the 35 channels (32 principal components of z): 3 x 10 ~ 32 x 1 balances the
    # two groups; without up-weighting the loss is all z and q is barely learned
    q_loss_weight: float = 10.0
    # also feed the given (clean, normalised) z_1 / z_T to every U-Net block through the time
    # embedding: with inpainting alone the q channels only see the given states through the
    # horizon convolutions, and q was barely conditioned on them (0.3 m waypoint error).
    global_cond: bool = True
    # Diffuse z in its first k principal components (whitened) instead of all d_z dimensions.
    # Encoder latents are low-rank (99% of the variance in ~23 of 256 normalised dims); with
    # the U-Net's 48-channel first layer the noise in the ~230 empty directions can never be
    # predicted (z eps-MSE stayed at 1.0), so sampled z carried unit noise off the data
    # manifold and the q channels, which read it, went 0.25-0.3 m wrong. 0 = off (all of z).
    z_pca_dims: int = 32
    # network output: "eps" (noise) or "v" (Salimans & Ho: v = sqrt(abar) eps - sqrt(1-abar) x0,
    # eps = sqrt(1-abar) x_t + sqrt(abar) v). With "eps" the z channels stayed at eps-MSE 1.0
    # even at t ~ T (where eps ~ x_t), so x0 = x_t / sqrt(abar) exploded to the clip value
    # and sampled z (and the q that read it) left the data; "v" starts from the best linear
    # predictor. The samplers always receive eps.
    prediction: str = "v"
    # frame of the diffused q: "world", or "door" (services/models/door_frame.py: q in the
    # closed door's frame, which a head on z predicts; sample() returns world q either way).
    # In the world frame held-out waypoints were ~14 cm off because the net had to learn the
    # object pose's rigid map from 48 objects.
    q_frame: str = "door"
    frame_hidden: int = 256
    frame_uncertainty: bool = True  # door-frame head predicts its variance (see door_frame.py)

    # what a missing field of a config.json without config_format (format 1) means: the
    # defaults these fields had before they were made the shipped model's (checkpoint.py)
    FORMAT1_DEFAULTS: ClassVar[dict[str, Any]] = dict(
        q_loss_weight=30.0,
        global_cond=False,
        z_pca_dims=0,
        prediction="eps",
        q_frame="world",
        frame_uncertainty=False,
    )


class DiffPush(nn.Module, PretrainedMixin):
    config_class = DiffPushConfig
    kind = "diffpush"

    def __init__(self, cfg: DiffPushConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or DiffPushConfig()
        k = self.x_dz
        c = k + cfg.d_q
        cond_dim = 2 * k + 2 if cfg.global_cond else 0
        self.net = TemporalUnet(
            c + 1, c, cfg.dim, cfg.dim_mults, cfg.n_object_types, cond_dim=cond_dim
        )
        self.register_buffer("z_mean", torch.zeros(cfg.d_z))
        self.register_buffer("z_std", torch.ones(cfg.d_z))
        self.register_buffer("q_mean", torch.zeros(cfg.d_q))
        self.register_buffer("q_std", torch.ones(cfg.d_q))
        if cfg.z_pca_dims:
            # orthonormal basis (columns) of the normalised-z principal subspace and the
            # standard deviation along each axis (whitening)
            self.register_buffer("z_basis", torch.eye(cfg.d_z)[:, :k].clone())
            self.register_buffer("z_pc_std", torch.ones(k))
        self.frame_head = frame_head_for(
            cfg.q_frame, "q_frame", cfg.d_z, cfg.frame_hidden, cfg.frame_uncertainty
        )
        self.schedule = make_schedule(cfg.schedule, cfg.n_steps)

    @property
    def door_frame(self) -> bool:
        return self.cfg.q_frame == "door"

    @staticmethod
    def conditioning(
        mode: str, z1: Tensor | None, zT: Tensor | None
    ) -> tuple[Tensor | None, Tensor | None]:
        """The latents `mode` conditions on, (z1 or None, zT or None); a mode's sampled q is in
        the door frame predicted from exactly these (anything else passed is ignored)."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        need1 = mode in ("forward", "bidirectional", "guided")
        needT = mode in ("backward", "bidirectional")
        if need1 and z1 is None:
            raise ValueError(f"mode {mode!r} needs z1")
        if needT and zT is None:
            raise ValueError(f"mode {mode!r} needs zT")
        return (z1 if need1 else None), (zT if needT else None)

    def predict_frame(
        self, z1: Tensor | None, zT: Tensor | None, extra: Tensor | None = None
    ) -> Frame:
        """Door frame from the given latents, combined by their predicted uncertainties.
        `extra` [B, d_z] or [B, V, d_z]: other observations of the same object (other views,
        or the door at another angle): the hinge frame does not move with the door, so each
        estimates the same frame."""
        assert self.frame_head is not None
        extras = [] if extra is None else list(extra.unbind(1)) if extra.dim() == 3 else [extra]
        given = [z.float() for z in (z1, zT, *extras) if z is not None]
        if not given:
            raise ValueError("the door frame needs z1 or zT")
        return self.frame_head.combine(*given)

    # --- normalisation ------------------------------------------------------------------
    @property
    def x_dz(self) -> int:
        """Number of z channels in the diffused x (k principal components, or d_z)."""
        return min(self.cfg.z_pca_dims, self.cfg.d_z) if self.cfg.z_pca_dims else self.cfg.d_z

    def set_normalizer(self, z: Tensor, q: Tensor, min_std: float = 1e-3) -> None:
        """Fit per-dimension statistics on latents z [..., d_z] and configs q [..., d_q]
        (and the principal subspace of the normalised latents when z_pca_dims > 0)."""
        z = z.reshape(-1, self.cfg.d_z).float()
        q = q.reshape(-1, self.cfg.d_q).float()
        self.z_mean.copy_(z.mean(0))
        self.z_std.copy_(z.std(0).clamp_min(min_std))
        self.q_mean.copy_(q.mean(0))
        self.q_std.copy_(q.std(0).clamp_min(min_std))
        if self.cfg.z_pca_dims:
            nz = ((z - self.z_mean) / self.z_std).double()
            _, s, vh = torch.linalg.svd(nz - nz.mean(0), full_matrices=False)
            k = self.x_dz
            v = vh[:k].T
            # deterministic sign: largest-magnitude entry of each axis positive
            sign = torch.sign(v.gather(0, v.abs().argmax(0, keepdim=True)))
            self.z_basis.copy_((v * sign).float())
            std = (s[:k] / max(len(nz) - 1, 1) ** 0.5).float()
            self.z_pc_std.copy_(std.clamp_min(min_std))

    def x_to_nz(self, xz: Tensor) -> Tensor:
        """z channels of x [..., x_dz] -> per-dimension normalised latents [..., d_z]."""
        if not self.cfg.z_pca_dims:
            return xz
        return (xz * self.z_pc_std) @ self.z_basis.T

    def normalize_z(self, z: Tensor) -> Tensor:
        """Latents (data units) [..., d_z] -> z channels of x [..., x_dz]."""
        nz = (z - self.z_mean) / self.z_std
        if not self.cfg.z_pca_dims:
            return nz
        return (nz @ self.z_basis) / self.z_pc_std

    def unnormalize_z(self, xz: Tensor) -> Tensor:
        return self.x_to_nz(xz) * self.z_std + self.z_mean

    def normalize(self, z: Tensor, q: Tensor) -> Tensor:
        return torch.cat([self.normalize_z(z), (q - self.q_mean) / self.q_std], dim=-1)

    def unnormalize(self, x: Tensor) -> tuple[Tensor, Tensor]:
        d = self.x_dz
        return self.unnormalize_z(x[..., :d]), x[..., d:] * self.q_std + self.q_mean

    # --- network ----------------------------------------------------------------------
    def z_mask(self, b: int, z1: bool | Tensor, zT: bool | Tensor, device) -> Tensor:
        """Per-step 'z is given' indicator [B, T, 1]."""
        m = torch.zeros(b, self.cfg.horizon, 1, device=device)
        m[:, 0, 0] = torch.as_tensor(z1, dtype=torch.float32, device=device)
        m[:, -1, 0] = torch.as_tensor(zT, dtype=torch.float32, device=device)
        return m

    def global_condition(self, x_known: Tensor, cond_mask: Tensor) -> Tensor:
        """[z_1 * m_1, z_T * m_T, m_1, m_T] from normalised given values x_known [B, T, C]."""
        d = self.x_dz
        m1, mT = cond_mask[:, 0], cond_mask[:, -1]
        return torch.cat([x_known[:, 0, :d] * m1, x_known[:, -1, :d] * mT, m1, mT], dim=-1)

    def eps(
        self,
        x: Tensor,
        t: Tensor,
        cond_mask: Tensor,
        obj: Tensor | None = None,
        cond: Tensor | None = None,
    ) -> Tensor:
        out = self.net_out(x, t, cond_mask, obj, cond)
        if self.cfg.prediction == "v":
            a = self.schedule.abar(t.cpu()).to(x).view(-1, 1, 1)
            return (1 - a).sqrt() * x + a.sqrt() * out
        return out

    def net_out(
        self,
        x: Tensor,
        t: Tensor,
        cond_mask: Tensor,
        obj: Tensor | None = None,
        cond: Tensor | None = None,
    ) -> Tensor:
        """Raw network output (eps or v, see DiffPushConfig.prediction)."""
        if self.cfg.prediction not in ("eps", "v"):
            raise ValueError(f"unknown prediction {self.cfg.prediction!r} (eps, v)")
        if obj is None:
            obj = torch.zeros(x.shape[0], dtype=torch.long, device=x.device)
        if self.cfg.global_cond and cond is None:
            # inpainted entries of x hold the given values exactly
            cond = self.global_condition(x, cond_mask)
        return self.net(torch.cat([x, cond_mask], dim=-1), t, obj, cond)

    def loss(
        self,
        z: Tensor,
        q: Tensor,
        generator: torch.Generator | None = None,
        obj: Tensor | None = None,
    ) -> Tensor:
        """Denoising loss on a batch of trajectories (data units; q in the model's q_frame, see
        `door_q`); random conditioning patterns."""
        num, den = self.loss_terms(z, q, generator, obj)
        return num / den.clamp_min(1)

    def loss_terms(
        self,
        z: Tensor,
        q: Tensor,
        generator: torch.Generator | None = None,
        obj: Tensor | None = None,
        rows: slice | None = None,
    ) -> tuple[Tensor, Tensor]:
        """`loss`'s weighted squared-error sum and weight sum over the batch rows `rows` only
        (all by default). The noise, steps and conditioning patterns are drawn for the whole
        batch first, so that the rows of a data-parallel rank (`distributed.batch_rows`) get
        exactly the draws one process gives them; only those rows go through the network."""
        x0 = self.normalize(z, q)
        b, T, c = x0.shape
        dev = x0.device
        t = torch.randint(0, self.cfg.n_steps, (b,), generator=generator).to(dev)
        noise = torch.randn(x0.shape, generator=generator).to(dev)
        # conditioning pattern per row: none / z1 / zT / both, equally likely
        pat = torch.randint(0, 4, (b,), generator=generator).to(dev)
        r = rows if rows is not None else slice(None)
        x0, t, noise, pat = x0[r], t[r], noise[r], pat[r]
        obj = obj[r] if obj is not None else None
        b = x0.shape[0]
        xt = self.schedule.q_sample(x0, t, noise)
        g1, gT = (pat % 2 == 1), (pat >= 2)
        cm = self.z_mask(b, g1, gT, dev)
        known = torch.zeros_like(x0, dtype=torch.bool)
        k = self.x_dz
        known[:, 0, :k] = g1[:, None]
        known[:, -1, :k] = gT[:, None]
        xt = torch.where(known, x0, xt)
        pred = self.net_out(xt, t, cm, obj)
        target = noise
        if self.cfg.prediction == "v":
            a = self.schedule.abar(t.cpu()).to(x0).view(-1, 1, 1)
            target = a.sqrt() * noise - (1 - a).sqrt() * x0
        w = torch.ones(c, device=dev)
        w[:k] = self.cfg.z_loss_weight
        w[k:] = self.cfg.q_loss_weight
        err = ((pred - target) ** 2) * w * (~known)
        return err.sum(), ((~known).float() * w).sum()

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
        frame_latents: Tensor | None = None,
        init: tuple[Tensor, Tensor] | None = None,
        strength: float = 1.0,
    ) -> tuple[Tensor, Tensor]:
        """`sampler`: a scheduler name ("ddpm", "ddim": services.diffusion.SCHEDULERS); `steps`
        None: its default (every training step for DDPM, 25 for DDIM).
        `frame_latents` [B, d_z] or [B, V, d_z]: other observations of the object that the
        door frame the sampled q is placed in is also estimated from (predict_frame's
        `extra`); they do not condition the diffusion.
        `init` (z [B, T, d_z], q [B, T, d_q] world frame): a trajectory the sample starts
        from, noised to `strength` of the schedule (SDEdit, services.diffusion.sample): the
        sampler's rendering of a trajectory near `init`."""
        z1, zT = self.conditioning(mode, z1, zT)
        need1, needT = z1 is not None, zT is not None
        b = len(generators)
        dev = self.z_mean.device
        T, d, k = self.cfg.horizon, self.cfg.d_z, self.x_dz
        shape = (b, T, k + self.cfg.d_q)
        mask = torch.zeros(shape, dtype=torch.bool, device=dev)
        values = torch.zeros(shape, device=dev)
        for given, idx, z in ((need1, 0, z1), (needT, -1, zT)):
            if given:
                assert z is not None
                if z.shape != (b, d):
                    raise ValueError(f"condition must be [{b}, {d}], got {list(z.shape)}")
                mask[:, idx, :k] = True
                values[:, idx, :k] = self.normalize_z(z.to(dev).float())
        cm = self.z_mask(b, need1, needT, dev)
        inpaint = Inpainting(mask, values)

        def eps_fn(x: Tensor, t: Tensor) -> Tensor:
            return self.eps(x, t, cm, obj)

        x_init = None
        if init is not None:
            zi, qi = (v.to(dev).float() for v in init)
            if zi.shape != (b, T, d) or qi.shape != (b, T, self.cfg.d_q):
                raise ValueError(
                    f"init must be z [{b}, {T}, {d}] and q [{b}, {T}, {self.cfg.d_q}], got "
                    f"{list(zi.shape)} and {list(qi.shape)}"
                )
            if self.door_frame:
                extra = None if frame_latents is None else frame_latents.to(dev).float()
                given = (z1, zT) if need1 or needT else (zi[:, 0], None)
                qi = to_door(qi, self.predict_frame(*given, extra))
            x_init = self.normalize(zi, qi)

        scheduler = make_scheduler(sampler, self.schedule)  # ValueError on unknown names
        x = sample(
            eps_fn,
            shape,
            scheduler,
            generators,
            steps=steps,
            inpaint=inpaint,
            guidance=guidance,
            clip=self.cfg.clip,
            device=dev,
            init=x_init,
            strength=strength,
        )
        z, q = self.unnormalize(x)
        if self.door_frame:
            extra = None if frame_latents is None else frame_latents.to(dev).float()
            if need1 or needT:
                frame = self.predict_frame(z1, zT, extra)
            else:  # unconditional samples carry their own z_1
                frame = self.predict_frame(z[:, 0], None, extra)
            q = from_door(q, (frame[0].to(q), frame[1].to(q)))
        # exact inpainting in data units (normalise / unnormalise round-off must not leak)
        if need1:
            z[:, 0] = z1.to(z)  # type: ignore[union-attr]
        if needT:
            z[:, -1] = zT.to(z)  # type: ignore[union-attr]
        return z, q
