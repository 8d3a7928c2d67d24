"""`dimsam eval {bidirectional,guided,ranking,rescore,bench}`: the paper's Table I / II, an
audit of Table I's candidate ranking (and a rescoring of its saved candidates in other door
frames), and a sampler benchmark."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

app = typer.Typer(help="Evaluate the learned samplers in simulation (paper Tables I and II).")

GOALS = ["fully_closed", "fully_open", "half_closed", "half_open"]
MIRROR_HELP = (
    "also read every observation through the scene's mirror plane: half the candidates come "
    "from the reflected cloud, and both readings predict each one's outcome (the same single "
    "view; default: on when the checkpoint declares the plane)"
)


# What `dimsam eval bidirectional` / `guided` run when no sampling option is given: the
# configuration behind the README's headline figures, so the plain command reproduces them.
# --paper gives the paper's protocol instead: one DDPM-250 sample per episode, open loop.
HEADLINE = {
    "bidirectional": {"sampler": "ddim", "candidates": 32, "retries": 3},
    "guided": {"sampler": "ddim", "candidates": 8, "retries": 2},
}
PAPER = {"sampler": "ddpm", "candidates": 1, "retries": 0}
FAST_STEPS = 50  # DDIM's steps when --steps is not given (DDPM runs the model's own 250)
SURFACE_HELP = (
    "among candidates whose q_1 is clear of the observed cloud, prefer those whose q_1 also "
    "keeps 3 cm off the complete surface the decoder reconstructs from z_1 (the partial cloud "
    "misses the door's hidden side)"
)
PAPER_HELP = (
    "the paper's protocol: one DDPM sample (250 steps) per episode, open loop only; options "
    "given explicitly still win (default: the README's headline configuration)"
)


EXECUTOR_HELP = (
    "tool: the floating tool teleported to q_1 (the tables' default); arm: the Panda on its "
    "rail executes every push (checked IK over the waypoints, an RRTConnect approach around "
    "the observed cloud, physics), as the paper's Table III does, falling back on the next "
    "candidates when it cannot plan the pick"
)


def _check_executor(executor: str) -> None:
    if executor not in ("tool", "arm"):
        raise typer.BadParameter(f"--executor must be tool or arm, got {executor!r}")


def resolve_protocol(
    table: str,
    paper: bool,
    sampler: str | None,
    steps: int | None,
    candidates: int | None,
    retries: int | None,
) -> dict[str, Any]:
    """The sampling options a table runs with: each one given explicitly, else the paper's
    (`paper`) or the headline configuration's value (HEADLINE[table]). Unset steps are
    FAST_STEPS for DDIM and the model's own (None: 250) for DDPM."""
    base = PAPER if paper else HEADLINE[table]
    s = sampler or base["sampler"]
    return {
        "sampler": s,
        "steps": steps if steps is not None else (FAST_STEPS if s == "ddim" else None),
        "candidates": base["candidates"] if candidates is None else candidates,
        "retries": base["retries"] if retries is None else retries,
    }


# Table II's headline also guides the waypoints of *opening* goals by the push-outcome model
# (--outcome-scale): on tuning seeds 2 / 3 it raised fully_open / half_open from 98 / 98 and
# 98 / 97 % to 100 / 99 and 100 / 100 %, and cost the closing goals about a point
# (docs/RESULTS.md, session 14)
OPENING_OUTCOME_SCALE = 10.0


def guided_outcome_scale(goal: str, paper: bool, given: float | None, has_outcome: bool) -> float:
    """--outcome-scale for `goal`: as given, else OPENING_OUTCOME_SCALE for an opening goal
    in the headline configuration when the checkpoint has a push-outcome model, else 0."""
    from services.models.classifiers import DOOR_RULES

    if given is not None:
        return given
    opening = DOOR_RULES[goal][0] == ">"
    return OPENING_OUTCOME_SCALE if opening and has_outcome and not paper else 0.0


def _bundle(checkpoint: Path | None, threads: int):
    import torch

    torch.set_num_threads(threads)
    from services.models.bundle import ModelBundle

    return ModelBundle.from_pretrained(checkpoint)


def _check_goals(goals: list[str]) -> None:
    for g in goals:
        if g not in GOALS:
            raise typer.BadParameter(f"unknown goal {g!r}; expected one of {GOALS}")


