"""Diffuser-style temporal U-Net (Janner et al. 2022) over x [B, T, C].

1-D convolutions along the horizon, residual blocks with a time (+ object type) embedding,
GroupNorm (per-sample, so batching never changes a row's output) and Mish activations.

Two backends compute the same function (docs/decisions/0017-dense-horizon-sampler.md):
``reference`` runs the modules as defined (training always does); ``fast`` (inference, the
default) runs each convolution as one matmul by a dense map over the whole short horizon
(8 steps here; the map grows with T^2), built from the weights on first use. At T = 2 a
5-tap convolution's padded taps are 60 % of oneDNN's work, and a [B, C*T] x [C*T, C'*T]
matmul runs near the matmul ceiling where the small convolutions ran at a third of it.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from services.models.backend import DEFAULT_BACKEND, Backend, WeightCache, use_fast


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: Tensor) -> Tensor:
        half = self.dim // 2
        freq = torch.exp(-math.log(10000) * torch.arange(half, device=t.device) / max(half - 1, 1))
        a = t.float()[:, None] * freq[None]
        return torch.cat([a.sin(), a.cos()], dim=-1)


def _groups(ch: int) -> int:
    for g in (8, 4, 2):
        if ch % g == 0:
            return g
    return 1


_LOG2E = torch.tensor(math.log2(math.e))
_EXP2_MAX = torch.tensor(20.0 * math.log2(math.e))
_TWO = torch.tensor(2.0)
# below this many values aten::mish's one kernel beats fast_mish's eight (dispatch-bound)
_MISH_SMALL = 2048


def fast_mish(x: Tensor) -> Tensor:
    """Mish, x tanh(softplus(x)) = x n / (n + 2) with n = e^x (e^x + 2): one exp2 instead of
    aten::mish's exp, log1p and tanh (about 2x faster on a CPU at batch 32; within 2e-6).
    Above 20, n / (n + 2) is 1 in float32, and the clamp keeps n finite. Constants are 0-d
    tensors: a Python scalar operand costs a conversion per call."""
    if x.numel() < _MISH_SMALL:
        return F.mish(x)
    e = torch.clamp_max(x * _LOG2E, _EXP2_MAX).exp2_()
    n = (e + _TWO).mul_(e)
    return (x * n).div_(n.add_(_TWO))


class Conv1dBlock(nn.Module):
    def __init__(self, cin: int, cout: int, k: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(cin, cout, k, padding=k // 2), nn.GroupNorm(_groups(cout), cout), nn.Mish()
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.block(x)


class ResidualTemporalBlock(nn.Module):
    def __init__(self, cin: int, cout: int, embed_dim: int, k: int = 5) -> None:
        super().__init__()
        self.b1 = Conv1dBlock(cin, cout, k)
        self.b2 = Conv1dBlock(cout, cout, k)
        self.emb = nn.Sequential(nn.Mish(), nn.Linear(embed_dim, cout))
        self.res = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: Tensor, e: Tensor) -> Tensor:
        h = self.b1(x) + self.emb(e).unsqueeze(-1)
        return self.b2(h) + self.res(x)


class TemporalUnet(nn.Module):
    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        dim: int = 64,
        dim_mults: tuple[int, ...] = (1, 2, 4),
        n_object_types: int = 1,
        kernel: int = 5,
        cond_dim: int = 0,
    ) -> None:
        super().__init__()
        dims = [in_dim, *[dim * m for m in dim_mults]]
        pairs = list(zip(dims[:-1], dims[1:], strict=True))
        ed = dim
        self.time_mlp = nn.Sequential(
            SinusoidalEmbedding(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, ed)
        )
        self.obj_emb = nn.Embedding(n_object_types, ed)
        # optional global conditioning vector (e.g. the given states), added to the time embedding
        self.cond_mlp = (
            nn.Sequential(nn.Linear(cond_dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, ed))
            if cond_dim > 0
            else None
        )
        self.downs = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.downs.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(a, b, ed, kernel),
                        ResidualTemporalBlock(b, b, ed, kernel),
                        nn.Conv1d(b, b, 3, 2, 1) if not last else nn.Identity(),
                    ]
                )
            )
        mid = dims[-1]
        self.mid1 = ResidualTemporalBlock(mid, mid, ed, kernel)
        self.mid2 = ResidualTemporalBlock(mid, mid, ed, kernel)
        self.ups = nn.ModuleList()
        for a, b in reversed(pairs[1:]):
            self.ups.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(b * 2, a, ed, kernel),
                        ResidualTemporalBlock(a, a, ed, kernel),
                        nn.ConvTranspose1d(a, a, 4, 2, 1),
                    ]
                )
            )
        self.final = nn.Sequential(Conv1dBlock(dim, dim, kernel), nn.Conv1d(dim, out_dim, 1))
        self.n_down = len(pairs) - 1
        self.backend: Backend = DEFAULT_BACKEND
        self._plan_cache = WeightCache()

    def embedding(self, t: Tensor, obj: Tensor, cond: Tensor | None = None) -> Tensor:
        """The per-row embedding [B, ed] every residual block reads (time, type, condition)."""
        e = self.time_mlp(t) + self.obj_emb(obj)
        if self.cond_mlp is not None:
            if cond is None:
                raise ValueError("this network needs a global conditioning vector")
            e = e + self.cond_mlp(cond)
        return e

    def forward(self, x: Tensor, t: Tensor, obj: Tensor, cond: Tensor | None = None) -> Tensor:
        """x [B, T, in_dim], t [B], obj [B], cond [B, cond_dim] -> [B, T, out_dim]."""
        e = self.embedding(t, obj, cond)
        if use_fast(self.backend):
            return self._plan(x).run(x, e)
        return self.reference_forward(x, e)

    def reference_forward(self, x: Tensor, e: Tensor) -> Tensor:
        h = x.transpose(1, 2)
        skips = []
        for r1, r2, down in self.downs:
            h = r2(r1(h, e), e)
            skips.append(h)
            h = down(h)
        h = self.mid2(self.mid1(h, e), e)
        for r1, r2, up in self.ups:
            h = torch.cat([h, skips.pop()], dim=1)
            h = r2(r1(h, e), e)
            h = up(h)
        return self.final(h).transpose(1, 2)

    def _plan(self, x: Tensor) -> _DensePlan:
        # one horizon in use at a time: the latest plan is kept
        return self._plan_cache.get(
            self,
            (x.shape[1], x.shape[2], x.device, x.dtype),
            lambda: _DensePlan(self, x.shape[1], x.shape[2], x.device, x.dtype),
        )


def _conv_map(
    conv: nn.Module, cin: int, T: int, device: torch.device, dtype: torch.dtype
) -> tuple[Tensor, Tensor, int]:
    """A 1-D (transposed) convolution over a horizon T as a dense map on [B, cin*T] (channel
    major, the [B, C, T] layout flattened): (matrix [cin*T, cout*T'], bias [cout*T'], T').
    Columns are the convolution of each one-hot input, so the entries are the weights
    themselves, exactly."""
    eye = torch.eye(cin * T, device=device, dtype=dtype).view(cin * T, cin, T)
    w = conv.weight.to(dtype)
    if isinstance(conv, nn.ConvTranspose1d):
        out = F.conv_transpose1d(
            eye, w, None, conv.stride, conv.padding, conv.output_padding, conv.groups
        )
    elif isinstance(conv, nn.Conv1d):
        out = F.conv1d(eye, w, None, conv.stride, conv.padding, conv.dilation, conv.groups)
    else:
        raise TypeError(f"no dense map for {type(conv).__name__}")
    t_out = out.shape[-1]
    bias = conv.bias if conv.bias is not None else torch.zeros(out.shape[1])
    bias = bias.to(device, dtype)[:, None].expand(-1, t_out).reshape(-1)
    return out.reshape(cin * T, -1), bias, t_out


def _time_major_rows(m: Tensor, cin: int, T: int) -> Tensor:
    """Rows of a map reordered to take [B, T*cin] (time major) inputs."""
    return m.view(cin, T, -1).transpose(0, 1).reshape(cin * T, -1).contiguous()


class _DenseBlock:
    """ResidualTemporalBlock on flattened [B, C*T]: b1 and the 1x1 residual share one matmul."""

    def __init__(
        self, blk: ResidualTemporalBlock, cin: int, T: int, device: torch.device, dtype: torch.dtype
    ) -> None:
        conv1, gn1 = blk.b1.block[0], blk.b1.block[1]
        conv2, gn2 = blk.b2.block[0], blk.b2.block[1]
        m1, b1, _ = _conv_map(conv1, cin, T, device, dtype)
        self.cout = conv1.out_channels
        self.res = isinstance(blk.res, nn.Conv1d)
        if self.res:
            mr, br, _ = _conv_map(blk.res, cin, T, device, dtype)
            m1, b1 = torch.cat([m1, mr], 1), torch.cat([b1, br])
        self.m1, self.b1 = m1.contiguous(), b1.contiguous()
        m2, b2, _ = _conv_map(conv2, self.cout, T, device, dtype)
        self.m2, self.b2 = m2.contiguous(), b2.contiguous()
        self.gn1 = _flat_norm(gn1, T, dtype)
        self.gn2 = _flat_norm(gn2, T, dtype)
        self.T = T

    def __call__(self, h: Tensor, emb: Tensor) -> Tensor:
        b, n = h.shape[0], self.cout * self.T
        y = torch.addmm(self.b1, h, self.m1)
        a = _norm_mish(y[:, :n], self.gn1).view(b, self.cout, self.T).add_(emb.unsqueeze(-1))
        out = _norm_mish(torch.addmm(self.b2, a.view(b, n), self.m2), self.gn2)
        return out.add_(y[:, n:] if self.res else h)


def _flat_norm(gn: nn.GroupNorm, T: int, dtype: torch.dtype) -> tuple[int, Tensor, Tensor, float]:
    """A GroupNorm's groups and its affine repeated over the horizon, for _norm_mish."""
    w = gn.weight.to(dtype)[:, None].expand(-1, T).reshape(-1).contiguous()
    b = gn.bias.to(dtype)[:, None].expand(-1, T).reshape(-1).contiguous()
    return gn.num_groups, w, b, gn.eps


def _norm_mish(y: Tensor, gn: tuple[int, Tensor, Tensor, float]) -> Tensor:
    """GroupNorm + Mish of flattened [B, C*T]. Each group is a contiguous run of C*T/G
    values: normalised as one channel of a [B, G, C*T/G] view (native group_norm is slow on
    a horizon of 2-8) and scaled by the repeated affine in one addcmul."""
    g, w, bias, eps = gn
    z = F.group_norm(y.reshape(y.shape[0], g, -1), g, None, None, eps)
    return fast_mish(torch.addcmul(bias, z.view(y.shape[0], -1), w))


class _DensePlan:
    """TemporalUnet.forward after the embedding, on flattened activations: one matmul per
    convolution (plus GroupNorm and Mish), the same function as the modules to float
    round-off. Built for one horizon, device and dtype."""

    def __init__(
        self, net: TemporalUnet, T: int, cin: int, device: torch.device, dtype: torch.dtype
    ) -> None:
        self.downs: list[tuple[_DenseBlock, _DenseBlock, tuple[Tensor, Tensor] | None]] = []
        embs: list[nn.Linear] = []
        c, t = cin, T
        for r1, r2, down in net.downs:
            blk1 = _DenseBlock(r1, c, t, device, dtype)
            c = blk1.cout
            blk2 = _DenseBlock(r2, c, t, device, dtype)
            dmap = None
            if isinstance(down, nn.Conv1d):
                m, bias, t_next = _conv_map(down, c, t, device, dtype)
                dmap = (m.contiguous(), bias)
            else:
                t_next = t
            self.downs.append((blk1, blk2, dmap))
            embs += [r1.emb[1], r2.emb[1]]
            t = t_next
        # the network's input arrives [B, T, C]: the first matmul reads it as it is
        first = self.downs[0][0]
        first.m1 = _time_major_rows(first.m1, cin, T)
        self.mid = [_DenseBlock(net.mid1, c, t, device, dtype)]
        self.mid.append(_DenseBlock(net.mid2, c, t, device, dtype))
        embs += [net.mid1.emb[1], net.mid2.emb[1]]
        self.ups: list[tuple[_DenseBlock, _DenseBlock, tuple[Tensor, Tensor]]] = []
        skip_c = [blk2.cout for _, blk2, _ in self.downs]
        for r1, r2, up in net.ups:
            blk1 = _DenseBlock(r1, c + skip_c.pop(), t, device, dtype)
            c = blk1.cout
            blk2 = _DenseBlock(r2, c, t, device, dtype)
            m, bias, t = _conv_map(up, c, t, device, dtype)
            self.ups.append((blk1, blk2, (m.contiguous(), bias)))
            embs += [r1.emb[1], r2.emb[1]]
        fconv, fgn = net.final[0].block[0], net.final[0].block[1]
        m, bias, _ = _conv_map(fconv, c, t, device, dtype)
        self.final = (m.contiguous(), bias, _flat_norm(fgn, t, dtype), c, t)
        # the 1x1 output convolution per time step (a dense map would be T times the work)
        out_conv = net.final[1]
        self.out = (out_conv.weight.to(dtype)[:, :, 0].T.contiguous(), out_conv.bias.to(dtype))
        # every block's emb is Linear(Mish(e)) of the same e: one Mish and one matmul
        self.emb_w = torch.cat([lin.weight.to(dtype) for lin in embs]).T.contiguous()
        self.emb_b = torch.cat([lin.bias.to(dtype) for lin in embs])
        self.emb_sizes = [lin.out_features for lin in embs]

    def run(self, x: Tensor, e: Tensor) -> Tensor:
        b = x.shape[0]
        embs = iter(torch.addmm(self.emb_b, fast_mish(e), self.emb_w).split(self.emb_sizes, 1))
        h = x.reshape(b, -1)
        skips = []
        for blk1, blk2, dmap in self.downs:
            h = blk2(blk1(h, next(embs)), next(embs))
            skips.append(h)
            if dmap is not None:
                h = torch.addmm(dmap[1], h, dmap[0])
        for blk in self.mid:
            h = blk(h, next(embs))
        for blk1, blk2, (m, bias) in self.ups:
            h = torch.cat([h, skips.pop()], dim=1)
            h = blk2(blk1(h, next(embs)), next(embs))
            h = torch.addmm(bias, h, m)
        m, bias, gn, c, t = self.final
        h = _norm_mish(torch.addmm(bias, h, m), gn).view(b, c, t).transpose(1, 2)
        mo, bo = self.out
        return torch.addmm(bo, h.reshape(b * t, c), mo).view(b, t, -1)
