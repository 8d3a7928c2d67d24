"""`dimsam eval {bidirectional,guided,ranking,rescore,bench}`: the paper's Table I / II, an
audit of the tables' candidate ranking (and a rescoring of saved candidates in other door
frames), and a sampler benchmark.

The tables sample through a client: in process by default (the service's own engine on the
checkpoint), or against a running service with --service. They run a named protocol
(planner_client.samplers.PROTOCOLS, --protocol); the sampling options only override its
fields.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer

app = typer.Typer(help="Evaluate the learned samplers in simulation (paper Tables I and II).")

GOALS = ["fully_closed", "fully_open", "half_closed", "half_open"]
MIRROR_HELP = (
    "also read every observation through the scene's mirror plane: half the candidates come "
    "from the reflected cloud, and both readings predict each one's outcome (the same single "
    "view; used when the checkpoint declares the plane)"
)
SURFACE_HELP = (
    "among candidates whose q_1 is clear of the observed cloud, prefer those whose q_1 also "
    "keeps 3 cm off the complete surface the decoder reconstructs from z_1 (the partial cloud "
    "misses the door's hidden side)"
)
PROTOCOL_HELP = (
    "named protocol: headline (the README's figures), paper (one DDPM-250 sample per "
    "episode, open loop), two-view (headline with a second viewpoint); options given "
    "explicitly override its fields"
)
PAPER_HELP = "shorthand for --protocol paper"
SERVICE_HELP = (
    "sample through a running service: http://HOST:PORT or zenoh/tcp/HOST:PORT (token from "
    "DIMSAM_API_TOKEN); default: in process, the service's engine on --checkpoint"
)
EXECUTOR_HELP = (
    "tool: the floating tool teleported to q_1 (the tables' default); arm: the Panda on its "
    "rail executes every push (checked IK over the waypoints, an RRTConnect approach around "
    "the observed cloud, physics), as the paper's Table III does, falling back on the next "
    "candidates when it cannot plan the pick"
)


# options the table commands share (typer reads each declaration per command)
EPISODES = typer.Option(100, "--episodes")
SEED = typer.Option(0, "--seed")
ASSETS = typer.Option(None, "--asset", help="URDF path (repeatable); default held-out assets")
PROTOCOL = typer.Option("headline", "--protocol", help=PROTOCOL_HELP)
PAPER = typer.Option(False, "--paper", help=PAPER_HELP)
SERVICE = typer.Option(None, "--service", help=SERVICE_HELP)
CHECKPOINT = typer.Option(
    None, "--checkpoint", help="bundle dir, in process (default checkpoints/microwave)"
)
SAMPLER = typer.Option(None, "--sampler", help="ddpm | ddim")
STEPS = typer.Option(
    None, "--steps", help="denoising steps (a sampler given alone: 50 for ddim, 250 ddpm)"
)
CANDIDATES = typer.Option(None, "--candidates", help="samples per episode")
VIEWS = typer.Option(None, "--views", help="clouds per observation: 1 or 2")
MIRROR = typer.Option(None, "--mirror/--no-mirror", help=MIRROR_HELP)
SURFACE = typer.Option(None, "--surface-check/--no-surface-check", help=SURFACE_HELP)
EXECUTOR = typer.Option("tool", "--executor", help=EXECUTOR_HELP)
PLOTS = typer.Option(Path("outputs/eval"), "--plots", help="PNG directory")
OUT = typer.Option(None, "--out", help="also write the JSON result here")
THREADS = typer.Option(2, "--threads")
AS_JSON = typer.Option(False, "--json")


def _protocol(name: str, paper: bool) -> Any:
    from planner_client.samplers import get_protocol

    try:
        return get_protocol("paper" if paper else name)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--protocol") from e


# protocol fields set by an option of another name
OPTION_OF = {"opening_outcome_scale": "--outcome-scale", "closing_outcome_scale": "--outcome-scale"}


def _override(cfg: Any, **given: Any) -> Any:
    """The protocol decision `cfg` with the options given (not None); a bad value is a
    BadParameter naming its option."""
    from pydantic import ValidationError

    from planner_client.samplers import overridden

    try:
        return overridden(cfg, **given)
    except ValidationError as e:
        err = e.errors()[0]
        name = str(err["loc"][0]) if err["loc"] else ""
        hint = OPTION_OF.get(name, "--" + name.replace("_", "-")) if name else None
        raise typer.BadParameter(err["msg"], param_hint=hint) from e


def _check_mirror(client: Any, mirror: bool | None) -> None:
    """An explicit --mirror needs a checkpoint that declares the mirror plane (the protocol's
    default mirror is used only where it does)."""
    if mirror and client.models().mirror_plane_x is None:
        raise typer.BadParameter(
            "the served checkpoint declares no mirror plane (encoder mirror_plane_x)",
            param_hint="--mirror",
        )


# Table III's rows (experiments.table3_tamp.ROWS)
TAMP_ROWS = (
    "Close",
    "Close c*",
    "Stow-Close",
    "Stow-Close c*",
    "Stow-Close-B c*",
    "Stow-Close-B",
)

# how long a --service may take to report ready (it may still be loading its models)
READY_TIMEOUT_S = 30.0


def connect(service: str | None, checkpoint: Path | None, threads: int) -> Any:
    """A sampler client: in process on `checkpoint` (None: the committed one), or the
    service at `service` (http://HOST:PORT, or zenoh/ENDPOINT such as zenoh/tcp/HOST:7447)."""
    if service is None:
        import torch

        from services.inprocess import InProcessSamplerClient

        torch.set_num_threads(threads)
        return InProcessSamplerClient.from_pretrained(checkpoint)
    if checkpoint is not None:
        raise typer.BadParameter(
            "the checkpoint is the service's when --service is given", param_hint="--checkpoint"
        )
    from shared_schemas.client import SamplerError

    token = os.environ.get("DIMSAM_API_TOKEN") or None
    try:
        if service.startswith(("http://", "https://")):
            from planner_client.clients import HttpSamplerClient

            client: Any = HttpSamplerClient(service, token=token, timeout=600.0)
            client.wait_ready(timeout=READY_TIMEOUT_S)
            return client
        if service.startswith("zenoh/"):
            from planner_client.clients import ZenohSamplerClient

            client = ZenohSamplerClient(service.removeprefix("zenoh/"), token=token, timeout=600.0)
            client.models()  # a zenoh get nobody answers is an error, not an empty reply
            return client
    except SamplerError as e:
        raise typer.BadParameter(
            f"cannot use the service at {service}: {e}", param_hint="--service"
        ) from e
    raise typer.BadParameter(
        f"expected http://HOST:PORT or zenoh/tcp/HOST:PORT, got {service!r}", param_hint="--service"
    )


@contextmanager
def clear_errors() -> Iterator[None]:
    """A table's bad input as a BadParameter (exit 2), a failed service call as one line on
    stderr and exit 1: never a traceback."""
    from shared_schemas.client import SamplerError

    try:
        yield
    except SamplerError as e:
        typer.echo(f"error: the sampler service failed: {e}", err=True)
        raise typer.Exit(1) from e
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e


def _check_goals(goals: list[str]) -> None:
    for g in goals:
        if g not in GOALS:
            raise typer.BadParameter(f"unknown goal {g!r}; expected one of {GOALS}")


def _check_executor(executor: str) -> None:
    if executor not in ("tool", "arm"):
        raise typer.BadParameter(f"--executor must be tool or arm, got {executor!r}")


def _dump(res: Any, out: Path | None, as_json: bool, text: str) -> None:
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=2, default=str))
    if as_json:
        typer.echo(json.dumps(res, indent=2, default=str))
    else:
        typer.echo(text)


