"""The object at a predicted door angle from the observation: the body stays, the door turns."""

from __future__ import annotations

import numpy as np
import pytest

from planner_client.domains.microwave.articulation import WIDEST, articulate

# a hinge at (0.2, 0.5, 0.3), e_r along -x, e_v towards the robot (-y), up: a frame of det -1,
# as the frame head gives for a door hinged on the right
ORIGIN = np.array([0.2, 0.5, 0.3])
BASIS = np.stack([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]], 1)
FRAME = np.stack([ORIGIN, *BASIS.T])
WIDTH, HEIGHT = 0.35, 0.28


def _door(angle: float, rng: np.random.Generator, n: int = 600) -> np.ndarray:
    s, h = rng.uniform(0, WIDTH, n), rng.uniform(0, HEIGHT, n)
    return np.stack([s * np.cos(angle), s * np.sin(angle), h], 1) @ BASIS.T + ORIGIN


def _body(rng: np.random.Generator, n: int = 2000) -> np.ndarray:
    """A box behind the closed door's plane (at -e_v), as wide as the door, its front face
    left open."""
    lo = ORIGIN + np.array([-WIDTH, 0.02, 0.0])
    hi = ORIGIN + np.array([0.0, 0.35, HEIGHT])
    pts = rng.uniform(lo, hi, (n, 3))
    face = rng.integers(0, 5, n)  # back, two sides, floor, ceiling
    pts[face == 0, 1] = hi[1]
    pts[face == 1, 0] = lo[0]
    pts[face == 2, 0] = hi[0]
    pts[face == 3, 2] = lo[2]
    pts[face == 4, 2] = hi[2]
    return pts


def _plane_distance(points: np.ndarray, angle: float) -> np.ndarray:
    """Distance of points to the door's half-plane at `angle`, in door coordinates."""
    c = (points - ORIGIN) @ BASIS
    n = np.array([-np.sin(angle), np.cos(angle)])
    return np.abs(c[:, :2] @ n)


def test_the_door_turns_about_the_hinge_and_the_body_stays() -> None:
    rng = np.random.default_rng(0)
    body, door = _body(rng), _door(0.6, rng)
    art = articulate(np.concatenate([body, door]), FRAME, 0.6)
    assert art is not None
    assert len(art.door) >= len(door) * 0.98 and len(art.body) >= len(body) * 0.98
    assert art.width == pytest.approx(WIDTH, abs=0.02)
    assert art.heights[0] == pytest.approx(0.0, abs=0.02)
    assert art.heights[1] == pytest.approx(HEIGHT, abs=0.02)
    opened = art.at(1.5)
    moved = opened[len(art.body) :]
    # the door's points on its new plane (but body points a slab's width from the hinge)
    d = _plane_distance(moved, 1.5)
    assert np.mean(d < 1e-6) > 0.99 and d.max() < 0.02
    s = ((moved - ORIGIN) @ BASIS)[:, :2] @ np.array([np.cos(1.5), np.sin(1.5)])
    assert s.min() > -0.03 and s.max() < WIDTH + 0.03  # the door's own extent
    np.testing.assert_array_equal(opened[: len(art.body)], art.body)
    # nothing is left where the door stood
    along = ((opened - ORIGIN) @ BASIS)[:, :2] @ np.array([np.cos(0.6), np.sin(0.6)])
    left = (_plane_distance(opened, 0.6) < 0.005) & (along > 0.1)
    assert not np.any(left)


def test_points_in_front_of_the_body_are_not_left_where_the_door_was() -> None:
    """Points of the door's reach in front of the closed door's plane, but off the door's
    plane (a decoded door lies centimetres off the observed one), are the door's: none of
    them is left standing where the door was."""
    rng = np.random.default_rng(4)
    off = _door(0.6, rng, n=200)
    off += (np.array([-np.sin(0.6), np.cos(0.6), 0.0]) @ BASIS.T) * rng.uniform(
        0.03, 0.06, (200, 1)
    )
    art = articulate(np.concatenate([_body(rng), _door(0.6, rng), off]), FRAME, 0.6)
    assert art is not None
    v = ((art.body - ORIGIN) @ BASIS)[:, 1]
    assert np.all(v < 0.02)


def test_a_door_seen_near_the_hinge_only_reaches_as_far_as_the_body() -> None:
    """The camera misses the free end: the door's points stop 15 cm short of it, and the
    door is taken to reach as far across the front as the body behind it does."""
    rng = np.random.default_rng(5)
    door = _door(0.6, rng)
    near = ((door - ORIGIN) @ BASIS)[:, :2] @ np.array([np.cos(0.6), np.sin(0.6)]) < WIDTH - 0.15
    art = articulate(np.concatenate([_body(rng), door[near]]), FRAME, 0.6)
    assert art is not None
    assert art.width == pytest.approx(WIDTH, abs=0.02)


def test_the_panel_fills_a_door_seen_only_in_few_points() -> None:
    """A cloud with 80 points on the door: the panel spans what they span, so the turned
    door has no holes in it."""
    rng = np.random.default_rng(1)
    art = articulate(np.concatenate([_body(rng), _door(0.4, rng, n=80)]), FRAME, 0.4)
    assert art is not None
    c = (art.at(1.2)[len(art.body) :] - ORIGIN) @ BASIS
    s = np.hypot(c[:, 0], c[:, 1])
    a, h = np.meshgrid(np.linspace(0.03, WIDTH - 0.03, 12), np.linspace(0.03, HEIGHT - 0.03, 10))
    gaps = [np.min(np.hypot(s - x, c[:, 2] - y)) for x, y in zip(a.ravel(), h.ravel(), strict=True)]
    assert max(gaps) < 0.01


def test_a_predicted_angle_past_the_widest_door_stops_there() -> None:
    rng = np.random.default_rng(2)
    art = articulate(np.concatenate([_body(rng), _door(0.6, rng)]), FRAME, 0.6)
    assert art is not None
    np.testing.assert_array_equal(art.at(2.2), art.at(WIDEST))
    np.testing.assert_array_equal(art.at(-0.3), art.at(0.0))


def test_no_door_along_the_frame_gives_no_articulation() -> None:
    rng = np.random.default_rng(3)
    far = _body(rng) + np.array([0.0, 2.0, 0.0])  # nothing near the hinge's planes
    assert articulate(far, FRAME, 0.6) is None


def test_a_bad_frame_is_named() -> None:
    with pytest.raises(ValueError, match="frame"):
        articulate(np.zeros((10, 3)), np.zeros((3, 3)), 0.5)
    with pytest.raises(ValueError, match="frame"):
        articulate(np.zeros((10, 3)), np.full((4, 3), np.nan), 0.5)
