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
import os
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner_client.clients import HttpSamplerClient, ZenohSamplerClient
from shared_schemas import TrajectorySamples
from sim.dataset.labels import door_classes
from sim.objects.assets import get_assets
from sim.perception.clearance import SURFACE_POINTS, cloud_clearance, pick_by_clearance
from sim.push.execute import execute_waypoints, observe
from sim.scene import sample_object_pose
from sim.world import get_world

GOAL = "fully_closed"


@dataclass
class DemoConfig:
    episodes: int = 4
    seed: int = 0
    num_samples: int = 8
    sampler: str = "ddim"
    steps: int | None = 50
    guidance_scale: float = 10.0
    out: Path = Path("outputs/demo")
    checkpoints: Path | None = None
    startup_timeout_s: float = 180.0
    # read every cloud twice, also through the service's mirror plane when it declares one:
    # half the samples come from the mirrored reading, and both predict each one's outcome
    # (Tables I and II's protocol)
    mirror: bool = True
    # the bidirectional start test also reads the complete surface the service decodes from
    # z_1, not only the partial cloud (sim.perception.clearance; Table I's protocol, while
    # guided picks read the cloud alone, as Table II's)
    surface_check: bool = True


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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_service(
    cfg: DemoConfig, http_port: int, zenoh_port: int, log_path: Path
) -> subprocess.Popen[bytes]:
    cmd = [
        sys.executable,
        "-m",
        "dimsam_cli.main",
        "serve",
        "--port",
        str(http_port),
        "--zenoh-listen",
        f"tcp/127.0.0.1:{zenoh_port}",
        "--log-level",
        "warning",
    ]
    if cfg.checkpoints is not None:
        cmd += ["--checkpoints", str(cfg.checkpoints)]
    log = log_path.open("wb")
    env = {k: v for k, v in os.environ.items() if k != "DIMSAM_API_TOKEN"}
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)


def _execute(asset: Any, pose: np.ndarray, theta0: float, q: np.ndarray) -> float:
    # q_1..q_{T-1} drive the state from z_1 to z_T (docs/CONVENTIONS.md).
    return float(execute_waypoints(asset, pose, theta0, q[:-1]).final_angle)


def _pick_start(
    q1: np.ndarray, cloud: np.ndarray, surface: np.ndarray | None, score: np.ndarray | None
) -> tuple[int, float | None]:
    """The candidate to execute: the start test on the observed cloud (and the decoded
    surface, when given) first, then the best score (sim.perception.clearance). Also its
    q_1's distance to that surface (None without one)."""
    sc = None if surface is None else cloud_clearance(q1, surface)
    best = pick_by_clearance(cloud_clearance(q1, cloud), score, sc)
    return best, None if sc is None else float(sc[best])


def _guided_choice(s: TrajectorySamples, goal: str, cloud: np.ndarray) -> tuple[int, float]:
    """The guided sample to execute, and its probability of `goal`: among those whose q_1
    keeps the tool clear of the observed cloud, the one the push-outcome model gives the best
    log-probability (a confident sample's probability rounds to 1.0, its log does not);
    without an outcome model, the best classifier probability of its sampled final state."""
    shown = s.outcome_probabilities or s.final_probabilities or {}
    probs = np.asarray(shown.get(goal, [0.0] * len(s.q)), dtype=np.float64)
    ranked = s.outcome_log_probabilities or {}
    score = np.asarray(ranked[goal], dtype=np.float64) if goal in ranked else probs
    best, _ = _pick_start(s.q[:, 0], cloud, None, score)
    return best, float(probs[best])


