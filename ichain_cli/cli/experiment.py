"""`ichain experiment`: the paper's claims measured — factored against monolithic, and transfer to a changed game."""

from __future__ import annotations

import contextlib
import json
import shlex
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer

from ichain_cli.cli.runs import sigterm_interrupts
from ichain_cli.cli.common import JsonOption, emit_json, err_console, handles_errors, out_console, progress_bar
from ichain_cli.errors import UsageError
from ichain_cli.experiments.grid import (
    BASE_STEPS,
    CHANGES,
    METHODS,
    QUICK_STEPS,
    QUICK_TRANSFER_LOGS,
    SAMPLE_STEPS,
    TRANSFER_LOGS,
    Game,
    Progress,
    Track,
    check_game,
    check_methods,
    experiment_tracks,
    sample_efficiency,
    transfer,
)
from ichain_cli.experiments.report import (
    EXPERIMENTS,
    LABELS,
    check_rows,
    payload,
    report,
    results_stem,
    rows_of,
    write_text,
)
from ichain_cli.spec import Pipeline, load_pipeline

app = typer.Typer(rich_markup_mode="markdown", no_args_is_help=True, help=(
    "The paper's claims measured on the car game: factored models against monolithic ones on the same data "
    "budget (sample-efficiency), and relearning one edge of a changed game against relearning everything "
    "(transfer). Each writes its rows (JSON), a table (markdown) and a plot (PNG, with the `report` extra) "
    "into --out."))

OutOption = typer.Option(Path("out/experiments"), "--out", "-o", help="Folder for the results (and work/: the logs "
                                                                     "and stores each point learned).")
QuickOption = typer.Option(False, "--quick", help="A reduced grid (one seed, two budgets, the bundled tracks): a few "
                                                  "minutes, to see it work.")
SeedsOption = typer.Option(None, "--seeds", min=1, help="Seeds per point, 0..N-1 (default 5; 1 with --quick).")
MethodOption = typer.Option(None, "--method", metavar="|".join(METHODS),
                            help="Only these methods (repeatable; default all): factored (ichain's chain), monolithic "
                                 "(one inverse of the whole chain), bc (behaviour cloning).")
RandomTracksOption = typer.Option(None, "--random-tracks", min=0, help="Random tracks beside the bundled ones "
                                                                       "(default 2; 0 with --quick).")
JobsOption = typer.Option(1, "--jobs", "-j", min=1, help="Points run in this many processes at once.")
SimOption = typer.Option(None, "--sim", help="Run on this car game instead of the built-in: package.module:Class of a "
                                            "simulator of the car_game pipeline (a CarGame subclass: its "
                                            "demonstrators record the logs each method learns from).")


def _budgets(text: str | None, default: tuple[int, ...], option: str) -> tuple[int, ...]:
    if text is None:
        return default
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError as err:
        raise UsageError(f"{text!r} is not a comma-separated list of whole numbers", where=option,
                         hint="e.g. 50,100,200") from err
    if not values or any(v < 0 for v in values):
        raise UsageError(f"{text!r}: give one or more numbers >= 0", where=option, hint="e.g. 50,100,200")
    return values


def _finish(experiment: str, rows: list[dict[str, Any]], out: Path, extra: dict[str, Any], json_out: bool,
            seconds: float) -> None:
    made = report(experiment, rows, out, extra)
    if json_out:
        emit_json({"experiment": experiment, **extra, "rows": rows, "reach": made["reach"], "plot": made["plot"],
                   "table": made["table"], "wall_s": seconds})
        return
    key = EXPERIMENTS[experiment][0]
    out_console.print(f"{'method':<20} {key:>6} {'median error':>13} {'quartiles':>13} {'finished':>9}")
    for s in made["summary"]:
        quartiles = "-" if s["seeds"] < 2 or s["q1_error_px"] is None or s["q3_error_px"] is None else \
            f"{s['q1_error_px']:.2f}-{s['q3_error_px']:.2f}"
        median = "-" if s["median_error_px"] is None else f"{s['median_error_px']:.3f} px"
        out_console.print(f"{LABELS.get(s['method'], s['method']):<20} {s[key]:>6} {median:>13} {quartiles:>13} "
                          f"{100 * s['finished']:>8.0f}%")
    for method, budget in made["reach"].items():
        out_console.print(f"{LABELS.get(method, method)} reaches 0.79 px on every bundled track "
                          + (f"from {budget} {key}" if budget is not None else "at no budget run"))
    err_console.print(f"wrote {made['table']}" + (f" and {made['plot']}" if made["plot"] else
                      " (no plot: matplotlib is missing; pip install 'ichain[report]')") + f" in {seconds:.0f} s")