def _bundle(checkpoint: Path | None, threads: int):
    import torch

    torch.set_num_threads(threads)
    from services.models.bundle import ModelBundle

    return ModelBundle.from_pretrained(checkpoint)


@app.command("bidirectional")
def bidirectional(
    episodes: int = EPISODES,
    seed: int = SEED,
    asset: list[str] = ASSETS,
    protocol: str = PROTOCOL,
    paper: bool = PAPER,
    service: str = SERVICE,
    checkpoint: Path = CHECKPOINT,
    sampler: str = SAMPLER,
    steps: int = STEPS,
    candidates: int = CANDIDATES,
    select: str = typer.Option(
        None,
        "--select",
        help="outcome: the clear candidate the push-outcome model expects nearest the target; "
        "clearance: the first clear one; medoid; auto: outcome when the checkpoint has it",
    ),
    retries: int = typer.Option(
        None,
        "--retries",
        help="closed loop: re-observe, test 'at target' with the learned angle reading, "
        "re-plan up to N times (0 = the paper's open loop only)",
    ),
    at_target_tol: float = typer.Option(None, "--at-target-tol", help="rad, closed loop"),
    outcome_scale: float = typer.Option(
        None,
        "--outcome-scale",
        help="guide the waypoints towards pushes the push-outcome model expects to end at the "
        "angle read from the target cloud (0 = off)",
    ),
    views: int = VIEWS,
    mirror: bool = MIRROR,
    surface_check: bool = SURFACE,
    executor: str = EXECUTOR,
    plots: Path = PLOTS,
    out: Path = OUT,
    threads: int = THREADS,
    as_json: bool = AS_JSON,
) -> None:
    """Table I: |theta_final - theta_target| for diffusion, regression and EBM."""
    from experiments import table1_bidirectional as t1

    _check_executor(executor)
    named = _protocol(protocol, paper)
    decision = _override(
        named.bidirectional, sampler=sampler, steps=steps, candidates=candidates,
        select=select, retries=retries, at_target_tol=at_target_tol,
        outcome_scale=outcome_scale, views=views, mirror=mirror, surface_check=surface_check,
    )  # fmt: skip
    cfg = t1.Table1Config(
        episodes=episodes,
        seed=seed,
        assets=asset or None,
        protocol=named.model_copy(update={"bidirectional": decision}),
        executor=executor,
        plots=plots,
    )
    client = connect(service, checkpoint, threads)
    _check_mirror(client, mirror)
    with clear_errors():
        res = t1.run(client, cfg)
    _dump(res, out, as_json, t1.format_table(res))


