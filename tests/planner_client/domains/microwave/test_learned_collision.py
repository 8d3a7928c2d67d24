"""The learned collision check as the planner asks it: mirror reflection, the broad phase,
and one request per question."""

from __future__ import annotations

import numpy as np
import pytest

from planner_client.domains.microwave.learned_collision import (
    BROAD_PHASE,
    PUSH_BROAD_PHASE,
    near,
    probabilities,
    push_states_hit_box,
    reflect,
    upright,
)
from planner_client.domains.microwave.metered import MeteredClient
from planner_client.domains.microwave.world import KnownBox, LatentState


def test_reflection_is_exact_and_an_involution() -> None:
    poses = np.array([[0.3, 0.8, 0.5, 0.4], [-0.1, 0.7, 0.6, -1.2]])
    r = reflect(poses, 0.05)
    assert np.allclose(r[:, 0], 0.1 - poses[:, 0]) and np.allclose(r[:, 3], -poses[:, 3])
    assert np.allclose(reflect(r, 0.05), poses)
    assert reflect(poses, None) is poses


def test_upright_reads_the_yaw_of_a_quaternion() -> None:
    yaw = 0.7
    pose = np.array([1, 2, 3, 0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
    assert np.allclose(upright(pose), [1, 2, 3, yaw])


def test_near_is_the_grown_box() -> None:
    pts = np.array([[0.0, 0.0, 0.0]])
    size = np.array([0.1, 0.2, 0.1])
    assert near(pts, np.array([0.04, 0.0, 0.0, 0.0]), size, 0.0)
    assert not near(pts, np.array([0.06, 0.0, 0.0, 0.0]), size, 0.0)
    assert near(pts, np.array([0.06, 0.0, 0.0, 0.0]), size, 0.02)
    # turned a quarter, the long side lies along x
    assert near(pts, np.array([0.09, 0.0, 0.0, np.pi / 2]), size, 0.0)


class _Fake:
    """Counts collision requests; every box collides."""

    object_type = "microwave"
    max_in_flight = 1

    def __init__(self) -> None:
        self.rows: list[int] = []
        self.frames: list[np.ndarray | None] = []
        self.latents: list[np.ndarray] = []
        self.poses: list[np.ndarray] = []

    def collision(self, z, pose, size, frame_latents=None):  # noqa: ANN001, ANN202
        self.rows.append(len(z))
        self.frames.append(frame_latents)
        self.latents.append(np.asarray(z))
        self.poses.append(np.asarray(pose))

        class R:
            probability = [1.0] * len(z)

        return R()


def test_a_predicted_state_is_located_by_the_state_it_was_predicted_from() -> None:
    """States carrying a `frame` (the observed state a push was drawn from) send it as the
    door frame's latent; a state without one stands for its own."""
    fake = _Fake()
    pose, size = np.array([[0.0, 0.85, 0.6, 0.0]]), np.array([[0.05] * 3])
    z0, zt = np.full(8, 7.0), np.full(8, 1.0)
    probabilities(fake, [LatentState(zt)], pose, size)  # type: ignore[arg-type]
    assert fake.frames == [None]
    states = [LatentState(zt, frame=z0), LatentState(zt)]
    probabilities(fake, states, np.repeat(pose, 2, 0), np.repeat(size, 2, 0))  # type: ignore[arg-type]
    np.testing.assert_array_equal(fake.frames[1], np.stack([z0, zt]))


def test_a_state_with_an_encoding_of_its_points_is_asked_about_by_it() -> None:
    """A predicted state whose points are the turned observation carries their encoding:
    the query sends it (not the sampled z), in the world's frame (a mirrored draw's boxes
    are not reflected) with its own door frame; a state beside it without one is asked
    about as before."""
    fake = _Fake()
    pose, size = np.array([[0.1, 0.85, 0.6, 0.3]]), np.array([[0.05] * 3])
    z0, zt, enc = np.full(8, 7.0), np.full(8, 1.0), np.full(8, 3.0)
    turned = LatentState(zt, plane=0.4, frame=z0, encoded=enc)
    drawn = LatentState(zt, plane=0.4, frame=z0)
    probabilities(fake, [turned, drawn], np.repeat(pose, 2, 0), np.repeat(size, 2, 0))  # type: ignore[arg-type]
    np.testing.assert_array_equal(fake.latents[0], np.stack([enc, zt]))
    np.testing.assert_array_equal(fake.frames[0], np.stack([enc, z0]))
    np.testing.assert_allclose(fake.poses[0][0], pose[0])
    np.testing.assert_allclose(fake.poses[0][1], reflect(pose, 0.4)[0])


def test_far_boxes_are_clear_without_a_query_and_near_ones_share_one() -> None:
    fake = _Fake()
    pts = np.random.default_rng(0).uniform([-0.2, 0.7, 0.45], [0.2, 1.0, 0.75], (500, 3))
    state = LatentState(np.zeros(8), surface=pts)
    far = [0.9, 0.5, 0.5, 0.0]
    close = [0.0, 0.85, 0.6, 0.0]
    poses = np.array([far, close, close])
    p = probabilities(fake, [state] * 3, poses, np.full((3, 3), 0.05))  # type: ignore[arg-type]
    assert p.tolist() == [0.0, 1.0, 1.0] and fake.rows == [2]
    assert BROAD_PHASE > 0


def test_a_push_is_asked_about_at_every_state_once_one_state_comes_near() -> None:
    """The door sweeps between a push's states: a box near the points of one state is asked
    about at all of them, in one query; a box far from every state is clear unasked."""
    fake = _Fake()
    rng = np.random.default_rng(1)
    blob = rng.uniform(-0.05, 0.05, (200, 3))
    box = KnownBox("b", np.full(3, 0.05), np.array([0.0, 0.85, 0.6, 0, 0, 0, 1.0]))
    # only the last state's points come near the box (2 cm from its face)
    centres = [(0.5, 0.85, 0.6), (0.4, 0.85, 0.6), (0.025 + 0.02 + 0.05, 0.85, 0.6)]
    states = [LatentState(np.zeros(8), surface=blob + c) for c in centres]
    assert PUSH_BROAD_PHASE >= 0.02
    hit = push_states_hit_box(fake, states, box, box.pose)  # type: ignore[arg-type]
    assert hit.tolist() == [True, True, True] and fake.rows == [3]
    far = [LatentState(np.zeros(8), surface=blob + c) for c in centres[:2]]
    assert not push_states_hit_box(fake, far, box, box.pose).any()  # type: ignore[arg-type]
    assert fake.rows == [3]
    # the per-state phase clears the two far states without asking
    p = probabilities(fake, states, np.repeat(upright(box.pose)[None], 3, 0), np.full((3, 3), 0.05))  # type: ignore[arg-type]
    assert p.tolist() == [0.0, 0.0, 1.0]


def test_the_metered_client_counts_requests_and_time() -> None:
    pytest.importorskip("torch")
    from services.engine.engine import SamplerEngine
    from services.inprocess import InProcessSamplerClient
    from services.models.bundle import ModelBundle
    from shared_schemas import ModelDims

    engine = SamplerEngine({"microwave": ModelBundle.random_init(ModelDims(d_z=16, n_points=64))})
    m = MeteredClient(InProcessSamplerClient(engine))
    m.encode(np.zeros((2, 64, 3), dtype=np.float32))
    m.classify(np.zeros((3, 16)), ["fully_closed"])
    s = m.summary()
    assert s["requests"] == 2 and set(s["by_operation"]) == {"encode", "classify"}
    assert s["seconds"] >= 0


def test_link_boxes_hold_the_links_and_are_tighter_than_world_aligned_ones() -> None:
    """Every point of a link lies in its box (points sampled in the link's world-aligned
    box and touching the link), and the boxes are smaller than the world-aligned ones."""
    import pybullet as pb

    from planner_client.domains.microwave.learned_collision import CHECKED_LINKS, arm_boxes
    from sim.client import direct_client
    from sim.robot.panda import Panda

    c = direct_client()
    try:
        panda = Panda(c, base_y=0.15)
        rng = np.random.default_rng(5)
        path = np.array([[0.0, *rng.uniform(-1.5, 1.5, 7)] for _ in range(6)])
        poses, sizes, rows = arm_boxes(panda, path, list(range(len(path))))
        names = [n for n in CHECKED_LINKS if n in panda.link] + ["push_tool", "push_tool_tip"]
        assert len(poses) == len(path) * len(names)
        probe = c.createMultiBody(0, c.createCollisionShape(pb.GEOM_SPHERE, radius=0.001))
        ours, aligned, touching = 0.0, 0.0, 0
        for k, q in enumerate(path):
            panda.set_config(0.0, q[1:])
            for j, n in enumerate(names):
                lo, hi = (np.asarray(v) for v in c.getAABB(panda.body, panda.link[n]))
                aligned += float(np.prod(hi - lo))
                pose, size = poses[k * len(names) + j], sizes[k * len(names) + j]
                ours += float(np.prod(size))
                for pt in rng.uniform(lo, hi, (150, 3)):
                    c.resetBasePositionAndOrientation(probe, pt.tolist(), [0, 0, 0, 1])
                    if c.getClosestPoints(panda.body, probe, 0.0, linkIndexA=panda.link[n]):
                        touching += 1
                        d = pt - pose[:3]
                        cy, sy = np.cos(pose[3]), np.sin(pose[3])
                        local = np.array([cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1], d[2]])
                        # the probe's 1 mm radius and the contact slop
                        assert np.all(np.abs(local) <= size / 2 + 3e-3), (n, k)
        assert touching > 800
        assert ours < 0.6 * aligned
    finally:
        c.disconnect()
