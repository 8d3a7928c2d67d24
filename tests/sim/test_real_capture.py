"""Real-capture path: files -> world cloud; reconstructs a known cloud; bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from sim.perception.camera import Viewpoint
from sim.perception.pointcloud import backproject, cloud_from_depth
from sim.perception.real_capture import cloud_from_files


def _synthetic(h: int = 60, w: int = 80):  # type: ignore[no-untyped-def]
    """Camera looking along world +y at a plane y = 1.0 with a box-shaped mask."""
    vp = Viewpoint(eye=(0.0, 0.0, 0.5), target=(0.0, 1.0, 0.5), width=w, height=h, fov_deg=50.0)
    k, t = vp.intrinsics, vp.extrinsics
    depth = np.full((h, w), 1.0)  # the plane is at z_cam = 1 for every pixel
    mask = np.zeros((h, w), dtype=bool)
    mask[10:40, 20:60] = True
    v, u = np.nonzero(mask)
    x = (u - k[0, 2]) / k[0, 0]
    y = (v - k[1, 2]) / k[1, 1]
    truth = np.stack([x, np.ones_like(x), y], 1) * [1, 1, -1] + [0, 0, 0.5]  # world points
    return depth, k, t, mask, truth


def test_backprojection_reconstructs_known_points() -> None:
    depth, k, t, mask, truth = _synthetic()
    pts = backproject(depth, k, t, mask)
    np.testing.assert_allclose(np.sort(pts, axis=0), np.sort(truth, axis=0), atol=1e-9)
    pc = cloud_from_depth(depth, k, t, mask, n_points=500, rng=np.random.default_rng(0))
    assert pc.shape == (500, 3) and np.allclose(pc[:, 1], 1.0, atol=1e-6)


def _write_capture(tmp: Path, fmt: str):  # type: ignore[no-untyped-def]
    depth, k, t, mask, truth = _synthetic()
    if fmt == "png":
        Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(tmp / "depth.png")
        Image.fromarray(mask.astype(np.uint8) * 255).save(tmp / "mask.png")
        (tmp / "K.json").write_text(
            json.dumps({"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2]})
        )
        (tmp / "T.json").write_text(json.dumps({"T_world_camera": t.tolist()}))
        return tmp / "depth.png", tmp / "K.json", tmp / "T.json", tmp / "mask.png", truth
    np.save(tmp / "depth.npy", depth)
    np.save(tmp / "mask.npy", mask)
    np.savetxt(tmp / "K.txt", k)
    np.save(tmp / "T.npy", t)
    return tmp / "depth.npy", tmp / "K.txt", tmp / "T.npy", tmp / "mask.npy", truth


@pytest.mark.parametrize("fmt", ["png", "npy"])
def test_files_roundtrip(tmp_path: Path, fmt: str) -> None:
    d, k, t, m, truth = _write_capture(tmp_path, fmt)
    pc = cloud_from_files(d, k, t, m, n_points=300)
    assert pc.shape == (300, 3)
    # every reconstructed point is one of the true points (mm quantisation for PNG)
    dist = np.linalg.norm(pc[:, None] - truth[None], axis=2).min(1)
    assert dist.max() < 2e-3


def test_cli_cloud(tmp_path: Path) -> None:
    from dimsam_cli.main import app

    d, k, t, m, _ = _write_capture(tmp_path, "png")
    out = tmp_path / "cloud.npy"
    args = [
        "sim",
        "cloud",
        "--depth",
        str(d),
        "--intrinsics",
        str(k),
        "--extrinsics",
        str(t),
        "--mask",
        str(m),
        "--out",
        str(out),
        "--n-points",
        "128",
    ]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert np.load(out).shape == (128, 3)
    empty = tmp_path / "empty.png"
    Image.fromarray(np.zeros((60, 80), dtype=np.uint8)).save(empty)
    args[args.index(str(m))] = str(empty)
    r = CliRunner().invoke(app, args)
    assert r.exit_code != 0 and "mask" in r.output


def test_bad_inputs_name_the_argument() -> None:
    depth, k, t, mask, _ = _synthetic()
    with pytest.raises(ValueError, match="mask is empty"):
        cloud_from_depth(depth, k, t, np.zeros_like(mask))
    with pytest.raises(ValueError, match="mask shape"):
        cloud_from_depth(depth, k, t, mask[:10])
    with pytest.raises(ValueError, match="intrinsics"):
        cloud_from_depth(depth, k[:2], t, mask)
    with pytest.raises(ValueError, match="extrinsics"):
        cloud_from_depth(depth, k, t[:3], mask)
    with pytest.raises(ValueError, match="extrinsics"):
        cloud_from_depth(depth, k, t * 2, mask)
    bad = depth.copy()
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="depth contains NaN"):
        cloud_from_depth(bad, k, t, mask)
    with pytest.raises(ValueError, match="depth must be a 2-D"):
        cloud_from_depth(depth[None], k, t, mask)
    with pytest.raises(ValueError, match="valid depth"):
        cloud_from_depth(np.zeros_like(depth), k, t, mask)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="depth file not found"):
        cloud_from_files(tmp_path / "nope.png", tmp_path / "k", tmp_path / "t", tmp_path / "m")