@app.command("guided")
def guided(
    goal: list[str] = typer.Option(
        None, "--goal", help="classifier name (repeatable); default all four"
    ),
    episodes: int = EPISODES,
    seed: int = SEED,
    asset: list[str] = ASSETS,
    protocol: str = PROTOCOL,
    paper: bool = PAPER,
    service: str = SERVICE,
    checkpoint: Path = CHECKPOINT,
    scale: float = typer.Option(None, "--scale", help="classifier-guidance scale on z_T"),
    sampler: str = SAMPLER,
    steps: int = STEPS,
    candidates: int = CANDIDATES,
    select: str = typer.Option(
        None,
        "--select",
        help="outcome: the push-outcome model's log-probability of the goal; classifier: the "
        "clean classifier on the sampled z_T; auto: outcome when the checkpoint has it",
    ),
    outcome_scale: float = typer.Option(
        None,
        "--outcome-scale",
        help="guide the waypoints by the push-outcome model's log-probability of the goal, for "
        "every goal (default: the protocol's, 10 for the opening goals and 0 for the closing "
        "ones in the headline)",
    ),
    retries: int = typer.Option(
        None,
        "--retries",
        help="closed loop: re-observe, check the goal with the learned classifier, re-plan up "
        "to N times (0 = the paper's open loop only)",
    ),
    views: int = VIEWS,
    mirror: bool = MIRROR,
    surface_check: bool = SURFACE,
    executor: str = EXECUTOR,
    plots: Path = PLOTS,
    out: Path = OUT,
    threads: int = THREADS,
    as_json: bool = AS_JSON,
) -> None:
    """Table II: success rate of classifier-guided trajectories per goal predicate."""
    from experiments import table2_guided as t2

    _check_executor(executor)
    goals = goal or GOALS
    _check_goals(goals)
    named = _protocol(protocol, paper)
    decision = _override(
        named.guided, sampler=sampler, steps=steps, candidates=candidates, select=select,
        retries=retries, views=views, mirror=mirror, surface_check=surface_check, scale=scale,
        opening_outcome_scale=outcome_scale, closing_outcome_scale=outcome_scale,
    )  # fmt: skip
    named = named.model_copy(update={"guided": decision})
    client = connect(service, checkpoint, threads)
    _check_mirror(client, mirror)
    res = []
    for g in goals:
        cfg = t2.Table2Config(
            goal=g, episodes=episodes, seed=seed, assets=asset or None, protocol=named,
            executor=executor, plots=plots,
        )  # fmt: skip
        with clear_errors():
            res.append(t2.run(client, cfg))
    _dump(res if len(res) > 1 else res[0], out, as_json, t2.format_table(res))