def _mirror(bundle, mirror: bool | None) -> bool:
    """--mirror/--no-mirror, default on when the checkpoint declares a mirror plane."""
    if mirror is None:
        return bundle.mirror_plane_x is not None
    if mirror and bundle.mirror_plane_x is None:
        raise typer.BadParameter("--mirror needs a checkpoint that declares mirror_plane_x")
    return mirror


def _dump(res, out: Path | None, as_json: bool, text: str) -> None:
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=2, default=str))
    if as_json:
        typer.echo(json.dumps(res, indent=2, default=str))
    else:
        typer.echo(text)


@app.command("bidirectional")
def bidirectional(
    episodes: int = typer.Option(100, "--episodes"),
    seed: int = typer.Option(0, "--seed"),
    asset: list[str] = typer.Option(
        None, "--asset", help="URDF path (repeatable); default held-out assets"
    ),
    checkpoint: Path = typer.Option(
        None, "--checkpoint", help="bundle dir (default checkpoints/microwave)"
    ),
    sampler: str = typer.Option(None, "--sampler", help="ddpm | ddim (default ddim)"),
    steps: int = typer.Option(
        None, "--steps", help="denoising steps (default 50 for ddim, the model's 250 for ddpm)"
    ),
    candidates: int = typer.Option(
        None,
        "--candidates",
        help="samples per episode (default 32); --select picks the one executed",
    ),
    select: str = typer.Option(
        "auto",
        "--select",
        help="outcome: the clear candidate the push-outcome model expects nearest the target; "
        "clearance: the first clear one; medoid; auto: outcome when the checkpoint has it",
    ),
    retries: int = typer.Option(
        None,
        "--retries",
        help="also report a closed loop: re-observe, test 'at target' with the learned angle "
        "reading (the angle estimator, else the encoder's head), re-plan up to N times "
        "(default 3; 0 = the paper's open loop only)",
    ),
    at_target_tol: float = typer.Option(0.06, "--at-target-tol", help="rad, closed loop"),
    outcome_scale: float = typer.Option(
        0.0,
        "--outcome-scale",
        help="guide the waypoints towards pushes the push-outcome model expects to land within "
        "0.05 rad of the angle read from the target cloud (0 = off)",
    ),
    views: int = typer.Option(
        1,
        "--views",
        help="clouds per observation: 2 adds a second viewpoint, read with the first for the "
        "target angle, which also locates the door frame and widens the clearance test "
        "(1 = the paper's protocol)",
    ),
    mirror: bool = typer.Option(None, "--mirror/--no-mirror", help=MIRROR_HELP),
    surface_check: bool = typer.Option(
        True, "--surface-check/--no-surface-check", help=SURFACE_HELP
    ),
    paper: bool = typer.Option(False, "--paper", help=PAPER_HELP),
    executor: str = typer.Option("tool", "--executor", help=EXECUTOR_HELP),
    plots: Path = typer.Option(Path("outputs/eval"), "--plots", help="PNG directory"),
    out: Path = typer.Option(None, "--out", help="also write the JSON result here"),
    threads: int = typer.Option(2, "--threads"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Table I: |theta_final - theta_target| for diffusion, regression and EBM."""
    from experiments import table1_bidirectional as t1

    if views not in (1, 2):
        raise typer.BadParameter(f"--views must be 1 or 2, got {views}")
    _check_executor(executor)
    b = _bundle(checkpoint, threads)
    if select != "auto" and select not in t1.SELECTIONS:
        raise typer.BadParameter(
            f"unknown selection {select!r}; expected auto or one of {list(t1.SELECTIONS)}"
        )
    o = resolve_protocol(
        "bidirectional", paper, sampler=sampler, steps=steps, candidates=candidates,
        retries=retries,
    )  # fmt: skip
    res = t1.run(
        b,
        episodes,
        seed,
        asset or None,
        o["sampler"],
        o["steps"],
        o["candidates"],
        select,
        plots=plots,
        retries=o["retries"],
        at_target_tol=at_target_tol,
        outcome_scale=outcome_scale,
        views=views,
        mirror=_mirror(b, mirror),
        surface_check=surface_check,
        executor=executor,
    )
    _dump(res, out, as_json, t1.format_table(res))


@app.command("ranking")
def ranking(
    episodes: int = typer.Option(100, "--episodes"),
    seed: int = typer.Option(0, "--seed"),
    asset: list[str] = typer.Option(None, "--asset"),
    checkpoint: Path = typer.Option(None, "--checkpoint"),
    sampler: str = typer.Option("ddim", "--sampler"),
    steps: int = typer.Option(50, "--steps"),
    candidates: int = typer.Option(8, "--candidates"),
    goal: list[str] = typer.Option(
        None, "--goal", help="audit Table II's guided candidates for this goal (repeatable)"
    ),
    scale: float = typer.Option(30.0, "--scale", help="Table II guidance scale (with --goal)"),
    outcome_scale: float = typer.Option(
        None,
        "--outcome-scale",
        help="Table II outcome guidance (with --goal; default: as `dimsam eval guided`)",
    ),
    kinematic: bool = typer.Option(
        True, "--kinematic/--no-kinematic", help="also rank by a kinematic door fed true geometry"
    ),
    save: Path = typer.Option(None, "--save", help="npz of every candidate and its outcome"),
    plot: Path = typer.Option(
        Path("outputs/eval/ranking.png"), "--plot", help="predicted vs executed (PNG)"
    ),
    views: int = typer.Option(
        1, "--views", help="2: the tables' second-view protocol (beyond the paper's)"
    ),
    mirror: bool = typer.Option(None, "--mirror/--no-mirror", help=MIRROR_HELP),
    surface_check: bool = typer.Option(
        None, "--surface-check/--no-surface-check", help=SURFACE_HELP
    ),
    out: Path = typer.Option(None, "--out"),
    threads: int = typer.Option(2, "--threads"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Execute all of Table I's (or, with --goal, Table II's) candidates: what the ranking costs."""
    from experiments import ranking as rk

    _check_goals(goal or [])
    b = _bundle(checkpoint, threads)
    mirror = _mirror(b, mirror)
    try:
        if goal:
            res = [
                rk.run_guided(
                    b, g, episodes, seed, asset or None, scale, sampler, steps, candidates,
                    kinematic=kinematic,
                    save=None if save is None else save.with_name(f"{save.stem}_{g}{save.suffix}"),
                    views=views,
                    mirror=mirror,
                    surface_check=bool(surface_check),  # unset: off, as Table II
                    outcome_scale=guided_outcome_scale(
                        g, False, outcome_scale, b.outcome is not None
                    ),
                )
                for g in goal
            ]  # fmt: skip
            text = "\n\n".join(rk.format_table(r) for r in res)
        else:
            res = rk.run(
                b, episodes, seed, asset or None, sampler, steps, candidates,
                kinematic=kinematic, save=save, plot=plot, views=views, mirror=mirror,
                surface_check=surface_check is not False,  # unset: on, as Table I
            )  # fmt: skip
            text = rk.format_table(res)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    _dump(res, out, as_json, text)


@app.command("rescore")
def rescore(
    saved: list[Path] = typer.Argument(..., help="npz files of `dimsam eval ranking --save F`"),
    checkpoint: Path = typer.Option(None, "--checkpoint"),
    out: Path = typer.Option(None, "--out"),
    threads: int = typer.Option(2, "--threads"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Rescore saved Table I candidates in other door frames (z_1 alone, z_1 + z_T, true)."""
    from experiments import frame_rescore as fr

    for p in saved:
        if not p.is_file():
            raise typer.BadParameter(f"saved audit {p} does not exist")
    b = _bundle(checkpoint, threads)
    try:
        res = fr.run(b, list(saved))
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    _dump(res, out, as_json, fr.format_table(res))


@app.command("guided")
def guided(
    goal: list[str] = typer.Option(
        None, "--goal", help="classifier name (repeatable); default all four"
    ),
    episodes: int = typer.Option(100, "--episodes"),
    seed: int = typer.Option(0, "--seed"),
    scale: float = typer.Option(30.0, "--scale", help="guidance scale (as in docs/RESULTS.md)"),
    asset: list[str] = typer.Option(None, "--asset"),
    checkpoint: Path = typer.Option(None, "--checkpoint"),
    sampler: str = typer.Option(None, "--sampler", help="ddpm | ddim (default ddim)"),
    steps: int = typer.Option(
        None, "--steps", help="denoising steps (default 50 for ddim, the model's 250 for ddpm)"
    ),
    candidates: int = typer.Option(
        None,
        "--candidates",
        help="samples per episode (default 8); among those whose q_1 is clear of the observed "
        "cloud, the best by --select",
    ),
    select: str = typer.Option(
        "auto",
        "--select",
        help="outcome: the push-outcome model's probability of the goal; classifier: the "
        "clean classifier on the sampled z_T; auto: outcome when the checkpoint has it",
    ),
    outcome_scale: float = typer.Option(
        None,
        "--outcome-scale",
        help="also guide the waypoints by the push-outcome model's log-probability of the goal "
        "(beside classifier guidance on z_T at --scale; 0 = off; default: 10 for the opening "
        "goals, 0 for the closing ones and with --paper)",
    ),
    retries: int = typer.Option(
        None,
        "--retries",
        help="also report a closed loop: re-observe, check the goal with the learned "
        "classifier, re-plan up to N times (default 2; 0 = the paper's open-loop protocol only)",
    ),
    views: int = typer.Option(
        1,
        "--views",
        help="clouds per observation: 2 adds a second viewpoint, which also locates the door "
        "frame and widens the clearance test (1 = the paper's protocol)",
    ),
    mirror: bool = typer.Option(None, "--mirror/--no-mirror", help=MIRROR_HELP),
    surface_check: bool = typer.Option(
        False, "--surface-check/--no-surface-check", help=SURFACE_HELP
    ),
    paper: bool = typer.Option(False, "--paper", help=PAPER_HELP),
    executor: str = typer.Option("tool", "--executor", help=EXECUTOR_HELP),
    plots: Path = typer.Option(Path("outputs/eval"), "--plots"),
    out: Path = typer.Option(None, "--out"),
    threads: int = typer.Option(2, "--threads"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Table II: success rate of classifier-guided trajectories per goal predicate."""
    from experiments import table2_guided as t2

    if views not in (1, 2):
        raise typer.BadParameter(f"--views must be 1 or 2, got {views}")
    _check_executor(executor)
    b = _bundle(checkpoint, threads)
    goals = goal or GOALS
    if select != "auto" and select not in t2.SELECTIONS:
        raise typer.BadParameter(
            f"unknown selection {select!r}; expected auto or one of {list(t2.SELECTIONS)}"
        )
    _check_goals(goals)
    o = resolve_protocol(
        "guided", paper, sampler=sampler, steps=steps, candidates=candidates, retries=retries
    )
    res = [
        t2.run(
            b,
            g,
            episodes,
            seed,
            asset or None,
            scale,
            o["sampler"],
            o["steps"],
            o["candidates"],
            plots=plots,
            retries=o["retries"],
            select=select,
            outcome_scale=guided_outcome_scale(g, paper, outcome_scale, b.outcome is not None),
            views=views,
            mirror=_mirror(b, mirror),
            surface_check=surface_check,
            executor=executor,
        )
        for g in goals
    ]
    _dump(res if len(res) > 1 else res[0], out, as_json, t2.format_table(res))


@app.command("bench")
def bench(
    checkpoint: Path = typer.Option(None, "--checkpoint"),
    data: Path = typer.Option(Path("data"), "--data", help="dataset root with a heldout split"),
    threads: int = typer.Option(2, "--threads"),
    out: Path = typer.Option(None, "--out"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Latency / samples-per-second of DDPM-250 vs DDIM, quality, diversity, collision AUROC."""
    from experiments import bench as bm

    b = _bundle(checkpoint, threads)
    res = bm.run(b, data if data.exists() else None)
    lines = [f"{'sampler':8s} {'steps':>5s} {'batch':>5s} {'latency s':>10s} {'samples/s':>10s}"]
    for r in res["latency"]:
        lines.append(
            f"{r['sampler']:8s} {r['steps']:5d} {r['batch']:5d} {r['latency_s']:10.3f} "
            f"{r['samples_per_s']:10.1f}"
        )
    for r in res.get("quality", []):
        lines.append(
            f"quality {r['sampler']}/{r['steps']}: "
            f"mean waypoint error {r['waypoint_error_m_mean']:.4f} m"
        )
    eq = res.get("executed_quality", [])
    for r in eq if isinstance(eq, list) else []:
        lines.append(
            f"executed {r['sampler']}/{r['steps']}: Table I error "
            f"{r['mean_angle_error_rad']:.3f} +- {r['stderr']:.3f} rad "
            f"(median {r['median_angle_error_rad']:.3f}, {r['episodes']} episodes)"
        )
    for r in filter(None, res.get("outcome_scoring", [])):
        lines.append(f"outcome scoring of {r['batch']} candidates: {r['latency_ms']:.2f} ms")
    if "collision" in res:
        lines.append(f"collision: {res['collision']}")
    lines.append(f"diversity: {res['diversity']}")
    _dump(res, out, as_json, "\n".join(lines))
