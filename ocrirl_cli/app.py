"""The `ocrirl` typer application: one subcommand per stage of the card, plus inspect and run."""

from __future__ import annotations

import os
import signal
from typing import Annotated

import typer
from typer.core import TyperGroup, TyperOption

from ocrirl_cli import (
    baseline,
    demos,
    evaluate,
    export,
    extend,
    inspect,
    phase1,
    phase2,
    reproduce,
    run,
    select,
)
from ocrirl_cli.common import State
from stages import __version__

ORDER = (
    "demos",
    "phase1",
    "phase2",
    "select",
    "extend",
    "evaluate",
    "run",
    "reproduce",
    "baseline",
    "inspect",
    "export",
)


if hasattr(TyperOption, "display_type_rich"):  # typer >= 0.2x shows a type for every option
    _display_type = TyperOption.display_type_rich

    def _no_type_for_flags(self: TyperOption, ctx) -> str | None:
        """Flags (--force, --transfer, ...) take no value: show no `<bool>` placeholder."""
        return None if getattr(self, "is_flag", False) else _display_type(self, ctx)

    TyperOption.display_type_rich = _no_type_for_flags


class PipelineOrder(TyperGroup):
    """Lists the subcommands in pipeline order (typer puts command groups such as `demos` last)."""

    def list_commands(self, ctx) -> list[str]:
        names = super().list_commands(ctx)
        return sorted(names, key=lambda n: ORDER.index(n) if n in ORDER else len(ORDER))


app = typer.Typer(
    cls=PipelineOrder,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    help="OCR-IRL: Option Compatible Reward Inverse Reinforcement Learning, one HDF5 artifact per stage.\n\n"
    "demos -> phase1 -> phase2 -> select -> extend -> evaluate; `ocrirl run four-rooms` runs them all.",
)


def version_callback(value: bool) -> None:
    if value:
        typer.echo(f"ocrirl {__version__}")
        raise typer.Exit()


@app.callback()
def main_options(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks of known errors too.")] = False,
    no_progress: Annotated[bool, typer.Option("--no-progress", help="No progress bars on stderr.")] = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=version_callback, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    State.debug = debug or bool(os.environ.get("OCRIRL_DEBUG"))
    State.progress = not no_progress


app.add_typer(demos.app, name="demos")
app.command("phase1")(phase1.command)
app.command("phase2")(phase2.command)
app.command("select")(select.command)
app.command("extend")(extend.command)
app.command("evaluate")(evaluate.command)
app.command("baseline")(baseline.command)
app.command("inspect")(inspect.command)
app.command("export")(export.command)
app.add_typer(run.app, name="run")
app.add_typer(reproduce.app, name="reproduce")


def _terminate(signum, frame) -> None:
    """SIGTERM ends a stage like Ctrl-C: temporary files are removed, nothing is written."""
    raise KeyboardInterrupt


def main() -> None:
    signal.signal(signal.SIGTERM, _terminate)
    app()


if __name__ == "__main__":
    main()
