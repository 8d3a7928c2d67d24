"""The registry of training stages (`dimsam train <stage>`).

A `Stage` declares what the CLI and the pipeline need to know: its name and help, its
typed config, the checkpoint components it reads (`needs`) and writes, whether `all` runs
it, and the config field holding its step count. Its `run(ctx, cfg) -> metrics` lives in
the module of the same name in this package and is imported only when the stage runs: the
declarations stay free of torch, so `dimsam --help` lists the stages without loading it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from services.training.config import (
    AngleStageConfig,
    BaselineStageConfig,
    CalibrationStageConfig,
    ClassifierStageConfig,
    CollisionStageConfig,
    DiffPushStageConfig,
    EncoderStageConfig,
    OutcomeStageConfig,
    RunConfig,
)

if TYPE_CHECKING:
    from services.training.context import StageContext

StageRun = Callable[["StageContext", Any], dict[str, Any]]


@dataclass(frozen=True)
class Stage:
    name: str
    help: str  # one line for `dimsam train --help`
    config: type[RunConfig]  # the settings `run` reads (TrainConfig holds every stage's)
    needs: tuple[str, ...] = ()  # checkpoint components it reads, trained by earlier stages
    writes: tuple[str, ...] = ()  # checkpoint components it (re)writes
    in_all: bool = False  # part of `dimsam train all`
    # the config field of its step count: `--steps-scale` multiplies it and
    # `--stage-steps NAME=N` sets it
    steps_field: str | None = None

    @property
    def run(self) -> StageRun:
        """`run(ctx, cfg) -> metrics` of `services.training.stages.<name>`."""
        return importlib.import_module(f"{__name__}.{self.name}").run


STAGES: dict[str, Stage] = {}


def register(stage: Stage) -> Stage:
    """Add a stage to the registry (its `run` in the module `stages/<name>.py`)."""
    if stage.name in STAGES or stage.name == "all":
        raise ValueError(f"stage {stage.name!r} is already registered")
    STAGES[stage.name] = stage
    return stage


def in_dependency_order(stages: Iterable[Stage]) -> tuple[Stage, ...]:
    """`stages` ordered so that each runs after those writing the components it needs;
    otherwise in the order given."""
    todo = list(stages)
    done: list[Stage] = []
    while todo:
        pending = {c for s in todo for c in s.writes}
        ready = next((s for s in todo if not pending & (set(s.needs) - set(s.writes))), None)
        if ready is None:
            raise ValueError(f"stages {[s.name for s in todo]} need each other's components")
        todo.remove(ready)
        done.append(ready)
    return tuple(done)


def select(name: str) -> tuple[Stage, ...]:
    """The stages `dimsam train <name>` runs: one, or for "all" every stage `all` runs."""
    if name == "all":
        return in_dependency_order(s for s in STAGES.values() if s.in_all)
    if name not in STAGES:
        raise ValueError(f"unknown stage {name!r}; expected one of {(*STAGES, 'all')}")
    return (STAGES[name],)


# --- the stages `all` runs, then the ones run on their own -----------------------------------

register(
    Stage(
        "encoder",
        "Train the point-cloud encoder and its folding decoder (every other stage reads "
        "their frozen latents).",
        EncoderStageConfig,
        writes=("encoder", "decoder"),
        in_all=True,
        steps_field="encoder_steps",
    )
)
register(
    Stage(
        "diffpush",
        "Train DiffPush, the push-trajectory diffusion model, on frozen latents.",
        DiffPushStageConfig,
        needs=("encoder",),
        writes=("diffpush",),
        in_all=True,
        steps_field="diffpush_steps",
    )
)
register(
    Stage(
        "classifiers",
        "Train the door-state classifiers (clean and noise-aware heads, for guidance).",
        ClassifierStageConfig,
        # the noisy heads read DiffPush's normalised x_t space
        needs=("encoder", "diffpush"),
        writes=("door_classifiers",),
        in_all=True,
        steps_field="classifier_steps",
    )
)
register(
    Stage(
        "collision",
        "Train the pairwise collision model on the collision split.",
        CollisionStageConfig,
        needs=("encoder",),
        writes=("collision",),
        in_all=True,
        steps_field="collision_steps",
    )
)
register(
    Stage(
        "baselines",
        "Train the regression and EBM baselines.",
        BaselineStageConfig,
        needs=("encoder",),
        writes=("regression", "ebm"),
        in_all=True,
        steps_field="baseline_steps",
    )
)
register(
    Stage(
        "frames",
        "Refit the door-frame heads of a trained checkpoint (not part of 'all').",
        # the frame heads fit for frame_steps (`--stage-steps frame=N`, which --steps-scale
        # leaves alone); the collision model is retrained with its own settings
        CollisionStageConfig,
        needs=("encoder",),
        writes=("diffpush", "regression", "collision"),
    )
)
register(
    Stage(
        "outcome",
        "Train the push-outcome model on DATA/rollouts (`dimsam rollouts`; not part of 'all', "
        "it needs a trained DiffPush).",
        OutcomeStageConfig,
        needs=("encoder",),
        writes=("outcome",),
        steps_field="outcome_steps",
    )
)
register(
    Stage(
        "angle",
        "Fine-tune a copy of the trained encoder as the door-angle estimator (not part of "
        "'all'; z and every other model are untouched).",
        AngleStageConfig,
        needs=("encoder",),
        writes=("angle_estimator",),
        steps_field="angle_steps",
    )
)
register(
    Stage(
        "calibrate",
        "Refit the angle estimator's monotone read-out calibration on the training pushes' "
        "final states, weights kept (`angle` fits it too).",
        CalibrationStageConfig,
        needs=("angle_estimator",),
        writes=("angle_estimator",),
    )
)
register(
    Stage(
        "ebm",
        "Retrain the EBM baseline alone (`baselines` trains it with the regression).",
        BaselineStageConfig,
        needs=("encoder",),
        writes=("ebm",),
        steps_field="ebm_steps",
    )
)
