"""Door frame: orthonormal bases, exact world <-> door round trips, and DiffPush / regression
returning world waypoints through the predicted frame."""

from __future__ import annotations

import dataclasses
import math

import torch

from services.models.baselines.regression import RegressionConfig, RegressionModel
from services.models.diffpush import DiffPush, DiffPushConfig
from services.models.door_frame import (
    DoorFrameHead,
    frame_errors,
    frame_features,
    from_door,
    orthonormal_frame,
    to_door,
)


def _yaw_basis(yaw: float, flip: bool) -> torch.Tensor:
    c, s = math.cos(yaw), math.sin(yaw)
    e_r = torch.tensor([c, s, 0.0])
    e_v = torch.tensor([-s, c, 0.0]) * (-1 if flip else 1)
    return torch.stack([e_r, e_v, torch.linalg.cross(e_r, e_v)], -1)


def test_orthonormal_and_up() -> None:
    g = torch.Generator().manual_seed(0)
    o, b = orthonormal_frame(torch.randn(64, 9, generator=g))
    assert torch.allclose(b.transpose(1, 2) @ b, torch.eye(3).expand(64, 3, 3), atol=1e-5)
    assert (b[:, 2, 2] >= 0).all()  # third column points up, mirrored where needed
    # a labelled right- and left-opening door give the same door coordinates for mirrored pushes
    for flip in (False, True):
        basis = _yaw_basis(0.3, flip)[None]
        _, bb = orthonormal_frame(frame_features(torch.zeros(1, 3), basis))
        assert bb[0, 2, 2] > 0.99


def test_round_trip_exact() -> None:
    g = torch.Generator().manual_seed(1)
    frame = orthonormal_frame(torch.randn(8, 9, generator=g))
    q = torch.randn(8, 5, 3, generator=g)
    assert torch.allclose(from_door(to_door(q, frame), frame), q, atol=1e-5)


def test_combine_weights_the_confident_view() -> None:
    head = DoorFrameHead(4, 8)
    z = torch.zeros(1, 4)
    _fixed_head(head, [0.0, 0.8, 0.45], 0.0)
    one = head(z)
    # the same latent twice gives the same frame
    o, b = head.combine(z, z)
    assert torch.allclose(o, one[0]) and torch.allclose(b, one[1], atol=1e-6)
    # a view whose raw e_r is small (unsure of the hinge side) barely moves the estimate
    sure = head.features(z)
    unsure = sure.clone()
    unsure[:, 3:6] = -0.1 * sure[:, 3:6]
    f = orthonormal_frame(0.5 * (sure + unsure))
    assert torch.allclose(f[1][..., 0], one[1][..., 0], atol=1e-5)


def _fixed_head(head: DoorFrameHead, origin: list[float], yaw: float) -> None:
    """Make a head output one frame whatever z is (zero weights, bias = the features)."""
    with torch.no_grad():
        last = head.net[-1]
        last.weight.zero_()
        b = _yaw_basis(yaw, False)
        last.bias.copy_(torch.cat([torch.tensor(origin) / 0.05, b[:, 0], b[:, 1]]))


def test_head_learns_frame() -> None:
    g = torch.Generator().manual_seed(2)
    z = torch.randn(512, 16, generator=g)
    yaw = z[:, 0] * 0.3
    origin = torch.stack([z[:, 1] * 0.05, 0.8 + z[:, 2] * 0.05, torch.full_like(yaw, 0.45)], -1)
    basis = torch.stack([_yaw_basis(float(a), False) for a in yaw])
    head = DoorFrameHead(16, 64)
    head.set_normalizer(z, origin)
    before = frame_errors(head(z), origin, basis)
    opt = torch.optim.Adam(head.parameters(), lr=3e-3)
    for _ in range(300):
        opt.zero_grad()
        head.loss(z, origin, basis).backward()
        opt.step()
    after = frame_errors(head(z), origin, basis)
    assert after["origin_m"] < 0.2 * before["origin_m"] and after["e_r_deg"] < 5.0


