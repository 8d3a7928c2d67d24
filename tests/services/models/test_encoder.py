"""Encoder options: centred input makes the set-abstraction features translation-invariant and
hands the position to the head as the centroid."""

from __future__ import annotations

import torch

from services.models.encoder import EncoderConfig, PointNet2Encoder


def _small(center: bool) -> PointNet2Encoder:
    torch.manual_seed(0)
    cfg = EncoderConfig(
        d_z=8, n_points=64, sa1_centers=16, sa1_k=8, sa1_mlp=(8, 16), sa2_centers=4, sa2_k=4,
        sa2_mlp=(16, 16), global_mlp=(16, 16), center_input=center,
    )  # fmt: skip
    return PointNet2Encoder(cfg).eval()


def test_centered_input_position_only_through_centroid() -> None:
    enc = _small(True)
    x = torch.rand(2, 64, 3, generator=torch.Generator().manual_seed(1))
    shift = torch.tensor([0.3, -0.2, 0.1])
    with torch.no_grad():
        assert not torch.allclose(enc(x), enc(x + shift))  # position still reaches z
        enc.head[0].weight[:, -3:] = 0.0  # cut the centroid input
        assert torch.allclose(enc(x), enc(x + shift), atol=1e-5)


def test_uncentered_layout_unchanged() -> None:
    # checkpoints written before the option keep their parameter shapes
    assert _small(False).head[0].in_features == 16 and _small(True).head[0].in_features == 19


def test_test_subsets_average() -> None:
    enc = _small(True)
    x = torch.rand(3, 200, 3, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        one = enc(x)
        enc.cfg.test_subsets = 3
        avg = enc(x)
        manual = torch.stack([enc(enc.resample(x, s), resample=False) for s in range(3)]).mean(0)
        # clouds no larger than n_points are encoded once, whatever test_subsets says
        small = x[:, :64]
        assert torch.allclose(enc(small), enc(small, resample=False))
    assert torch.allclose(avg, manual, atol=1e-6) and not torch.allclose(avg, one)


def test_decoder_folds_equal_the_concatenated_form() -> None:
    # the decoder computes each fold's z part once per row; it must equal the plain
    # Linear(cat([z, x])) it replaces (same weights, same checkpoints)
    from services.models.decoder import DecoderConfig, FoldingDecoder

    torch.manual_seed(0)
    dec = FoldingDecoder(DecoderConfig(d_z=16, hidden=32))
    z, s = torch.randn(3, 16), torch.rand(3, 50, 2)
    zz = z[:, None].expand(-1, 50, -1)
    p = dec.fold1(torch.cat([zz, s], -1))
    ref = p + dec.fold2(torch.cat([zz, p], -1))
    torch.testing.assert_close(dec(z, s), ref, atol=1e-6, rtol=1e-5)
