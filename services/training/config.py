"""Training settings: one dataclass per stage, and `TrainConfig`, which holds them all.

Each stage's config holds the fields that stage reads (its steps, batch, learning rate, ...)
on top of `RunConfig`, the settings every stage shares. `TrainConfig` inherits from every
stage config, so one flat object (the one `dimsam train` builds and `train_log.json`
records) is a valid config for each stage, and each default is written once, here.

This module imports neither torch nor the models: the registry (`services.training.stages`)
and `dimsam --help` read it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from shared_schemas import ModelDims

ROLLOUTS_DIR = "rollouts"  # under --data; "rollouts_heldout" beside it only measures


@dataclass
class RunConfig:
    """What every stage reads: network sizes, seed, threads, resume state and caps."""

    d_z: int = 256
    size: str = "default"  # "default" or "small" network configurations
    seed: int = 0
    batch: int = 128
    threads: int = 2
    work_dir: str | None = None  # resume state + latent cache; default <out>/_work
    progress: bool = True
    # optional wall-clock caps per stage (s); none by default, so a run is reproducible and
    # every cosine LR schedule completes (`all` takes ~40-45 min on 2 free CPU cores)
    time_budgets_s: dict[str, float] = field(default_factory=dict)

    def configs(self, dims: ModelDims) -> dict[str, Any]:
        # imported here, not at the top: the models pull in torch, which `--help` must not
        from services.models.bundle import default_configs, small_configs

        return small_configs(dims) if self.size == "small" else default_configs(dims)


@dataclass
class FrameHeadConfig(RunConfig):
    """Stages that fit a door-frame head on frozen latents (DiffPush, collision, baselines,
    outcome, and the `frames` refit)."""

    frame_steps: int = 3000


@dataclass
class EncoderStageConfig(RunConfig):
    # 20000 steps lowered the held-out angle-head error 0.038 -> 0.030 rad but not Table I /
    # II, and took `all` to 54 min against the 60 min budget
    encoder_steps: int = 12000
    encoder_batch: int = 32
    encoder_lr: float = 1e-3
    # the Chamfer term is ~0.1 in normalised units: these weights make the angle and frame
    # terms of the same size, so z resolves the angle and hinge to what a push needs
    aux_angle_weight: float = 10.0
    aux_frame_weight: float = 3.0  # encoder door-frame head (needs dataset format v2 labels)
    decoder_points: int = 256
    # the plane x = c the collected scenes are mirror-symmetric about: sim.scene puts the
    # object at x = 0 with symmetric jitter and views, hinges left or right equally often.
    # Recorded in the encoder's config (services/models/mirror.py); None for other data.
    mirror_plane_x: float | None = 0.0


@dataclass
class DiffPushStageConfig(FrameHeadConfig):
    diffpush_steps: int = 8000
    diffpush_batch: int = 128
    diffpush_lr: float = 3e-4
    diffpush_ema: float = 0.999  # sample with an EMA of the weights (Diffuser)


@dataclass
class ClassifierStageConfig(RunConfig):
    classifier_steps: int = 2000


@dataclass
class CollisionStageConfig(FrameHeadConfig):
    # the shipped model: 6000 steps on 28,800 labels of three obstacle kinds (held-back
    # labels of the training assets: accuracy 0.895 at 2000 steps, 0.912 at 6000, 0.907 at
    # 12000 with 6000 frame steps; docs/RESULTS.md)
    collision_steps: int = 6000
    # labels at trajectory states (`dimsam collect --collision-at-states`) are also shown
    # at DiffPush's renderings of the states: each trajectory noised to these fractions of
    # the schedule and denoised forward from its z_1 (SDEdit), DDIM with the planner's
    # steps. The planner asks the model about sampled states, which the encoder never made
    # (docs/decisions/0027-collision-on-rendered-states.md); () shows encoded latents only
    collision_render_strengths: tuple[float, ...] = (0.4, 0.7)
    collision_render_steps: int = 50
    # a trajectory ending fully closed or fully open is rendered guided towards that
    # predicate (z_T), as the planner's c* pushes are drawn: the headline protocol's scale
    collision_render_guidance: float = 30.0
    # and its labels at the last state are also shown at the z_T of this many guided draws
    # from its z_1 alone (strength 1, q free: how the planner draws a c* push), whose door
    # is in the predicate as the label's is. Guidance drags a draw's z_T furthest from what
    # the encoder makes, and the false alarms on c* pushes sat at z_T
    collision_render_goal_draws: int = 4


@dataclass
class BaselineStageConfig(FrameHeadConfig):
    baseline_steps: int = 2000  # the regression baseline
    # EBM: 3000 steps of batch 128 x 64 counter-examples, ~2 min on 2 CPU cores
    ebm_steps: int = 3000
    ebm_batch: int = 128


@dataclass
class OutcomeStageConfig(FrameHeadConfig):
    outcome_steps: int = 4000
    # rollout directories under --data the outcome stage trains on (`dimsam rollouts`)
    outcome_rollouts: tuple[str, ...] = (ROLLOUTS_DIR,)


@dataclass
class CalibrationStageConfig(RunConfig):
    # knots of the angle estimator's read-out calibration (0: raw read-out)
    angle_calibration_knots: int = 40


@dataclass
class AngleStageConfig(CalibrationStageConfig):
    # door-angle estimator (a fine-tuned copy of the encoder, ~0.12 s / step on 2 cores)
    angle_steps: int = 6000
    angle_batch: int = 64
    angle_lr: float = 3e-4
    # point subsets the estimator averages at inference, per reading (the encoder's 4 -> 16:
    # target reading 0.0304 -> 0.0281 rad on 600 held-out target clouds, 13 ms per cloud on 2
    # cores), and whether it also reads each cloud's reflection (mirror_plane_x): 8 subsets of
    # both cost the same as 16 of one and read 0.0270 (initial states: 0.0312 -> 0.0284)
    angle_test_subsets: int = 8
    angle_test_mirror: bool = True


# bases listed last-stage-first: dataclass fields are collected in reverse MRO, so the
# flat field order (and `train_log.json`'s config) reads shared settings, then the stages
# in pipeline order
@dataclass
class TrainConfig(
    AngleStageConfig,
    OutcomeStageConfig,
    BaselineStageConfig,
    CollisionStageConfig,
    ClassifierStageConfig,
    DiffPushStageConfig,
    EncoderStageConfig,
):
    """Every stage's settings in one object (`dimsam train` and `train("all", ...)`)."""


def config_hash(cfg: RunConfig) -> str:
    """A short digest of a config's settings."""
    digest = hashlib.sha256(json.dumps(dataclasses.asdict(cfg), sort_keys=True).encode())
    return digest.hexdigest()[:12]