def test_diffpush_door_frame_returns_world_q() -> None:
    torch.manual_seed(0)
    base = DiffPushConfig(
        d_z=8,
        dim=8,
        dim_mults=(1, 2),
        n_steps=20,
        z_pca_dims=0,
        prediction="eps",
        q_frame="world",
        frame_uncertainty=False,
    )
    world = DiffPush(base).eval()
    door = DiffPush(dataclasses.replace(base, q_frame="door")).eval()
    missing = door.load_state_dict(world.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("frame_head.") for k in missing)
    _fixed_head(door.frame_head, [0.1, 0.9, 0.45], 0.4)
    z1 = torch.randn(4, 8, generator=torch.Generator().manual_seed(3))
    for mode in ("forward", "bidirectional", "unconditional"):
        gens = lambda: [torch.Generator().manual_seed(i) for i in range(4)]  # noqa: E731
        zT = z1 if mode == "bidirectional" else None
        z1_ = None if mode == "unconditional" else z1
        _, qw = world.sample(mode, z1_, zT, gens(), steps=4, sampler="ddim")
        _, qd = door.sample(mode, z1_, zT, gens(), steps=4, sampler="ddim")
        frame = door.frame_head(z1)
        assert torch.allclose(
            qd, from_door(qw, (frame[0][:1].expand(4, 3), frame[1][:1].expand(4, 3, 3))), atol=1e-5
        ), mode


def test_regression_door_frame() -> None:
    torch.manual_seed(0)
    reg = RegressionModel(
        RegressionConfig(d_z=8, hidden=16, q_frame="door", frame_uncertainty=False)
    )
    _fixed_head(reg.frame_head, [0.0, 0.8, 0.45], -0.2)
    z = torch.randn(3, 8)
    with torch.no_grad():
        q = reg(z, z)
        local = reg.forward_norm(z, z) * reg.q_std + reg.q_mean
        assert torch.allclose(q, from_door(local, reg.frame_head(z)), atol=1e-5)


def test_collision_obstacle_in_door_frame() -> None:
    from services.models.collision import CollisionConfig, PairwiseCollision

    torch.manual_seed(0)
    col = PairwiseCollision(
        CollisionConfig(d_z=8, hidden=16, obstacle_frame="door", frame_uncertainty=False)
    )
    yaw = 0.3
    _fixed_head(col.frame_head, [0.1, 0.9, 0.45], yaw)
    z = torch.randn(2, 8)
    e_r = torch.tensor([math.cos(yaw), math.sin(yaw), 0.0])
    e_v = torch.tensor([-math.sin(yaw), math.cos(yaw), 0.0])
    # a box 0.2 m along the closed door, 0.1 m in front of it, 0.05 m up, turned with the door
    p = torch.tensor([0.1, 0.9, 0.45]) + 0.2 * e_r + 0.1 * e_v + torch.tensor([0, 0, 0.05])
    pose = torch.cat([p, torch.tensor([yaw + 0.5])]).expand(2, 4)
    with torch.no_grad():
        c = col.obstacle_coordinates(z, pose)
        assert torch.allclose(c[0], torch.tensor([0.2, 0.1, 0.05, 0.5]), atol=1e-5)
        assert col(z, pose, torch.full((2, 3), 0.1)).shape == (2,)


def test_uncertain_head_learns_variance_and_combine_trusts_the_sure_latent() -> None:
    # latents whose first coordinate says "sure" (+1) or "unsure" (-1); unsure ones carry a
    # frame label with large noise, so the head must learn a larger variance for them
    g = torch.Generator().manual_seed(4)
    n = 1024
    sure = torch.where(torch.rand(n, generator=g) < 0.5, 1.0, -1.0)
    z = torch.cat([sure[:, None], torch.randn(n, 3, generator=g)], -1)
    yaw = 0.2 + torch.where(sure > 0, 0.0, 1.0) * torch.randn(n, generator=g)
    origin = torch.stack([torch.zeros(n), torch.full((n,), 0.8), torch.full((n,), 0.45)], -1)
    origin = origin + torch.where(sure > 0, 0.0, 0.1)[:, None] * torch.randn(n, 3, generator=g)
    basis = torch.stack([_yaw_basis(float(a), False) for a in yaw])
    head = DoorFrameHead(4, 32, uncertainty=True)
    head.set_normalizer(z, origin)
    opt = torch.optim.Adam(head.parameters(), lr=3e-3)
    for _ in range(400):
        opt.zero_grad()
        head.loss(z, origin, basis).backward()
        opt.step()
    with torch.no_grad():
        s = head.log_var(z)
        assert (s[sure < 0].mean(0) > s[sure > 0].mean(0) + 1.0).all()
        zs, zu = torch.tensor([[1.0, 0, 0, 0]]), torch.tensor([[-1.0, 0, 0, 0]])
        o_sure, b_sure = head(zs)
        o, b = head.combine(zs, zu)
        # the combined frame stays close to the confident estimate
        assert (o - o_sure).norm() < 0.02 and (b[..., 0] * b_sure[..., 0]).sum() > 0.995
