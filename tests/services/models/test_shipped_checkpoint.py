"""Pinned outputs of the committed checkpoint (checkpoints/microwave), like diffusers' expected
output slices: for fixed inputs and seeds, each model's output must stay what it was when the
numbers below were recorded. A refactor of the networks, the samplers, the normalisation or
checkpoint loading that changes what the shipped model returns fails here, even where the
untrained-network tests still pass. The numbers are only re-recorded when the weights change.

Inputs need no simulator: the cloud is a box surface drawn with numpy from a seed.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import Tensor

from services.models.bundle import MANIFEST, ModelBundle, default_repo_checkpoint

CHECKPOINT = default_repo_checkpoint("microwave")
TOL = dict(atol=1e-4, rtol=1e-4)

pytestmark = pytest.mark.skipif(
    not (CHECKPOINT / MANIFEST).exists(), reason=f"no committed checkpoint at {CHECKPOINT}"
)


def load_bundle() -> ModelBundle:
    return ModelBundle.from_pretrained(CHECKPOINT)


@pytest.fixture(scope="module")
def bundle() -> ModelBundle:
    return load_bundle()


def box_cloud(seed: int, n: int = 1024) -> Tensor:
    """n points [n, 3] on the faces of a microwave-sized box at the scenes' object position,
    with millimetre jitter: deterministic in `seed`."""
    rng = np.random.default_rng(seed)
    half = np.array([0.25, 0.18, 0.15])
    center = np.array([0.0, 0.55, 0.15])
    face = rng.integers(0, 6, n)
    u = rng.uniform(-1.0, 1.0, (n, 3))
    u[np.arange(n), face // 2] = np.where(face % 2 == 0, -1.0, 1.0)
    pts = center + u * half + rng.normal(0.0, 0.003, (n, 3))
    return torch.from_numpy(pts.astype(np.float32))


def gens(n: int, base: int = 7) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(base + i) for i in range(n)]


def latents(b: ModelBundle, seeds: tuple[int, ...]) -> Tensor:
    return b.encode(torch.stack([box_cloud(s) for s in seeds]))


def encoder_slice(b: ModelBundle) -> Tensor:
    return latents(b, (0,))[0, :8]


def sample_slice(b: ModelBundle, mode: str, sampler: str, steps: int) -> Tensor:
    """Row 0's first three waypoints (world q, 9 values) and 4 z values of a middle step."""
    z1, zT = latents(b, (0, 2)), latents(b, (1, 3))
    z, q = b.sample_trajectories(mode, z1, zT, gens(2), steps=steps, sampler=sampler)  # type: ignore[arg-type]
    return torch.cat([q[0, :3].flatten(), z[0, 3, :4]])


def guided_probability(b: ModelBundle) -> Tensor:
    """P(fully_open) of the sampled final states under classifier guidance (DDIM-10)."""
    z1 = latents(b, (0, 2))
    z, _ = b.sample_trajectories(
        "guided", z1, None, gens(2), steps=10, sampler="ddim", guidance=[("fully_open", 2.0)]
    )
    return b.classify(z[:, -1], ["fully_open"])["fully_open"]


def push(b: ModelBundle) -> Tensor:
    """A fixed world push [1, T-1, 3]: along the box front, moving out and to the side."""
    s = torch.linspace(0.0, 1.0, b.dims.horizon - 1)
    return torch.stack([0.2 - 0.3 * s, 0.35 - 0.15 * s, 0.2 + 0.0 * s], -1)[None]


def outcome_prediction(b: ModelBundle) -> Tensor:
    assert b.outcome is not None
    mu, std = b.predict_outcome(latents(b, (0,)), push(b))
    return torch.cat([mu, std])


def collision_probability(b: ModelBundle) -> Tensor:
    z = latents(b, (0, 0))
    pose = torch.tensor([[0.1, 0.3, 0.15, 0.3], [0.6, 0.3, 0.1, 0.0]])
    size = torch.tensor([[0.1, 0.1, 0.2], [0.08, 0.08, 0.15]])
    # and the same boxes located in the door frame of another observation
    return torch.cat([b.collision(z, pose, size), b.collision(z, pose, size, latents(b, (1, 1)))])


def angle_reading(b: ModelBundle) -> Tensor:
    return b.read_angle(torch.stack([box_cloud(0), box_cloud(1)]))


# recorded from the committed checkpoint (see the module docstring)
EXPECTED: dict[str, list[float]] = {
    "encoder": [
        0.0515648,
        -0.38219,
        -0.0140591,
        -0.443114,
        0.259633,
        0.493234,
        0.158052,
        -0.157092,
    ],
    "ddim10_bidirectional": [
        0.051947,
        0.247728,
        0.538877,
        -0.0207288,
        0.289184,
        0.527182,
        -0.00100014,
        0.24318,
        0.545941,
        -0.0809492,
        -0.205575,
        0.0125905,
        -0.356326,
    ],
    "ddpm20_forward": [
        -0.233679,
        0.330798,
        0.464743,
        -0.167413,
        0.25703,
        0.477704,
        -0.160427,
        0.236184,
        0.47803,
        -0.0572011,
        -0.110702,
        -0.00204802,
        -0.230789,
    ],
    "guided_fully_open": [0.946114, 0.882684],
    "outcome": [0.587851, 0.0852516],
    "collision": [0.999493, 0.000264576, 0.999624, 0.000518582],
    "angle": [1.08445, 1.08086],
}


def check(name: str, got: Tensor) -> None:
    torch.testing.assert_close(got.detach().cpu().float(), torch.tensor(EXPECTED[name]), **TOL)


def test_encoder_latent(bundle: ModelBundle) -> None:
    check("encoder", encoder_slice(bundle))


def test_ddim10_bidirectional_sample(bundle: ModelBundle) -> None:
    check("ddim10_bidirectional", sample_slice(bundle, "bidirectional", "ddim", 10))


def test_ddpm20_forward_sample(bundle: ModelBundle) -> None:
    check("ddpm20_forward", sample_slice(bundle, "forward", "ddpm", 20))


def test_guided_classifier_probability(bundle: ModelBundle) -> None:
    check("guided_fully_open", guided_probability(bundle))


def test_outcome_prediction(bundle: ModelBundle) -> None:
    check("outcome", outcome_prediction(bundle))


def test_collision_probability(bundle: ModelBundle) -> None:
    check("collision", collision_probability(bundle))


def test_angle_reading(bundle: ModelBundle) -> None:
    check("angle", angle_reading(bundle))
