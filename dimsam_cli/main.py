"""The `dimsam` console entry point.

Each subcommand group lives in `dimsam_cli/commands/<name>.py` and imports its heavy
dependencies (torch, pybullet, ompl) inside the command functions, so `dimsam --help`
stays fast and planner-side commands never pull in torch.
"""

from __future__ import annotations

import typer

from dimsam_cli.commands import (
    bench,
    cluster,
    demo,
    eval,
    info,
    plan,
    rollouts,
    serve,
    sim,
    train,
)

app = typer.Typer(
    name="dimsam",
    help="Diffusion models as samplers for task and motion planning.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)

app.add_typer(info.app, name="info")
app.add_typer(plan.app, name="plan")
app.add_typer(sim.app, name="sim")
app.command("collect")(sim.collect)
app.add_typer(train.app, name="train")
app.add_typer(eval.app, name="eval")
app.command("rollouts")(rollouts.rollouts)
app.add_typer(serve.app, name="serve")
app.add_typer(cluster.app, name="cluster")
app.add_typer(bench.app, name="bench")
app.add_typer(demo.app, name="demo")


if __name__ == "__main__":  # pragma: no cover
    app()
