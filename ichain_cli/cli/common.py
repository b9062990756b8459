"""What every command shares: the --debug switch, error mapping, JSON output and the stderr console."""

from __future__ import annotations

import contextlib
import functools
import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

from ichain_cli.errors import EXIT_INTERRUPTED, IchainError, UsageError

F = TypeVar("F", bound=Callable[..., Any])

err_console = Console(stderr=True, highlight=False, soft_wrap=True)
out_console = Console(highlight=False, soft_wrap=True)
state = {"debug": False}


def handles_errors(fn: F) -> F:
    """The one place IchainErrors become a one-line message and their exit code (2: bad input).

    With --debug the traceback is printed too. Anything else is a bug and keeps its traceback. Under
    --json the error is also the one JSON object on stdout, `{"error": {...}, "exit_code": N}`
    (docs/cli.md), so a script reading stdout is never left with nothing.
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except IchainError as err:
            if state["debug"]:
                err_console.print_exception()
            print(f"error: {err}", file=sys.stderr)
            if kwargs.get("json_out"):
                emit_json({"error": err.as_json(), "exit_code": err.exit_code})
            raise typer.Exit(err.exit_code) from None
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            raise typer.Exit(EXIT_INTERRUPTED) from None

    return wrapper  # type: ignore[return-value]


def emit_json(payload: dict[str, Any]) -> None:
    """The one JSON object a --json run prints on stdout."""
    sys.stdout.write(json.dumps(payload, indent=2, default=str) + "\n")
    sys.stdout.flush()


JsonOption = typer.Option(False, "--json", help="Print one JSON object on stdout instead of human output.")
RecoverOption = typer.Option(
    False, "--recover", help="Read what a damaged log still holds (chunk by chunk past a damaged chunk; up to the "
                             "damage in a file without footer) and say how many messages were kept and lost.")


def progress_bar(quiet: bool) -> Progress | StageLines:
    """A progress bar on stderr for long work, gone when done (and absent in --json runs); on a stderr that is
    not a terminal (a pipe, a log file) one line per stage instead (a live bar there printed blank lines)."""
    if not quiet and not err_console.is_terminal:
        return StageLines()
    return Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    console=err_console, disable=quiet, transient=True)


@contextlib.contextmanager
def stage(description: str, quiet: bool) -> Iterator[None]:
    """One piece of work without steps to count, on stderr: a spinner with `description` in a terminal, a
    line when it ends elsewhere (`regressing the goals: done in 2.1 s`); nothing when `quiet` or on error."""
    if quiet:
        yield
        return
    if err_console.is_terminal:
        with err_console.status(description):
            yield
        return
    start = time.perf_counter()
    yield
    err_console.print(f"{description}: done in {time.perf_counter() - start:.1f} s", markup=False)


class StageLines:
    """The part of rich's Progress that ichain's commands use, as one line per stage on stderr when it ends:
    `fitting: 8 of 8 in 8.9 s` — for stages of at least MIN_S seconds (a quick one is no news, and a
    one-line error stays one line)."""

    MIN_S = 1.0

    def __init__(self) -> None:
        self._tasks: dict[int, dict[str, Any]] = {}

    def __enter__(self) -> StageLines:
        return self

    def __exit__(self, kind: type[BaseException] | None, *_: object) -> None:
        for task in list(self._tasks):      # a stage cut short by an error says nothing: the error says it
            if kind is None:
                self._end(task)

    def add_task(self, description: str, total: float | None = None, **_: Any) -> int:
        task = len(self._tasks)
        self._tasks[task] = {"name": description, "total": total, "done": 0.0, "start": time.perf_counter()}
        return task

    def advance(self, task: int, advance: float = 1) -> None:
        self.update(task, advance=advance)

    def update(self, task: int, *, advance: float | None = None, completed: float | None = None,
               total: float | None = None, **_: Any) -> None:
        state = self._tasks.get(task)
        if state is None:
            return
        state["done"] = completed if completed is not None else state["done"] + (advance or 0)
        state["total"] = total if total is not None else state["total"]
        if state["total"] is not None and state["done"] >= state["total"]:
            self._end(task)

    def _end(self, task: int) -> None:
        state = self._tasks.pop(task, None)
        if state is None:
            return
        seconds = time.perf_counter() - state["start"]
        if seconds >= self.MIN_S:
            of = f" of {state['total']:g}" if state["total"] is not None else ""
            err_console.print(f"{state['name']}: {state['done']:g}{of} in {seconds:.1f} s", markup=False)


def serve_until_interrupted(url: str | None, what: str) -> None:
    """Keep served recordings up for late viewers, after the command has reported; Ctrl-C ends it."""
    err_console.print(f"serving {what} at {url} (view with: rerun {url}); Ctrl-C to stop")
    with contextlib.suppress(KeyboardInterrupt):
        while True:
            time.sleep(3600)


def pipeline_of_log(path: Any, given: str | None, *, recover: bool = False) -> Any:
    """The pipeline to read a log with: the one given; else the one an ichain-log/1 log names; else the one
    built-in pipeline whose `sources:` topics the log has (a ROS 2 bag of a built-in domain)."""
    from ichain_cli.logs.reader import read_raw
    from ichain_cli.resources import builtin_pipelines
    from ichain_cli.spec import load_pipeline

    if given:
        return load_pipeline(given)
    raw = read_raw(path, recover=recover)
    named = (raw.metadata or {}).get("pipeline")
    if named:
        return load_pipeline(named)
    topics = {name for name, topic in raw.topics.items() if topic.count}
    mapped = [p for p in map(load_pipeline, builtin_pipelines().values()) if p.sources and p.source_topics <= topics]
    if len(mapped) == 1:
        return mapped[0]
    raise UsageError("the log names no pipeline (it is not ichain-log/1) and its topics match "
                     f"{'no' if not mapped else 'more than one'} built-in sources: mapping", where=str(path),
                     hint="give one with --pipeline")


def writable_output(path: Path, option: str) -> Path:
    """`path` as a file this command can write, checked before any work: not a folder, in a folder that can
    take a new file (made if missing). Otherwise a UsageError naming the option — not a traceback once the
    work is done."""
    if path.is_dir():
        raise UsageError(f"{path} is a folder; a file name is needed", where=option, hint=f"e.g. {path / 'out'}")
    probe = path.parent / f".{path.name}.{os.getpid()}.probe"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(probe, "wb"):
            pass
        probe.unlink()
    except OSError as err:
        raise UsageError(f"cannot write {path}: {err.strerror or err}", where=option) from err
    return path