@app.command("ranking")
def ranking(
    episodes: int = EPISODES,
    seed: int = SEED,
    asset: list[str] = ASSETS,
    goal: list[str] = typer.Option(
        None, "--goal", help="audit Table II's guided candidates for this goal (repeatable)"
    ),
    protocol: str = PROTOCOL,
    service: str = SERVICE,
    checkpoint: Path = CHECKPOINT,
    sampler: str = SAMPLER,
    steps: int = STEPS,
    candidates: int = typer.Option(None, "--candidates", help="samples per episode (>= 2)"),
    views: int = VIEWS,
    mirror: bool = MIRROR,
    surface_check: bool = SURFACE,
    scale: float = typer.Option(None, "--scale", help="Table II's guidance scale (with --goal)"),
    outcome_scale: float = typer.Option(
        None, "--outcome-scale", help="outcome guidance, every goal (Table I: towards the target)"
    ),
    kinematic: bool = typer.Option(
        True, "--kinematic/--no-kinematic", help="also rank by a kinematic door fed true geometry"
    ),
    save: Path = typer.Option(None, "--save", help="npz of every candidate and its outcome"),
    plot: Path = typer.Option(
        Path("outputs/eval/ranking.png"), "--plot", help="predicted vs executed (PNG)"
    ),
    out: Path = OUT,
    threads: int = THREADS,
    as_json: bool = AS_JSON,
) -> None:
    """Execute all of Table I's (or, with --goal, Table II's) candidates: what the ranking costs.
    The candidates are the tables' own (same protocol, episodes and seeds), without closed
    loops."""
    from experiments import ranking as rk

    _check_goals(goal or [])
    named = _protocol(protocol, False)
    shared = dict(
        sampler=sampler, steps=steps, candidates=candidates, views=views, mirror=mirror,
        surface_check=surface_check,
    )  # fmt: skip
    named = named.model_copy(
        update={
            "bidirectional": _override(named.bidirectional, **shared, outcome_scale=outcome_scale),
            "guided": _override(
                named.guided,
                **shared,
                scale=scale,
                opening_outcome_scale=outcome_scale,
                closing_outcome_scale=outcome_scale,
            ),  # fmt: skip
        }
    )
    client = connect(service, checkpoint, threads)
    _check_mirror(client, mirror)

    def saved(g: str) -> Path | None:
        return None if save is None else save.with_name(f"{save.stem}_{g}{save.suffix}")

    with clear_errors():
        if goal:
            res: Any = [
                rk.run_guided(
                    client,
                    rk.AuditConfig(
                        episodes=episodes, seed=seed, assets=asset or None, protocol=named,
                        kinematic=kinematic, goal=g,
                        save=saved(g),
                    ),
                )
                for g in goal
            ]  # fmt: skip
            text = "\n\n".join(rk.format_table(r) for r in res)
        else:
            res = rk.run(
                client,
                rk.AuditConfig(
                    episodes=episodes, seed=seed, assets=asset or None, protocol=named,
                    kinematic=kinematic, save=save, plot=plot,
                ),
            )  # fmt: skip
            text = rk.format_table(res)
    _dump(res, out, as_json, text)


