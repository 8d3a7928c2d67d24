"""Execute a microwave plan with the full arm in the task's own scene, and judge it.

The scene is the one the task was drawn in (`sim.scene.build_scene`: table, the true
microwave, the boxes, the Panda at its start); `sim.robot.executor.SceneExecutor` tracks the
plan's joint paths under physics (pushes in contact with the passive door), closes the
fingers on a box (a fixed constraint holds it once both fingers touch it) and opens them.
The goal is judged on ground truth (`sim.tasks.judge`). Optionally a GIF of the run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from planner_client.domains.microwave import MicrowavePlan
from sim.perception.camera import Viewpoint, render
from sim.robot.executor import SceneExecutor
from sim.scene import build_scene
from sim.tasks import Judgement, TaskInstance, judge

FRAME_EVERY_S = 0.6  # s of motion between GIF frames
SETTLE_S = 0.5  # the boxes come to rest before the plan starts


def _viewpoint(task: TaskInstance, width: int = 400, height: int = 300) -> Viewpoint:
    c = np.asarray(task.scene.object_pose[:3]) + np.array([0.0, -0.1, 0.15])
    eye = (float(c[0]) + 0.9, -0.75, 1.45)
    return Viewpoint(eye, tuple(float(v) for v in c), width, height, fov_deg=60.0)  # type: ignore[arg-type]


class _Frames:
    def __init__(self, task: TaskInstance, client: Any, enabled: bool) -> None:
        self.vp = _viewpoint(task)
        self.client = client
        self.enabled = enabled
        self.images: list[Any] = []

    def grab(self, caption: str) -> None:
        if not self.enabled:
            return
        from PIL import Image, ImageDraw

        rgb = render(self.client, self.vp, rgb=True).rgb
        im = Image.fromarray(rgb)
        ImageDraw.Draw(im).text((6, 6), caption, fill=(0, 0, 0))
        self.images.append(im)

    def save(self, out: str | Path) -> Path | None:
        """The GIF at `out`, and beside it a PNG strip of six of its frames."""
        if not self.images:
            return None
        from PIL import Image

        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        self.images[0].save(out, save_all=True, append_images=self.images[1:], duration=120,
                            loop=0)  # fmt: skip
        pick = [self.images[j] for j in np.linspace(0, len(self.images) - 1, 6).astype(int)]
        w, h = pick[0].size
        strip = Image.new("RGB", (3 * w, 2 * h))
        for k, im in enumerate(pick):
            strip.paste(im, ((k % 3) * w, (k // 3) * h))
        strip.save(out.with_suffix(".png"))
        return out


def _chunks(path: np.ndarray, times: np.ndarray | None, every_s: float, ex: SceneExecutor):
    """The path cut into pieces of about `every_s` seconds (times rebased per piece)."""
    from sim.push.arm import path_times

    t = path_times(path, ex.cfg) if times is None else np.asarray(times, dtype=np.float64)
    n_pieces = max(1, int(np.ceil((t[-1] - t[0]) / every_s)))
    cuts = np.unique(np.linspace(0, len(path) - 1, n_pieces + 1).astype(int))
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        yield path[a : b + 1], t[a : b + 1] - t[a]


class SceneRun:
    """The task's scene under physics for a whole episode: plans execute in it one after
    another (a re-plan starts where the last execution left the world), and the robot can
    look at it again between them.

    ```python
    with SceneRun(task, frames=True) as run:
        record = run.execute(plan)
        angle, poses = run.door_angle(), run.box_poses()
        gif = run.save("out.gif")
    ```
    """

    def __init__(self, task: TaskInstance, frames: bool = False) -> None:
        self.task = task
        self.built = build_scene(task.scene, with_robot=True, rail_x=task.rail_x)
        try:
            self.ex = SceneExecutor(self.built)
            self.ex.settle(SETTLE_S)
            self.frames = _Frames(task, self.built.client, frames)
            self.frames.grab("start")
        except BaseException:
            self.built.client.disconnect()
            raise
        self.plans = 0

    def __enter__(self) -> SceneRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.built.client.isConnected():
            self.built.client.disconnect()

    def door_angle(self) -> float:
        return float(self.ex.door_angle())

    def box_poses(self) -> dict[str, np.ndarray]:
        return {n: self.ex.box_pose(n) for n in self.built.boxes}

    def judge(self) -> Judgement:
        return judge(self.task, self.door_angle(), self.box_poses())

    def execute(self, plan: MicrowavePlan) -> dict[str, Any]:
        """Run every step of `plan` from the world as it is; what happened, and the
        judgement of the world after it."""
        ex, frames = self.ex, self.frames
        self.plans += 1
        tag = f"plan {self.plans}: " if self.plans > 1 else ""
        events: list[dict[str, Any]] = []
        unexpected: set[str] = set()
        push_angles: list[float] = []
        for step in plan.steps:
            caption = tag + step.label
            if step.kind == "follow":
                assert step.path is not None
                err = 0.0
                for piece, t in _chunks(step.path, step.times, FRAME_EVERY_S, ex):
                    r = ex.follow(piece, t if step.times is not None else None, settle_s=0.0)
                    err = max(err, r.max_tracking_error)
                    for link, bodies in r.unexpected.items():
                        if not link.startswith("push_tool"):  # the tool touches by design
                            unexpected.update(f"{link}->{b}" for b in bodies)
                    frames.grab(f"{caption}  door {ex.door_angle():.2f} rad")
                ex.settle(0.1)
                if step.label == "push":
                    push_angles.append(ex.door_angle())
                events.append({"step": step.label, "max_tracking_error": round(err, 4)})
            elif step.kind == "grasp":
                g = ex.grasp(str(step.box))
                events.append({"step": step.label, "success": g.success, "reason": g.reason})
                frames.grab(f"{caption}  {'held' if g.success else 'missed'}")
            else:
                ex.release()
                events.append({"step": step.label})
                frames.grab(caption)
        ex.settle(SETTLE_S)
        verdict = self.judge()
        frames.grab(f"{tag}end: {'success' if verdict.success else 'failure'}, door "
                    f"{verdict.door_angle:.2f} rad")  # fmt: skip
        return {
            "judgement": verdict.to_dict(),
            "push_final_angles": [round(a, 4) for a in push_angles],
            "grasp_failures": sum(1 for e in events if e.get("success") is False),
            "unexpected_contacts": sorted(unexpected),
            "events": events,
        }

    def save(self, gif: str | Path) -> Path | None:
        """The GIF of everything executed so far (and its PNG strip)."""
        return self.frames.save(gif)


def execute_plan(task: TaskInstance, plan: MicrowavePlan, gif: str | None = None) -> dict:
    """Run every step of `plan` in the task's scene, from its start; the judgement and what
    happened."""
    with SceneRun(task, frames=gif is not None) as run:
        out = run.execute(plan)
        path = run.save(gif) if gif else None
    out["gif"] = None if path is None else str(path)
    return out
