"""`dimsam train <stage>`: one command per stage of the registry
(services/training/stages), plus `all`, which runs the stages it includes in dependency order.

Stages are resumable (re-run the same command) and write safetensors + JSON under --out.
The encoder is trained first; its frozen latents feed every other stage.

`torchrun --nproc-per-node N $(which dimsam) train STAGE ...` trains data-parallel (gloo on
CPU, nccl on GPU; DIMSAM_DIST_BACKEND overrides): the batch sizes stay the global ones, so
the result is one process's up to float rounding (services/training/distributed.py).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import typer

from services.training.stages import STAGES, select

app = typer.Typer(help="Train encoder, DiffPush, classifiers, collision model and baselines.")


def _run(
    stage: str,
    data: Path,
    out: Path,
    seed: int,
    size: str,
    d_z: int,
    steps_scale: float,
    threads: int,
    synthetic: int,
    as_json: bool,
    stage_steps: str | None = None,
    budget: str | None = None,
    rollouts: str | None = None,
) -> None:
    from services.training import distributed
    from services.training.config import TrainConfig
    from services.training.pipeline import train

    dist = distributed.init_from_env()
    if synthetic and dist.is_main:
        from services.training.data import write_synthetic_dataset

        write_synthetic_dataset(data, "train", synthetic, seed=seed)
        write_synthetic_dataset(data, "heldout", max(2, synthetic // 5), seed=seed + 1)
    distributed.barrier()
    # outside the checkpoint dir (it gets committed); one per output path, so two checkpoints
    # of the same name never share resume state
    key = hashlib.sha256(str(out.resolve()).encode()).hexdigest()[:8]
    work = str(Path("runs") / "train_work" / f"{out.name}-{key}")
    cfg = TrainConfig(seed=seed, size=size, d_z=d_z, threads=threads, work_dir=work)
    for name in filter(None, (s.steps_field for s in STAGES.values())):
        setattr(cfg, name, max(1, int(getattr(cfg, name) * steps_scale)))
    for item in filter(None, (stage_steps or "").split(",")):
        k, v = item.split("=")
        # a stage's name, or the prefix of any `<k>_steps` field (e.g. frame=N)
        attr = (STAGES[k].steps_field if k in STAGES else None) or f"{k}_steps"
        if not hasattr(cfg, attr):
            raise typer.BadParameter(f"unknown stage {k!r} in --stage-steps")
        setattr(cfg, attr, int(v))
    for item in filter(None, (budget or "").split(",")):
        k, v = item.split("=")
        cfg.time_budgets_s[k] = float(v)
    if rollouts:
        cfg.outcome_rollouts = tuple(r.strip() for r in rollouts.split(",") if r.strip())
    try:
        res = train(stage, data, out, cfg)
    finally:
        distributed.shutdown()
    if not dist.is_main:
        return
    if as_json:
        typer.echo(json.dumps(res, indent=2, default=str))
    else:
        for k, v in res.get("timings_s", {}).items():
            typer.echo(f"{k:12s} {v:8.1f} s")
        typer.echo(f"checkpoint: {out}")


def _make(stage: str):
    def cmd(
        data: Path = typer.Option(
            Path("data"), "--data", help="dataset root (DIR/train, DIR/heldout)"
        ),
        out: Path = typer.Option(
            Path("checkpoints/microwave"), "--out", help="checkpoint directory"
        ),
        seed: int = typer.Option(0, "--seed"),
        size: str = typer.Option("default", "--size", help="network sizes: default | small"),
        d_z: int = typer.Option(256, "--d-z", help="latent size"),
        steps_scale: float = typer.Option(
            1.0, "--steps-scale", help="multiply every stage's steps"
        ),
        threads: int = typer.Option(2, "--threads", help="torch CPU threads"),
        synthetic: int = typer.Option(
            0, "--synthetic", help="first write N synthetic trajectories to --data"
        ),
        stage_steps: str = typer.Option(
            None, "--stage-steps", help="per-stage steps, e.g. encoder=400,diffpush=3000"
        ),
        budget: str = typer.Option(
            None, "--budget", help="per-stage wall-clock caps in s, e.g. encoder=600,diffpush=600"
        ),
        rollouts: str = typer.Option(
            None,
            "--rollouts",
            help="outcome stage: rollout directories under --data, comma-separated "
            "(default: rollouts)",
        ),
        as_json: bool = typer.Option(False, "--json"),
    ) -> None:
        _run(
            stage,
            data,
            out,
            seed,
            size,
            d_z,
            steps_scale,
            threads,
            synthetic,
            as_json,
            stage_steps,
            budget,
            rollouts,
        )

    cmd.__doc__ = _help(stage)
    return cmd


def _help(stage: str) -> str:
    if stage == "all":
        return f"Train every stage in dependency order: {', '.join(s.name for s in select('all'))}."
    return STAGES[stage].help


# the stages `all` runs, then `all`, then the ones run on their own
_in_all = [n for n, s in STAGES.items() if s.in_all]
for _s in [*_in_all, "all", *(n for n in STAGES if n not in _in_all)]:
    app.command(_s)(_make(_s))
