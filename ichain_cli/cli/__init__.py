"""The `ichain` command line: one typer app; each command parses, calls one library function, prints."""

from __future__ import annotations

import sys

import typer
import typer.core
from threadpoolctl import threadpool_limits

from ichain_cli import __version__
from ichain_cli.cli import experiment, learning, logs, pipeline, sim
from ichain_cli.cli.demo import demo
from ichain_cli.cli.executing import execute
from ichain_cli.cli.planning import plan
from ichain_cli.cli.inspect import inspect
from ichain_cli.cli.label import label
from ichain_cli.cli.discover import discover
from ichain_cli.cli.common import emit_json, state
from ichain_cli.cli.record import record

_display_type = typer.core.TyperOption.display_type_rich


def _no_flag_type(self: typer.core.TyperOption, ctx: typer.Context) -> str | None:
    """typer 0.29 shows every flag's type as `<bool>`, as if --json took a value: flags show none."""
    return None if self.is_flag else _display_type(self, ctx)


typer.core.TyperOption.display_type_rich = _no_flag_type  # type: ignore[method-assign]

app = typer.Typer(
    name="ichain",
    rich_markup_mode="markdown",
    help="Learn and control objects through other objects, from recorded demonstrations "
         "(Zhou, Burchfiel & Konidaris: interaction chains and graphs of MDPs).\n\n"
         "Start with: ichain record car_game --episodes 2 --out logs/car && ichain logs info logs/car",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        print(f"ichain {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show the Python traceback of an error."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    state["debug"] = debug
    # ichain's numeric work is many small fits and lookups: BLAS/OpenMP threads gain nothing there, and
    # with another process on the cores their spin-waits made `ichain learn` over 40x slower (10 min vs 14 s)
    threadpool_limits(1)


app.command(no_args_is_help=True)(record)
app.command(no_args_is_help=True)(learning.learn)
app.command(no_args_is_help=True)(learning.evaluate)
app.add_typer(learning.store_app, name="store")
app.command(no_args_is_help=True)(plan)
app.command(no_args_is_help=True)(execute)
app.command()(demo)
app.command(no_args_is_help=True)(inspect)
app.command(no_args_is_help=True)(label)
app.command(no_args_is_help=True)(discover)
app.add_typer(logs.app, name="logs")
app.add_typer(sim.app, name="sim")
app.add_typer(pipeline.app, name="pipeline")
app.add_typer(experiment.app, name="experiment")


def main() -> None:
    args = sys.argv[1:]
    if "--debug" in args[1:]:          # --debug anywhere on the line, not only before the command
        args = ["--debug", *(a for a in args if a != "--debug")]
    try:
        app(args=args)
    except SystemExit as done:
        # typer's own errors (an option out of range, an unknown one) end before handles_errors sees the
        # command; under --json they too leave their one JSON object on stdout
        cause = done.__context__
        if isinstance(cause, typer.TyperException) and hasattr(cause, "format_message") and "--json" in args:
            param = getattr(cause, "param", None)
            where = "/".join(param.opts) if param is not None and getattr(param, "opts", None) else None
            what = cause.format_message()
            emit_json({"error": {"message": what, "file": None, "where": where, "hint": "see --help",
                                 "problems": [{"where": where, "what": what, "hint": "see --help"}]},
                       "exit_code": cause.exit_code})
        raise
