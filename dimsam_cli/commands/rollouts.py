"""`dimsam rollouts`: execute a trained DiffPush's samples in simulation (outcome-model data)."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def rollouts(
    out: Path = typer.Option(Path("data/rollouts"), "--out", help="rollout directory"),
    checkpoint: Path = typer.Option(
        None, "--checkpoint", help="bundle dir (default checkpoints/microwave)"
    ),
    episodes: int = typer.Option(2400, "--episodes"),
    bidirectional: int = typer.Option(4, "--bidirectional", help="candidates per episode"),
    guided: int = typer.Option(4, "--guided", help="guided candidates per episode"),
    split: str = typer.Option("train", "--split", help="train (outcome data) or heldout"),
    seed: int = typer.Option(0, "--seed"),
    steps: int = typer.Option(50, "--steps", help="DDIM steps"),
    outcome_scale: float = typer.Option(
        0.0, "--outcome-scale", help="second round: outcome guidance on the guided candidates"
    ),
    target_scale: float = typer.Option(
        0.0, "--target-scale", help="second round: outcome-target guidance, bidirectional"
    ),
    service: str = typer.Option(
        None, "--service", help="sample through a running service (http://HOST:PORT, zenoh/...)"
    ),
    threads: int = typer.Option(2, "--threads"),
    progress: bool = typer.Option(True, "--progress/--no-progress"),
) -> None:
    """Sample candidates on random episodes and execute each one (resumable shards)."""
    from dimsam_cli.commands.eval import connect
    from experiments.rollouts import RolloutConfig, collect_rollouts

    if split not in ("train", "heldout"):
        raise typer.BadParameter(f"--split must be train or heldout, got {split!r}")
    cfg = RolloutConfig(
        episodes=episodes,
        bidirectional=bidirectional,
        guided=guided,
        split=split,
        seed=seed,
        steps=steps,
        outcome_scale=outcome_scale,
        target_scale=target_scale,
    )
    res = collect_rollouts(connect(service, checkpoint, threads), out, cfg, progress=progress)
    typer.echo(json.dumps({k: v for k, v in res.items() if k != "config"}))
