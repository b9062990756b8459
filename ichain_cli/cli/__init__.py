"""The `ichain` command line: one typer app; each command parses, calls one library function, prints."""

from __future__ import annotations

import importlib
import sys
from typing import Any

import typer
import typer.core
from threadpoolctl import threadpool_limits

from ichain_cli import __version__
from ichain_cli.cli.common import emit_json, state

_display_type = typer.core.TyperOption.display_type_rich


def _no_flag_type(self: typer.core.TyperOption, ctx: typer.Context) -> str | None:
    """typer 0.29 shows every flag's type as `<bool>`, as if --json took a value: flags show none."""
    return None if self.is_flag else _display_type(self, ctx)


typer.core.TyperOption.display_type_rich = _no_flag_type  # type: ignore[method-assign]


def _version(value: bool) -> None:
    if value:
        print(f"ichain {__version__}")
        raise typer.Exit()


def _root(
    debug: bool = typer.Option(False, "--debug", help="Show the Python traceback of an error."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    state["debug"] = debug
    # ichain's numeric work is many small fits and lookups: BLAS/OpenMP threads gain nothing there, and
    # with another process on the cores their spin-waits made `ichain learn` over 40x slower (10 min vs 14 s)
    threadpool_limits(1)


# Every command and command group, in the order `ichain --help` lists them: (its module, the attribute there, a
# group or not, whether it shows its help when given no arguments). A command's module is imported only when
# that command runs: `ichain learn` never loads the simulators, the planners or Rerun (0.6 s of its start).
_COMMANDS: dict[str, tuple[str, str, bool, bool]] = {
    "record": ("ichain_cli.cli.record", "record", False, True),
    "learn": ("ichain_cli.cli.learning", "learn", False, True),
    "evaluate": ("ichain_cli.cli.learning", "evaluate", False, True),
    "store": ("ichain_cli.cli.learning", "store_app", True, True),
    "plan": ("ichain_cli.cli.planning", "plan", False, True),
    "execute": ("ichain_cli.cli.executing", "execute", False, True),
    "demo": ("ichain_cli.cli.demo", "demo", False, False),
    "inspect": ("ichain_cli.cli.inspect", "inspect", False, True),
    "label": ("ichain_cli.cli.label", "label", False, True),
    "discover": ("ichain_cli.cli.discover", "discover", False, True),
    "logs": ("ichain_cli.cli.logs", "app", True, True),
    "sim": ("ichain_cli.cli.sim", "app", True, True),
    "pipeline": ("ichain_cli.cli.pipeline", "app", True, True),
    "experiment": ("ichain_cli.cli.experiment", "app", True, True),
}


def build_app(only: list[str] | None = None) -> typer.Typer:
    """The `ichain` app with every command, or with the commands `only` names (what `main` runs: the others'
    modules are not imported)."""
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
    app.callback()(_root)
    for name, (module, attribute, group, args_help) in _COMMANDS.items():
        if only is not None and name not in only:
            continue
        target = getattr(importlib.import_module(module), attribute)
        if group:
            app.add_typer(target, name=name)
        else:
            app.command(name=name, no_args_is_help=args_help)(target)
    return app


_full_app: typer.Typer | None = None


def __getattr__(name: str) -> Any:
    """`app`, with every command, built on first use (for tests and `typer.testing.CliRunner`)."""
    global _full_app
    if name == "app":
        if _full_app is None:
            _full_app = build_app()
        return _full_app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main() -> None:
    args = sys.argv[1:]
    if "--debug" in args[1:]:          # --debug anywhere on the line, not only before the command
        args = ["--debug", *(a for a in args if a != "--debug")]
    command = next((a for a in args if not a.startswith("-")), None)
    # one command's modules; none for --version; all for the list of commands or typer's "No such command"
    only = [command] if command in _COMMANDS else [] if command is None and "--version" in args else None
    try:
        build_app(only)(args=args)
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
