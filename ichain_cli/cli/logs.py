"""`ichain logs`: what demonstration logs hold, and whether they follow ichain-log/1 and a pipeline."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import typer

from ichain_cli.cli.common import (
    JsonOption,
    RecoverOption,
    emit_json,
    err_console,
    handles_errors,
    out_console,
    progress_bar,
)
from ichain_cli.errors import EXIT_BAD_INPUT, LogError
from ichain_cli.logs.labels import load_labels
from ichain_cli.logs.reader import check_log, episode_from_log, expand_log_paths, read_raw, reads_natively
from ichain_cli.logs.sources import topic_reports, variable_coverage
from ichain_cli.logs.summary import summarize
from ichain_cli.spec import Pipeline, load_pipeline

app = typer.Typer(rich_markup_mode="markdown", no_args_is_help=True,
                  help="Inspect and validate demonstration logs: ichain-log/1, or any MCAP through a pipeline's sources:.")
SHOWN_PROBLEMS = 10


@app.command()
@handles_errors
def info(
    logs: list[str] = typer.Argument(..., help="Log files or folders of *.mcap."),
    pipeline: str | None = typer.Option(
        None, "--pipeline", "-p", help="A pipeline (any; usually one with a sources mapping): also show which of its variables each log has."),
    recover: bool = RecoverOption,
    json_out: bool = JsonOption,
) -> None:
    """Show what each log holds: any MCAP (ichain-log/1, ROS 2 bags, Foxglove JSON or protobuf); needs no pipeline.

    Topics with their message types, counts and rates, duration, and for ichain-log/1 the objects it
    covers, its labels (how much of the log each edge is active) and its source. With --pipeline, each
    variable the pipeline maps: its topic and field, found or why not, and its values' range.

    Example: ichain logs info sample_logs/water_dispenser_ros2 --pipeline water_dispenser_ros2
    """
    spec = load_pipeline(pipeline) if pipeline else None
    summaries: list[dict[str, Any]] = []
    failed = 0
    paths = expand_log_paths(logs)
    with progress_bar(json_out) as bar:
        task = bar.add_task("reading logs", total=len(paths))
        for path in paths:
            failed += _summarize(path, spec, recover, summaries)
            bar.advance(task)
    if json_out:
        emit_json({"logs": summaries, "ok": failed == 0})
    else:
        for s in summaries:
            _print_info(s)
    if failed:
        raise typer.Exit(EXIT_BAD_INPUT)


def _variables(raw: Any, spec: Pipeline) -> list[dict[str, Any]]:
    if not reads_natively(raw, spec):
        return variable_coverage(raw, spec)
    objects = raw.state_topics
    return [{"variable": column, "topic": f"/ichain/state/{column.split('.')[0]}", "field": column.split(".")[1],
             "found": column.split(".")[0] in objects} for o in spec.objects for column in spec.columns(o)]


def _print_info(s: dict[str, Any]) -> None:
    if "error" in s:
        err_console.print(f"error: {s['error']}")
        return
    p = out_console.print
    p(f"[bold]{s['path']}[/]  {s['size_bytes'] / 1024:.1f} KiB, {s['messages']} messages, {s['duration_s']:.2f} s")
    if s.get("recovered"):
        p(f"  {s['recovered']}", markup=False)
    if s["format"] is not None:
        p(f"  pipeline {s['pipeline']}  source {s['source']}  format {s['format']}"
          + (f"  seed {s['seed']}" if s["seed"] is not None else ""))
        if s["description"]:
            p(f"  {s['description']}")
        p(f"  objects: {', '.join(s['objects']) or '(none)'}; command: {'yes' if s['has_command'] else 'no'}")
    else:
        p(f"  not ichain-log/1: profile {s['profile'] or '(none)'}, written by {s['library'] or '(unknown)'}; "
          "learn from it through a pipeline's sources: mapping", markup=False)
    for t in s["topics"]:
        rate = f"{t['rate_hz']:.2f} Hz" if t["rate_hz"] else "-"
        p(f"    {t['topic']:<40} {t['messages']:>6} msgs  {rate:>10}  {t['encoding'] or '-':<9} {t['schema']}",
          markup=False)
    if "variables" in s:
        found = sum(v["found"] for v in s["variables"])
        p(f"  variables found: {found} of {len(s['variables'])}")
        for v in s["variables"]:
            if v["found"] and "min" in v:
                p(f"    ok       {v['variable']:<28} {v['topic']} {v['field']}  [{v['min']:.4g}, {v['max']:.4g}]",
                  markup=False)
            elif v["found"]:
                p(f"    ok       {v['variable']:<28} {v['topic']}", markup=False)
            else:
                p(f"    missing  {v['variable']:<28} {v['topic']} {v['field']}: {v.get('problem', 'not in this log')}",
                  markup=False)
    for edge, lab in s["labels"].items():
        count = f"{lab['messages']} labels" if lab["source"] == "topic" else f"{lab['intervals']} intervals, sidecar"
        p(f"  label {edge:<28} active {100 * lab['active_fraction']:5.1f} % of the log ({count})", markup=False)
    if s["decode_problems"]:
        p(f"  [red]{s['decode_problems']} message(s) could not be decoded[/] (ichain logs validate shows them)")


def _summarize(path: Path, spec: Pipeline | None, recover: bool, into: list[dict[str, Any]]) -> int:
    """One log's summary appended to `into`; 1 if it could not be read (its error is the summary), else 0."""
    try:
        raw = read_raw(path, recover=recover, decode=spec.source_topics if spec else ())
        summary = {**summarize(raw, load_labels(path)), "recovered": raw.recovery.text() if raw.recovery else None}
        if spec is not None:
            summary["variables"] = _variables(raw, spec)
        into.append(summary)
        return 0
    except LogError as err:
        into.append({"path": str(path), "error": str(err)})
        return 1