def run_demo(cfg: DemoConfig, progress: Any = None) -> DemoResult:
    cfg.out.mkdir(parents=True, exist_ok=True)
    http_port, zenoh_port = _free_port(), _free_port()
    log_path = cfg.out / "service.log"
    proc = start_service(cfg, http_port, zenoh_port, log_path)
    result = DemoResult(service_log=str(log_path))
    rng = np.random.default_rng(cfg.seed)
    assets = get_assets("heldout")
    try:
        http = HttpSamplerClient(f"http://127.0.0.1:{http_port}", timeout=300.0)
        deadline = time.monotonic() + cfg.startup_timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                http.wait_ready(timeout=2.0)
                break
            except Exception:  # noqa: BLE001 - not up yet; the loop bounds the wait
                continue
        if proc.poll() is not None:
            raise RuntimeError(
                f"sampler service exited with {proc.returncode}; see {log_path}:\n"
                + log_path.read_text()[-2000:]
            )
        http.wait_ready(timeout=5.0)
        info = http.models()
        mirror = cfg.mirror and info.mirror_plane_x is not None
        result.transport_check["mirror_plane_x"] = info.mirror_plane_x if mirror else None
        zc = ZenohSamplerClient(f"tcp/127.0.0.1:{zenoh_port}", timeout=300.0)
        try:
            for ep in range(cfg.episodes):
                if progress is not None:
                    progress(ep, cfg.episodes)
                asset = assets[ep % len(assets)]
                pose = sample_object_pose(get_world().load(asset), rng)
                theta0 = float(rng.uniform(0.5, 1.5))
                cloud = observe(asset, pose, theta0, viewpoint=int(rng.integers(1 << 30)))
                enc = http.encode(cloud, mirror=mirror)
                z1 = enc.latents[0]
                z1m = enc.mirrored_latents[0] if enc.mirrored_latents is not None else None
                surface = None
                if cfg.surface_check:
                    surface = http.decode(z1[None], SURFACE_POINTS, seed=cfg.seed * 1000 + ep)
                    surface = surface.points[0]

                if ep == 0:
                    zz = zc.encode(cloud).latents[0]
                    result.transport_check.update(
                        http_vs_zenoh_max_abs_diff=float(np.max(np.abs(zz - z1))),
                        replicas=zc.replicas(),
                        dims=info.dims.model_dump(),
                    )
                # Guided: close the door from wherever it is.
                t0 = time.perf_counter()
                s = http.guided(
                    z1,
                    [(GOAL, cfg.guidance_scale)],
                    num_samples=cfg.num_samples,
                    seed=cfg.seed * 1000 + ep,
                    steps=cfg.steps,
                    sampler=cfg.sampler,
                    z1_mirrored=z1m,
                )
                ms = 1e3 * (time.perf_counter() - t0)
                best, prob = _guided_choice(s, GOAL, cloud)
                final = _execute(asset, pose, theta0, s.q[best])
                result.episodes.append(
                    Episode(
                        "guided",
                        asset.asset_id,
                        theta0,
                        GOAL,
                        final,
                        bool(door_classes(final)[GOAL]),
                        sample_ms=ms,
                        chosen_prob=prob,
                        chosen_branch=s.branches[best] if s.branches else None,
                    )
                )
                if ep == 0:
                    gif = cfg.out / "guided_close.gif"
                    from sim.render import render_execution

                    render_execution(asset, pose, theta0, s.q[best][:-1], gif, target=0.0)
                    result.renders.append(str(gif))
                # Bidirectional: reach a second observed state.
                target = float(rng.uniform(0.15, 1.5))
                cloud_t = observe(asset, pose, target, viewpoint=int(rng.integers(1 << 30)))
                enc_t = http.encode(cloud_t, mirror=mirror)
                zt = enc_t.latents[0]
                ztm = enc_t.mirrored_latents[0] if enc_t.mirrored_latents is not None else None
                t0 = time.perf_counter()
                s = http.bidirectional(
                    z1,
                    zt,
                    num_samples=cfg.num_samples,
                    seed=cfg.seed * 1000 + ep,
                    steps=cfg.steps,
                    sampler=cfg.sampler,
                    z1_mirrored=z1m,
                    zT_mirrored=ztm,
                )
                ms = 1e3 * (time.perf_counter() - t0)
                # the sample whose predicted outcome is nearest the angle read from the target
                # cloud, when the service predicts outcomes and reads angles
                score = None
                if s.predicted_final_angle and enc_t.door_angles:
                    score = -np.abs(np.asarray(s.predicted_final_angle) - enc_t.door_angles[0])
                best, best_surface_clearance = _pick_start(s.q[:, 0], cloud, surface, score)
                final = _execute(asset, pose, theta0, s.q[best])
                err = abs(final - target)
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
                        chosen_branch=s.branches[best] if s.branches else None,
                        start_surface_clearance=best_surface_clearance,
                    )
                )
        finally:
            zc.close()
            http.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
    (cfg.out / "summary.json").write_text(json.dumps(result.summary(), indent=2))
    return result
