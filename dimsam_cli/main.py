"""The `dimsam` console entry point.

Each subcommand group lives in `dimsam_cli/commands/<name>.py` and imports its heavy
dependencies (torch, pybullet, ompl) inside the command functions, so `dimsam --help`
stays fast and planner-side commands never pull in torch.
"""

from __future__ import annotations

import typer

from dimsam_cli.commands import info, plan, sim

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
# Register further command groups below, one line each, e.g.:
#   app.add_typer(sim.app, name="sim")


if __name__ == "__main__":  # pragma: no cover
    app()
