"""ModelBundle contract tests (docs/MODEL_API.md) on small untrained networks."""

from __future__ import annotations

import json

import pytest
import torch

from services.models.bundle import ModelBundle
from services.models.checkpoint import ChecksumError
from shared_schemas import ModelDims, ModelInfo

DIMS = ModelDims(d_z=16, horizon=8, d_q=3, n_points=128)


@pytest.fixture(scope="module")
def bundle() -> ModelBundle:
    torch.set_num_threads(1)
    return ModelBundle.random_init(DIMS, seed=0)


def gens(seeds):
    return [torch.Generator().manual_seed(s) for s in seeds]


def test_shapes(bundle: ModelBundle) -> None:
    pts = torch.randn(3, 100, 3)
    z = bundle.encode(pts)
    assert z.shape == (3, 16)
    assert bundle.decode(z, 40, gens([0, 1, 2])).shape == (3, 40, 3)
    p = bundle.classify(z, ["fully_closed", "half_open"])
    assert set(p) == {"fully_closed", "half_open"} and p["half_open"].shape == (3,)
    assert ((p["fully_closed"] >= 0) & (p["fully_closed"] <= 1)).all()
    c = bundle.collision(z, torch.randn(3, 4), torch.rand(3, 3) + 0.1)
    assert c.shape == (3,)
    assert bundle.classifier_names == ["fully_closed", "fully_open", "half_closed", "half_open"]


def test_encode_any_point_count(bundle: ModelBundle) -> None:
    assert bundle.encode(torch.randn(2, 1000, 3)).shape == (2, 16)
    assert bundle.encode(torch.randn(1, 20, 3)).shape == (1, 16)


@pytest.mark.parametrize("mode", ["forward", "backward", "bidirectional"])
@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_exact_inpainting(bundle: ModelBundle, mode: str, sampler: str) -> None:
    z1, zT = torch.randn(2, 16) * 3, torch.randn(2, 16) * 3
    z, q = bundle.sample_trajectories(mode, z1, zT, gens([1, 2]), steps=5, sampler=sampler)
    assert z.shape == (2, 8, 16) and q.shape == (2, 8, 3)
    if mode in ("forward", "bidirectional"):
        assert torch.equal(z[:, 0], z1)
    if mode in ("backward", "bidirectional"):
        assert torch.equal(z[:, -1], zT)
    assert torch.isfinite(z).all() and torch.isfinite(q).all()