@contextlib.contextmanager
def _partial(experiment: str, out: Path, extra: dict[str, Any], bar: Any, points: int) -> Iterator[Progress]:
    """The experiment's progress: the bar advanced per point, and the rows so far kept in
    `<stem>.partial.json` (atomically, after every point), removed once the run is complete — an interrupted
    run keeps what it did, and `ichain experiment report` draws it."""
    partial = out / f"{results_stem(experiment, extra)}.partial.json"
    task = bar.add_task(experiment, total=points)
    done: list[dict[str, Any]] = []

    def progress(text: str, rows: list[dict[str, Any]]) -> None:
        done.extend(rows)
        out.mkdir(parents=True, exist_ok=True)
        write_text(partial, json.dumps(payload(experiment, done, **extra, partial=True), default=str) + "\n")
        bar.update(task, advance=1, description=f"{experiment}: {text}")

    yield progress
    partial.unlink(missing_ok=True)


def _setup(quick: bool, method: list[str] | None, sim: str | None, random_tracks: int | None, seeds: int | None
           ) -> tuple[Pipeline, Game, tuple[str, ...], list[Track], list[int]]:
    """What both experiments run: the pipeline, the game (checked), the methods, the tracks and the seeds, with
    --quick's defaults (one seed, the bundled tracks) where the options are not given."""
    methods = check_methods(method or METHODS)
    p = load_pipeline("car_game")
    game = Game(sim)
    check_game(p, game)
    tracks = experiment_tracks(p, random_tracks if random_tracks is not None else (0 if quick else 2))
    return p, game, methods, tracks, list(range(seeds or (1 if quick else 5)))


def _command(ctx: typer.Context) -> str:
    """The command line that reruns this experiment: its options that differ from their defaults (not --json)."""
    parts = ["ichain", *ctx.command_path.split()[1:]]
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if param.name == "json_out" or value is None or value == param.default or value in ([], ()):
            continue
        opt = param.opts[0]
        if getattr(param, "is_flag", False):
            parts.append(opt)
        else:
            for v in value if isinstance(value, (list, tuple)) else [value]:
                parts += [opt, shlex.quote(str(v))]
    return " ".join(parts)


@app.command("sample-efficiency")
@handles_errors
def sample_efficiency_cmd(
    ctx: typer.Context,
    quick: bool = QuickOption,
    seeds: int = SeedsOption,
    steps: str = typer.Option(None, "--steps", help="Data budgets, comma-separated control steps (default "
                                                    + ",".join(map(str, SAMPLE_STEPS)) + "; "
                                                    + ",".join(map(str, QUICK_STEPS)) + " with --quick)."),
    method: list[str] = MethodOption,
    random_tracks: int = RandomTracksOption,
    sim: str = SimOption,
    jobs: int = JobsOption,
    out: Path = OutOption,
    json_out: bool = JsonOption,
) -> None:
    """Tracking error against the number of demonstration steps: factored against monolithic.

    For each budget of N control steps and each seed: the factored method learns its store from N/2 steps
    of robot self-play and N/2 of human driving (as the paper's Sect. 5.1) and follows each track with the
    chain controller; the monolithic inverse and behaviour cloning learn from N steps of end-to-end logs
    (the robot babbling while the car moves). Every method then follows the bundled tracks (and random
    ones) in the same closed loop; the table gives the median error over seeds and the budget at which
    each method reaches the paper's 0.79 px.

    Example: ichain experiment sample-efficiency --quick --out out/experiments
    """
    budgets = _budgets(steps, QUICK_STEPS if quick else SAMPLE_STEPS, "--steps")
    if min(budgets) < 2:
        raise UsageError(f"a budget of {min(budgets)} steps leaves the factored method's two kinds of "
                         "demonstration nothing", where="--steps", hint="budgets of 2 steps or more")
    p, game, methods, tracks, seed_list = _setup(quick, method, sim, random_tracks, seeds)
    start = time.perf_counter()
    extra = {"command": _command(ctx), "sim": sim, "tracks": [t.name for t in tracks], "seeds": len(seed_list)}
    with sigterm_interrupts(), progress_bar(json_out) as bar, \
            _partial("sample-efficiency", out, extra, bar, len(budgets) * len(seed_list)) as progress:
        rows = sample_efficiency(p, steps=budgets, seeds=seed_list, tracks=tracks, work=out / "work" / "sample-efficiency",
                                 methods=methods, game=game, jobs=jobs, progress=progress)
    _finish("sample-efficiency", rows, out, extra, json_out, time.perf_counter() - start)


