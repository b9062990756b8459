"""`ichain pipeline`: the built-in pipeline specs, and checking a spec of your own."""

from __future__ import annotations

from typing import Any

import typer

from ichain_cli.cli.common import JsonOption, emit_json, handles_errors, out_console
from ichain_cli.resources import builtin_pipelines
from ichain_cli.spec import Pipeline, load_pipeline

app = typer.Typer(rich_markup_mode="markdown", help="Pipeline specs: the objects, interactions, estimators and tasks of a domain.",
                  no_args_is_help=True)


def describe(p: Pipeline) -> dict[str, Any]:
    return {
        "name": p.name, "file": str(p.source), "rate_hz": p.rate_hz, "robot": p.robot,
        "objects": {o: list(s.variables) for o, s in p.objects.items()},
        "command": list(p.command),
        "interactions": [{"edge": e.name, "always_active": e.always_active} for e in p.interactions],
        "simulator": p.simulator,
        "sample_logs": [str(p.resolve(s)) for s in p.sample_logs],
        "tasks": {t: ("track " + task.track) if task.track else "; ".join(task.goal) or _region(task.region)
                  for t, task in p.tasks.items()},
    }


def _region(region: dict[str, dict[str, tuple[float, float]]] | None) -> str:
    return "region " + ", ".join(f"{o}.{v} in [{lo:g}, {hi:g}]" for o, b in (region or {}).items()
                                 for v, (lo, hi) in b.items())


@app.command("list")
@handles_errors
def list_(json_out: bool = JsonOption) -> None:
    """List the built-in pipelines (usable by name wherever a PIPELINE is asked for)."""
    specs = [describe(load_pipeline(path)) for path in builtin_pipelines().values()]
    if json_out:
        emit_json({"pipelines": specs})
        return
    for d in specs:
        out_console.print(f"{d['name']:<16} {len(d['objects'])} objects, {len(d['interactions'])} edges, "
                          f"{d['rate_hz']:g} Hz, tasks: {', '.join(d['tasks'])}  ({d['file']})")


@app.command()
@handles_errors
def check(
    pipeline: str = typer.Argument(..., help="Pipeline spec: a YAML path or a built-in name."),
    json_out: bool = JsonOption,
) -> None:
    """Validate a pipeline spec; on error print one line with the file, the key path and the problem.

    Estimators' `params` are checked too: each is built with its parameters (nothing is fitted), so a
    parameter it has no use for is named here rather than in `ichain learn`.

    Example: ichain pipeline check pipelines/car_game.yaml
    """
    spec = load_pipeline(pipeline)
    from ichain_cli.learn.estimators import (
        check_estimator_params,  # scikit-learn: only when checking
    )
    check_estimator_params(spec)
    d = describe(spec)
    if json_out:
        emit_json(d)
        return
    p = out_console.print
    p(f"{d['file']}: valid pipeline '{d['name']}' at {d['rate_hz']:g} Hz, robot {d['robot']}")
    for obj, variables in d["objects"].items():
        p(f"  object {obj:<16} {', '.join(variables)}")
    p(f"  command {', '.join(d['command'])}")
    for e in d["interactions"]:
        p(f"  edge {e['edge']:<28} {'always active' if e['always_active'] else 'labelled'}")
    for name, what in d["tasks"].items():
        p(f"  task {name:<16} {what}")