@app.command("rescore")
def rescore(
    saved: list[Path] = typer.Argument(..., help="npz files of `dimsam eval ranking --save F`"),
    checkpoint: Path = CHECKPOINT,
    out: Path = OUT,
    threads: int = THREADS,
    as_json: bool = AS_JSON,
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


@app.command("bench")
def bench(
    checkpoint: Path = CHECKPOINT,
    data: Path = typer.Option(Path("data"), "--data", help="dataset root with a heldout split"),
    threads: int = THREADS,
    out: Path = OUT,
    as_json: bool = AS_JSON,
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


@app.command("collision")
def collision(
    data: Path = typer.Option(
        Path("data/collision"), "--data", help="dataset root with collision labels"
    ),
    split: str = typer.Option("heldout", "--split", help="split whose labels are scored"),
    checkpoint: Path = typer.Option(
        Path("checkpoints/microwave"), "--checkpoint", help="bundle dir: its encoder, collision"
    ),
    compare: list[Path] = typer.Option(
        [], "--compare", help="another collision component dir to score beside it (repeatable)"
    ),
    threads: int = THREADS,
    out: Path = OUT,
    as_json: bool = AS_JSON,
) -> None:
    """Collision models per obstacle kind (door_sweep, around, cavity): accuracy, AUROC,
    precision, recall on a split's collision labels (experiments/collision_eval.py)."""
    import torch

    from experiments import collision_eval as ce

    torch.set_num_threads(threads)
    models = {str(checkpoint / "collision"): checkpoint / "collision"}
    models.update({str(p): p for p in compare})
    try:
        res = ce.run(data, models, checkpoint / "encoder", split)
    except (ValueError, FileNotFoundError) as e:
        raise typer.BadParameter(str(e)) from e
    _dump(res, out, as_json, ce.format_table(res))


def _served(service: str | None, checkpoint: Path | None, threads: int, run: Any) -> Any:
    """`run(client)` against a client from `connect`, its errors made clear, the client
    closed after."""
    client = connect(service, checkpoint, threads)
    try:
        with clear_errors():
            return run(client)
    finally:
        client.close()


@app.command("collision-stowed")
def collision_stowed(
    task: str = typer.Option("stow-close", "--task", help="a task that stows a box"),
    seeds: str = typer.Option("0,1,2", "--seeds", help="comma-separated task seeds"),
    stows: int = typer.Option(3, "--stows", help="stow-pose calls at the observed state"),
    pushes: int = typer.Option(4, "--pushes", help="pushes of each kind (guided, forward)"),
    service: str = SERVICE,
    checkpoint: Path = CHECKPOINT,
    threads: int = THREADS,
    out: Path = OUT,
    as_json: bool = AS_JSON,
) -> None:
    """The learned collision check against a box the planner stows in the cavity, at encoded
    and at DiffPush-sampled states, beside the simulator's truth
    (experiments/collision_stowed.py)."""
    from experiments import collision_stowed as cs
    from sim.tasks import check_task

    try:
        seed_list = tuple(int(s) for s in seeds.split(",") if s.strip())
    except ValueError as e:
        raise typer.BadParameter(f"expected integers, got {seeds!r}", param_hint="--seeds") from e
    with clear_errors():
        check_task(task)
        cfg = cs.CollisionStowedConfig(task=task, seeds=seed_list, stows=stows, pushes=pushes)
    res = _served(service, checkpoint, threads, lambda client: cs.run(client, cfg))
    _dump(res, out, as_json, cs.format_table(res))


@app.command("collision-pushes")
def collision_pushes(
    task: list[str] = typer.Option(
        None,
        "--task",
        help="score only this task's cases (repeatable; default all: close towards "
        "fully_closed, stow-close-b towards fully_open, stow-close towards both)",
    ),
    seeds: str = typer.Option("0-23", "--seeds", help="task seeds: A-B (inclusive) or a,b,c"),
    candidates: int = typer.Option(
        6, "--candidates", help="preferred candidates of the decision taken (p_goal >= 0.5)"
    ),
    service: str = SERVICE,
    checkpoint: Path = CHECKPOINT,
    threads: int = THREADS,
    out: Path = OUT,
    as_json: bool = AS_JSON,
) -> None:
    """The learned cfree-push check (push rule, and the per-state rule before it) against
    each task's known box, with the task's design as truth: catches on Close and
    Stow-Close-B, false alarms on Stow-Close (experiments/collision_pushes.py)."""
    from experiments import collision_pushes as cp
    from sim.tasks import check_task

    try:
        for t in task or []:
            check_task(t)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--task") from e
    try:
        seed_list = cp.parse_seeds(seeds)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--seeds") from e
    cases = tuple(c for c in cp.DEFAULT_CASES if not task or c[0] in task)
    with clear_errors():
        cfg = cp.CollisionPushesConfig(cases=cases, seeds=seed_list, candidates=candidates)
    res = _served(service, checkpoint, threads, lambda client: cp.run(client, cfg))
    _dump(res, out, as_json, cp.format_table(res))


@app.command("tamp")
def tamp(
    runs: int = typer.Option(15, min=1, help="seeded runs per row"),
    seed: int = typer.Option(0, min=0, help="run k uses task seed SEED + k"),
    rows: list[str] = typer.Option(
        None, "--row", help="rows to run (repeat; default all): " + ", ".join(TAMP_ROWS)
    ),
    max_time: float = typer.Option(120.0, help="planning limit per run, s"),
    replans: int = typer.Option(
        2, min=0, help="after executing, look again and re-plan at most this often"
    ),
    service: str | None = SERVICE,
    out: Path | None = typer.Option(None, help="folder for the GIFs and per-run JSON"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Table III: plan and execute the microwave tasks (Close, Stow-Close, Stow-Close-B; with
    conditional and rejection sampling) over seeded runs, against a sampler service (the one
    given, else a local one started for the run)."""
    from rich.progress import Progress

    from dimsam_cli.commands.tamp import dump, service_client
    from experiments.table3_tamp import Table3Config, markdown, run

    with clear_errors():
        cfg = Table3Config(runs=runs, seed=seed, rows=tuple(rows or TAMP_ROWS),
                           max_time=max_time, out=out, replans=replans)  # fmt: skip
    with service_client(service) as client, clear_errors(), Progress(transient=True) as bar:
        task = bar.add_task("table III", total=runs * len(cfg.rows))

        def tick(name: str, k: int, n: int) -> None:
            bar.update(task, advance=1 if k or name != cfg.rows[0] else 0,
                       description=f"{name} run {k + 1}/{n}")  # fmt: skip

        res = run(client, cfg, tick)
    dump(res, as_json, markdown(res), None if out is None else out / "table3.json")