@app.command("transfer")
@handles_errors
def transfer_cmd(
    ctx: typer.Context,
    quick: bool = QuickOption,
    change: str = typer.Option("rotated", "--change", metavar="|".join(CHANGES),
                               help="How the game changes behind the same joystick: rotated (the car moves at right "
                                    "angles to the stick), mirrored (both axes reversed), half_speed."),
    logs: str = typer.Option(None, "--logs", help="Numbers of new logs (100 steps each) on the changed game, "
                                                  "comma-separated (default " + ",".join(map(str, TRANSFER_LOGS))
                                                  + "; " + ",".join(map(str, QUICK_TRANSFER_LOGS)) + " with --quick)."),
    base_steps: int = typer.Option(BASE_STEPS, "--base-steps", min=2, help="Steps every method first learns the "
                                                                           "unchanged game from."),
    seeds: int = SeedsOption,
    method: list[str] = MethodOption,
    random_tracks: int = RandomTracksOption,
    sim: str = SimOption,
    jobs: int = JobsOption,
    out: Path = OutOption,
    json_out: bool = JsonOption,
) -> None:
    """Transfer to a changed game: relearn only joystick -> vehicle, against relearning the monolithic baselines.

    Every method first learns the sample game from --base-steps steps (half self-play, half human driving
    for the factored store; end-to-end logs for the baselines). Then the vehicle behind the joystick
    changes (--change) and each method gets N new logs of it: the factored store relearns joystick -> car
    from N human-driving logs, its hand -> joystick reused unchanged; the monolithic baselines relearn from
    N end-to-end logs. N = 0 runs the old models on the new game. The table gives the error against N.

    Example: ichain experiment transfer --quick --change rotated --out out/experiments
    """
    counts = _budgets(logs, QUICK_TRANSFER_LOGS if quick else TRANSFER_LOGS, "--logs")
    p, game, methods, tracks, seed_list = _setup(quick, method, sim, random_tracks, seeds)
    game.changed(change)()        # an unknown change, or a simulator that cannot be changed, before any work
    start = time.perf_counter()
    extra = {"command": _command(ctx), "sim": sim, "change": change, "tracks": [t.name for t in tracks],
             "seeds": len(seed_list), "base_steps": base_steps}
    with sigterm_interrupts(), progress_bar(json_out) as bar, \
            _partial("transfer", out, extra, bar, len(seed_list)) as progress:
        rows = transfer(p, change=change, logs=counts, seeds=seed_list, tracks=tracks, work=out / "work" / "transfer",
                        methods=methods, base_steps=base_steps, game=game, jobs=jobs, progress=progress)
    _finish("transfer", rows, out, extra, json_out, time.perf_counter() - start)


@app.command("report")
@handles_errors
def report_cmd(
    results: Path = typer.Argument(..., help="A results file an experiment wrote (out/experiments/transfer-rotated.json)."),
    out: Path = typer.Option(None, "--out", "-o", help="Folder for the table and plot (default: the file's folder)."),
    json_out: bool = JsonOption,
) -> None:
    """Redraw an experiment's table and plot from the rows it wrote, without running it again.

    Example: ichain experiment report out/experiments/sample-efficiency.json
    """
    try:
        experiment, rows, extra = rows_of(results)
    except FileNotFoundError as err:
        raise UsageError("no such results file", where=str(results),
                         hint="an experiment writes one into its --out folder") from err
    except (ValueError, KeyError, TypeError) as err:
        raise UsageError(f"not an experiment's results ({type(err).__name__}: {err})", where=str(results),
                         hint="a JSON file written by ichain experiment") from err
    if experiment not in EXPERIMENTS:
        raise UsageError(f"unknown experiment {experiment!r} in the file", where=str(results),
                         hint=f"one of {', '.join(EXPERIMENTS)}")
    problems = check_rows(rows, experiment)
    if problems:
        raise UsageError(f"{problems[0]}" + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""),
                         where=str(results), hint="a JSON file written by ichain experiment")
    _finish(experiment, rows, out or results.parent, extra, json_out, 0.0)