def test_seeded_determinism_and_batching(bundle: ModelBundle) -> None:
    z1 = torch.randn(4, 16)
    zT = torch.randn(4, 16)
    a = bundle.sample_trajectories("bidirectional", z1, zT, gens([10, 11, 12, 13]), steps=20)
    b = bundle.sample_trajectories("bidirectional", z1, zT, gens([10, 11, 12, 13]), steps=20)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    # row 2 alone equals row 2 inside the batch
    alone = bundle.sample_trajectories("bidirectional", z1[2:3], zT[2:3], gens([12]), steps=20)
    torch.testing.assert_close(alone[1][0], a[1][2], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(alone[0][0], a[0][2], atol=1e-4, rtol=1e-4)
    # different seeds differ
    c = bundle.sample_trajectories("bidirectional", z1, zT, gens([20, 21, 22, 23]), steps=20)
    assert not torch.allclose(a[1], c[1])


def test_decode_seeded(bundle: ModelBundle) -> None:
    z = torch.randn(2, 16)
    a = bundle.decode(z, 30, gens([5, 6]))
    b = bundle.decode(z[1:], 30, gens([6]))
    torch.testing.assert_close(a[1], b[0])


def test_guided_and_errors(bundle: ModelBundle) -> None:
    z1 = torch.randn(2, 16)
    z, q = bundle.sample_trajectories(
        "guided", z1, None, gens([0, 1]), steps=5, guidance=[("fully_open", 2.0)]
    )
    assert torch.equal(z[:, 0], z1)
    with pytest.raises(KeyError, match="nope"):
        bundle.sample_trajectories("guided", z1, None, gens([0, 1]), guidance=[("nope", 1.0)])
    with pytest.raises(KeyError, match="nope"):
        bundle.classify(z1, ["nope"])
    with pytest.raises(ValueError):
        bundle.sample_trajectories("forward", z1, None, gens([0]))
    with pytest.raises(ValueError):
        bundle.sample_trajectories("forward", z1, None, gens([0, 1]), sampler="euler")  # type: ignore[arg-type]


def test_model_infos(bundle: ModelBundle) -> None:
    infos = bundle.model_infos()
    assert all(isinstance(i, ModelInfo) for i in infos)
    names = {i.name for i in infos}
    assert {"encoder", "decoder", "diffpush", "door_classifiers", "collision"} <= names
    assert all(len(i.checksum) == 64 and i.dims == DIMS for i in infos)
    assert bundle.version.startswith("microwave-")


def test_random_init_deterministic() -> None:
    a = ModelBundle.random_init(DIMS, seed=3)
    b = ModelBundle.random_init(DIMS, seed=3)
    c = ModelBundle.random_init(DIMS, seed=4)
    assert a.version == b.version != c.version


def test_save_load_roundtrip(bundle: ModelBundle, tmp_path) -> None:
    bundle.save_pretrained(tmp_path / "b")
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert manifest["dims"] == DIMS.model_dump() and manifest["version"] == bundle.version
    assert {"kind", "path", "sha256"} <= set(manifest["models"]["diffpush"])
    loaded = ModelBundle.from_pretrained(tmp_path / "b")
    assert loaded.version == bundle.version and loaded.dims == DIMS
    z1, zT = torch.randn(2, 16), torch.randn(2, 16)
    a = bundle.sample_trajectories("bidirectional", z1, zT, gens([0, 1]), steps=5)
    b = loaded.sample_trajectories("bidirectional", z1, zT, gens([0, 1]), steps=5)
    assert torch.equal(a[1], b[1])
    pts = torch.randn(2, 64, 3)
    assert torch.equal(bundle.encode(pts), loaded.encode(pts))
    assert not list(tmp_path.rglob("*.pt")) and not list(tmp_path.rglob("*.pkl"))


def _edit_config(path, component: str, **changes) -> None:
    f = path / component / "config.json"
    meta = json.loads(f.read_text())
    meta["config"].update(changes)
    f.write_text(json.dumps(meta))


def test_version_covers_configs_and_old_manifests_still_load(bundle, tmp_path) -> None:
    bundle.save_pretrained(tmp_path / "b")
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert manifest["format"] == 2
    # an inference option changes outputs with the weights unchanged: the version must move
    _edit_config(tmp_path / "b", "encoder", test_subsets=3)
    with pytest.raises(ChecksumError, match="version"):
        ModelBundle.from_pretrained(tmp_path / "b")
    # format 1 (weights-only versions) is verified the old way and loads, config edits and all
    from services.models.bundle import bundle_version

    manifest.update(format=1, version=bundle_version("microwave", bundle.checksums))
    (tmp_path / "b" / "manifest.json").write_text(json.dumps(manifest))
    old = ModelBundle.from_pretrained(tmp_path / "b")
    assert old.encoder.cfg.test_subsets == 3
    assert old.version not in (bundle.version, manifest["version"])
    # re-saving writes format 2 with the edited config's version
    old.save_pretrained(tmp_path / "c")
    again = ModelBundle.from_pretrained(tmp_path / "c")
    assert again.version == old.version


def test_checksum_verified(bundle: ModelBundle, tmp_path) -> None:
    bundle.save_pretrained(tmp_path / "b")
    w = tmp_path / "b" / "collision" / "model.safetensors"
    data = bytearray(w.read_bytes())
    data[-1] ^= 0xFF
    w.write_bytes(bytes(data))
    with pytest.raises(ChecksumError):
        ModelBundle.from_pretrained(tmp_path / "b")
