"""`dimsam demo`: the end-to-end loop on the committed checkpoints, across process boundaries.

1. Starts the sampler service (`dimsam serve`, HTTP + Zenoh on loopback) as its own process.
2. Planner side (this process, no torch): on held-out microwaves it has never seen, observes a
   partial point cloud from a random viewpoint, encodes it through the service, asks for
   trajectories that close the door (classifier-guided DiffPush, `fully_closed`) and for
   trajectories that reach a second observed state (bidirectional DiffPush), executes the
   sampled waypoints q_1..q_{T-1} with the disembodied gripper in PyBullet, and scores them.
3. Writes a summary (JSON), a GIF/PNG of executed sampled pushes and the service log.

Nothing here is scripted by ground truth: the waypoints come from the learned samplers.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.local_service import local_service
from planner_client.clients import HttpSamplerClient, ZenohSamplerClient
from planner_client.samplers import PushSampler, get_protocol
from sim.dataset.labels import door_classes
from sim.objects.assets import get_assets
from sim.push.execute import execute_waypoints, observe
from sim.scene import sample_object_pose
from sim.world import get_world

GOAL = "fully_closed"


@dataclass
class DemoConfig:
    episodes: int = 4
    seed: int = 0
    # how pushes are drawn and chosen: a named protocol (planner_client.samplers.PROTOCOLS),
    # the tables' headline by default; the demo runs its decisions open loop
    protocol: str = "headline"
    out: Path = Path("outputs/demo")
    checkpoints: Path | None = None
    startup_timeout_s: float = 180.0


@dataclass
class Episode:
    kind: str
    asset_id: str
    initial_angle: float
    target: str | float
    final_angle: float
    success: bool
    error: float | None = None
    sample_ms: float = 0.0
    chosen_prob: float | None = None
    chosen_branch: str | None = None  # the reading the executed sample was drawn from
    # m from the executed q_1 to the decoded surface of z_1, when the start test read it
    start_surface_clearance: float | None = None


@dataclass
class DemoResult:
    episodes: list[Episode] = field(default_factory=list)
    transport_check: dict[str, Any] = field(default_factory=dict)
    renders: list[str] = field(default_factory=list)
    service_log: str = ""

    def summary(self) -> dict[str, Any]:
        guided = [e for e in self.episodes if e.kind == "guided"]
        bidir = [e for e in self.episodes if e.kind == "bidirectional"]
        errs = [e.error for e in bidir if e.error is not None]
        return {
            "guided_success_rate": float(np.mean([e.success for e in guided])) if guided else None,
            "bidirectional_mean_abs_error_rad": float(np.mean(errs)) if errs else None,
            "episodes": [asdict(e) for e in self.episodes],
            "transport_check": self.transport_check,
            "renders": self.renders,
            "service_log": self.service_log,
        }


def _execute(asset: Any, pose: np.ndarray, theta0: float, q: np.ndarray) -> float:
    # q_1..q_{T-1} drive the state from z_1 to z_T (docs/CONVENTIONS.md).
    return float(execute_waypoints(asset, pose, theta0, q[:-1]).final_angle)


def run_demo(cfg: DemoConfig, progress: Any = None) -> DemoResult:
    cfg.out.mkdir(parents=True, exist_ok=True)
    log_path = cfg.out / "service.log"
    result = DemoResult(service_log=str(log_path))
    rng = np.random.default_rng(cfg.seed)
    assets = get_assets("heldout")
    with local_service(cfg.checkpoints, log_path, cfg.startup_timeout_s) as service:
        http = HttpSamplerClient(service.http, timeout=300.0)
        sampler = PushSampler(http, get_protocol(cfg.protocol))
        info = sampler.info
        result.transport_check["protocol"] = cfg.protocol
        result.transport_check["mirror_plane_x"] = info.mirror_plane_x if sampler.mirror else None
        zc = ZenohSamplerClient(service.zenoh.removeprefix("zenoh/"), timeout=300.0)
        try:
            for ep in range(cfg.episodes):
                if progress is not None:
                    progress(ep, cfg.episodes)
                asset = assets[ep % len(assets)]
                pose = sample_object_pose(get_world().load(asset), rng)
                theta0 = float(rng.uniform(0.5, 1.5))
                cloud = observe(asset, pose, theta0, viewpoint=int(rng.integers(1 << 30)))
                (r1,) = sampler.read([[cloud]])
                if ep == 0:
                    zz = zc.encode(cloud).latents[0]
                    result.transport_check.update(
                        http_vs_zenoh_max_abs_diff=float(np.max(np.abs(zz - r1.z[0]))),
                        replicas=zc.replicas(),
                        dims=info.dims.model_dump(),
                    )
                # Guided: close the door from wherever it is.
                t0 = time.perf_counter()
                (c,) = sampler.toward_goal([r1], GOAL, [cfg.seed * 1000 + ep])
                ms = 1e3 * (time.perf_counter() - t0)
                best = c.best
                final = _execute(asset, pose, theta0, c.q[best])
                result.episodes.append(
                    Episode(
                        "guided",
                        asset.asset_id,
                        theta0,
                        GOAL,
                        final,
                        bool(door_classes(final)[GOAL]),
                        sample_ms=ms,
                        chosen_prob=None if c.p_goal is None else float(c.p_goal[best]),
                        chosen_branch=c.branches[best],
                    )
                )
                if ep == 0:
                    gif = cfg.out / "guided_close.gif"
                    from sim.render import render_execution

                    render_execution(asset, pose, theta0, c.q[best][:-1], gif, target=0.0)
                    result.renders.append(str(gif))
                # Bidirectional: reach a second observed state.
                target = float(rng.uniform(0.15, 1.5))
                cloud_t = observe(asset, pose, target, viewpoint=int(rng.integers(1 << 30)))
                (rT,) = sampler.read([[cloud_t]])
                t0 = time.perf_counter()
                (c,) = sampler.toward_target([r1], [rT], [cfg.seed * 1000 + ep])
                ms = 1e3 * (time.perf_counter() - t0)
                best = c.best
                final = _execute(asset, pose, theta0, c.q[best])
                err = abs(final - target)
                sc = c.surface_clearance
                result.episodes.append(
                    Episode(
                        "bidirectional",
                        asset.asset_id,
                        theta0,
                        target,
                        final,
                        err < 0.1,
                        error=err,
                        sample_ms=ms,
                        chosen_branch=c.branches[best],
                        start_surface_clearance=None if sc is None else float(sc[best]),
                    )
                )
        finally:
            zc.close()
            http.close()
    (cfg.out / "summary.json").write_text(json.dumps(result.summary(), indent=2))
    return result