@app.command()
@handles_errors
def validate(
    pipeline: str = typer.Argument(..., help="Pipeline spec (YAML path or built-in name)."),
    logs: list[str] = typer.Argument(..., help="Log files or folders of *.mcap."),
    recover: bool = RecoverOption,
    json_out: bool = JsonOption,
) -> None:
    """Check every message of each log against its schema and the pipeline.

    Metadata, topics, schema names and encodings, fields and types, ranges, increasing times,
    labelled edges; gaps longer than two control periods are reported. Exit 2 if any log has a problem.

    Example: ichain logs validate car_game sample_logs/car_game
    """
    spec = load_pipeline(pipeline)
    paths = expand_log_paths(logs)
    with progress_bar(json_out) as bar:
        task = bar.add_task("validating logs", total=len(paths))
        results = []
        for path in paths:
            results.append(_validate(path, spec, recover))
            bar.advance(task)
    ok = all(r["ok"] for r in results)
    if json_out:
        emit_json({"pipeline": spec.name, "logs": results, "ok": ok})
    else:
        for r in results:
            _print_validation(r)
        bad = sum(not r["ok"] for r in results)
        err_console.print(f"{len(results) - bad} of {len(results)} logs valid for pipeline {spec.name}")
    if not ok:
        raise typer.Exit(EXIT_BAD_INPUT)


def _validate(path: Path, spec: Pipeline, recover: bool) -> dict[str, Any]:
    """One log's validation: its problems, gaps and what it covers (docs/cli.md)."""
    result: dict[str, Any] = {"path": str(path), "problems": [], "gaps": [], "transitions": None,
                              "period_s": 1 / spec.rate_hz}
    try:
        raw = read_raw(path, recover=recover, decode=spec.source_topics)
        span = raw.span_ns()
        result["start_ns"] = span[0] if span else None
        native = reads_natively(raw, spec)
        problems = check_log(raw, spec) if native else raw.problems
        result["problems"] = [{"what": q.what, "where": q.where, "hint": q.hint, "fatal": q.fatal}
                              for q in problems]
        if raw.recovery is not None:  # damaged, though what is left is checked too
            result["problems"].insert(0, {"what": raw.recovery.text(), "where": None, "fatal": False,
                                          "hint": "the file is damaged; the rest of this list is about what was read"})
        if not any(q["fatal"] for q in result["problems"]):
            ep = episode_from_log(raw, spec, load_labels(path))
            result["transitions"] = ep.n_transitions
            result["objects"] = list(ep.objects)
            result["gaps"] = [{"topic": g.topic, "start_ns": g.start_ns, "end_ns": g.end_ns,
                               "seconds": g.seconds} for g in ep.gaps]
            if not native:
                result["topics"] = [dataclasses.asdict(r) for r in topic_reports(raw, spec, ep)]
    except LogError as err:
        result["problems"].append({"what": err.what, "where": err.where, "hint": err.hint, "fatal": True})
    result["ok"] = not result["problems"]
    return result


def _from_start(where: str, start_ns: int | None) -> str:
    """'TOPIC at 1767225600333333333 ns' as 'TOPIC at 0.333 s' from the log's start, for people (--json
    keeps the log time itself)."""
    if start_ns is None:
        return where
    return re.sub(r"\bat (\d+) ns\b", lambda m: f"at {(int(m[1]) - start_ns) / 1e9:.3f} s", where)


def _print_validation(r: dict[str, Any]) -> None:
    if r["ok"]:
        objects = ", ".join(r.get("objects", []))
        err_console.print(f"ok    {r['path']}  ({r['transitions']} transitions; {objects})")
    else:
        err_console.print(f"FAIL  {r['path']}  ({len(r['problems'])} problem{'s' * (len(r['problems']) > 1)})")
        for q in r["problems"][:SHOWN_PROBLEMS]:
            where = f"{_from_start(q['where'], r.get('start_ns'))}: " if q["where"] else ""
            hint = f" (hint: {q['hint']})" if q["hint"] else ""
            err_console.print(f"      {where}{q['what']}{hint}", markup=False)
        if len(r["problems"]) > SHOWN_PROBLEMS:
            err_console.print(f"      ... and {len(r['problems']) - SHOWN_PROBLEMS} more (--json lists all)")
    for g in r["gaps"]:
        err_console.print(f"      gap: {g['topic']} silent for {g['seconds']:.2f} s", markup=False)
    for t in r.get("topics", []):
        notes = [f"{t['rate_hz']:.1f} Hz" if t["rate_hz"] else "one message"]
        if t["latency_s"] is not None:
            notes.append(f"log time {1000 * t['latency_s']:.0f} ms behind its header stamps")
        if t["stale_rows"]:
            notes.append(f"{t['stale_rows']} grid rows stale (lagging or silent: not learned from)")
        if t["ends_early_s"] > 2 * r["period_s"]:
            notes.append(f"stops {t['ends_early_s']:.2f} s before the log ends (the grid ends with it)")
        err_console.print(f"      topic {t['topic']}: {'; '.join(notes)}", markup=False)
