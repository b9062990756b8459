"""`ichain label`: hand labels as intervals in a log's sidecar file; proposals from perturbed passive dynamics."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import typer

from ichain_cli.cli.common import (
    JsonOption, emit_json, err_console, handles_errors, out_console, pipeline_of_log, progress_bar,
)
from ichain_cli.errors import UsageError, did_you_mean
from ichain_cli.learn.suggest import intervals_to_rows, iou, suggest_labels
from ichain_cli.logs.labels import LabelFile, load_labels, save_labels, sidecar_path, with_interval
from ichain_cli.logs.frames import Episode
from ichain_cli.logs.reader import episode_from_log, expand_log_paths, read_raw
from ichain_cli.spec import Pipeline


@handles_errors
def label(
    logs: list[str] = typer.Argument(..., help="Log files or folders of *.mcap (one file to add or clear labels)."),
    pipeline: str | None = typer.Option(
        None, "--pipeline", "-p", help="Pipeline spec (YAML path or built-in name); default: the one the log names, or the one built-in "
                                 "sources: mapping whose topics it has."),
    edge: str | None = typer.Option(None, "--edge", "-e", help="Edge FROM/TO to label, e.g. hand/cup."),
    on: float | None = typer.Option(None, "--on", help="Seconds from the log's start at which the edge switches on."),
    off: float | None = typer.Option(None, "--off", help="Seconds from the log's start at which it switches off."),
    clear: bool = typer.Option(False, "--clear", help="Remove every interval of --edge from the sidecar file."),
    replace: bool = typer.Option(
        False, "--replace", help="With --on/--off: the interval replaces the edge's labels (without it, it is added "
                                 "to them — to the log's own label topic's, copied into the sidecar first)."),
    suggest: bool = typer.Option(
        False, "--suggest", help="Propose intervals where an object's passive dynamics are visibly perturbed "
                                 "(paper Sect. 4.1); with labels already there, say how well they agree."),
    accept: bool = typer.Option(False, "--accept", help="With --suggest: write the proposals to the sidecar files."),
    json_out: bool = JsonOption,
) -> None:
    """Label interactions as time intervals, in a sidecar file next to each log (`run.mcap` -> `run.labels.yaml`).

    The sidecar is the alternative to label topics (and wins for the edges it names): per edge a list
    of [start, end) intervals in seconds from the log's start, during which the edge is active.

    With no option, shows each log's labels and where each edge's come from (topic or sidecar). --edge E
    --on S --off S adds an interval to the edge's labels (a log's label topic's intervals are copied into
    the sidecar first, so none is lost; --replace starts afresh); --edge E --clear removes the edge's
    sidecar intervals (its label topic, if any, applies again). --suggest proposes intervals from the logged states alone,
    for you to check (and --accept to keep).

    Example: ichain label run.mcap --edge hand/cup --on 3.2 --off 7.9

    Example: ichain label sample_logs/water_dispenser --suggest
    """
    paths = expand_log_paths(logs)
    if (on is None) != (off is None):
        raise UsageError("give --on and --off together")
    if accept and not suggest:
        raise UsageError("--accept keeps what --suggest proposes; add --suggest")
    editing = on is not None or clear
    if editing and (suggest or len(paths) != 1 or edge is None):
        raise UsageError("--on/--off and --clear take one log and an --edge, without --suggest")
    if replace and on is None:
        raise UsageError("--replace goes with --on and --off", where="--replace")
    if suggest:
        _suggest(paths, pipeline, edge, accept, json_out)
        return
    if editing:
        _edit(paths[0], pipeline, edge, on, off, clear, replace, json_out)  # type: ignore[arg-type]
        return
    shown = [_labels_of(path) for path in paths]
    if json_out:
        emit_json({"logs": shown})
        return
    for entry in shown:
        out_console.print(f"{entry['path']}  ({entry['sidecar'] or 'no sidecar labels'})", markup=False)
        for name, intervals in entry["edges"].items():
            spans = ", ".join(f"[{a:g}, {b:g})" for a, b in intervals) or "(never active)"
            out_console.print(f"  {name:<24} {entry['origin'][name]:<8} {spans}", markup=False)


def _check_edge(p: Pipeline, edge: str) -> None:
    if edge not in p.labelled_edges:
        always = edge in p.edges
        raise UsageError(f"edge '{edge}' " + ("is always active and takes no labels" if always else
                         f"is not a labelled edge of {p.name} ({did_you_mean(edge, p.labelled_edges)})"))


def _edit(path: Path, pipeline: str | None, edge: str, on: float | None, off: float | None, clear: bool,
          replace: bool, json_out: bool) -> None:
    p = pipeline_of_log(path, pipeline)
    _check_edge(p, edge)
    labels = load_labels(path) or LabelFile()
    if clear:
        labels = LabelFile(time=labels.time, edges={e: v for e, v in labels.edges.items() if e != edge})
        what = f"cleared {edge}"
    else:
        assert on is not None and off is not None
        if not 0 <= on < off:
            raise UsageError(f"--on {on:g} --off {off:g}: need 0 <= on < off (seconds from the log's start)")
        shown = _labels_of(path)
        length = shown["end_s"]
        if off > length + 1e-9:
            raise UsageError(f"--on {on:g} --off {off:g}: the log is {length:g} s long", where="--off" if on < length
                             else "--on", hint="times are seconds from the log's start (ichain logs info shows its length)")
        shift = shown["start_s"] if labels.time == "absolute" else 0.0
        # a sidecar's edge hides the log's label topic for it: start from the topic's intervals
        copied = not replace and edge not in labels.edges and shown["origin"].get(edge) == "topic"
        if replace or copied:
            start = [(a + shift, b + shift) for a, b in shown["edges"][edge]] if copied else []
            labels = LabelFile(time=labels.time, edges={**labels.edges, edge: start})
        labels = with_interval(labels, edge, on + shift, off + shift)
        what = f"{edge} active [{on:g}, {off:g}) s" + (" (replacing its labels)" if replace else "")
        if copied:
            what += f", added to the {len(shown['edges'][edge])} intervals of its label topic"
    written = save_labels(path, labels)
    if json_out:
        emit_json({"sidecar": str(written), "edges": {e: [list(i) for i in v] for e, v in labels.edges.items()}})
    else:
        err_console.print(f"{written}: {what}", markup=False)


def _labels_of(path: Path) -> dict[str, Any]:
    """A log's labels as intervals from its start: the sidecar's, and its label topics' for other edges."""
    raw = read_raw(path)
    span = raw.span_ns()
    start = span[0] if span else 0
    end = span[1] if span else 0
    sidecar = load_labels(path)
    edges: dict[str, list[tuple[float, float]]] = {}
    origin: dict[str, str] = {}
    for name, topic in raw.label_topics.items():
        intervals, since = [], None
        for t, msg in zip(topic.times_ns, topic.messages):
            active = isinstance(msg, dict) and msg.get("active") is True
            if active and since is None:
                since = t
            elif not active and since is not None:
                intervals.append(((since - start) / 1e9, (t - start) / 1e9))
                since = None
        if since is not None:
            intervals.append(((since - start) / 1e9, (end - start) / 1e9))
        edges[name], origin[name] = intervals, "topic"
    if sidecar is not None:
        shift = start / 1e9 if sidecar.time == "absolute" else 0.0
        for name, intervals in sidecar.edges.items():
            edges[name], origin[name] = [(a - shift, b - shift) for a, b in intervals], "sidecar"
    return {"path": str(path), "sidecar": str(sidecar_path(path)) if sidecar else None,
            "edges": dict(sorted(edges.items())), "origin": origin, "start_s": start / 1e9, "end_s": (end - start) / 1e9}


def read_for_labels(p: Pipeline, paths: list[Path], quiet: bool) -> tuple[list[Episode], list[int], list[set[str]]]:
    """The logs as `p`'s episodes (as `read_episode` reads them), each log's start (its earliest message, as a
    sidecar's relative times count it) and the edges each log already labels (a label topic or a sidecar)."""
    episodes: list[Episode] = []
    starts: list[int] = []
    labelled: list[set[str]] = []
    with progress_bar(quiet) as bar:
        task = bar.add_task("reading logs", total=len(paths))
        for path in paths:
            raw = read_raw(path, decode=p.source_topics)
            sidecar = load_labels(path)
            episodes.append(episode_from_log(raw, p, sidecar))
            span = raw.span_ns()
            starts.append(span[0] if span else 0)
            labelled.append(set(raw.label_topics) | set(sidecar.edges if sidecar else ()))
            bar.advance(task)
    return episodes, starts, labelled


def _suggest(paths: list[Path], pipeline: str | None, edge: str | None, accept: bool, json_out: bool) -> None:
    p = pipeline_of_log(paths[0], pipeline)
    if edge is not None:
        _check_edge(p, edge)
    if not p.labelled_edges:
        if json_out:
            emit_json({"pipeline": p.name, "logs": [], "pooled_iou_with_labels": {}})
        else:
            err_console.print(f"{p.name} has no labelled edges (every edge is always active): nothing to label")
        return
    episodes, starts, labelled = read_for_labels(p, paths, json_out)
    results = []
    agreement: dict[str, list[np.ndarray]] = {}
    for path, ep, start, has in zip(paths, episodes, starts, labelled):
        proposed = suggest_labels(ep, p, edges=[edge] if edge else None, context=episodes)
        from_start = from_log_start(ep, start, proposed)
        entry: dict[str, Any] = {"path": str(path), "edges": {}}
        for name, intervals in proposed.items():
            mask = intervals_to_rows(intervals, ep.times_s)
            known = ep.frame[name].to_numpy(dtype=bool) if name in has else None
            if known is not None:
                agreement.setdefault(name, []).append(np.stack([mask, known]))
            entry["edges"][name] = {
                "intervals": from_start[name],
                "iou_with_labels": iou(mask, known) if known is not None else None,
            }
        if accept:
            entry["written"] = str(accept_proposals(path, start, from_start))
        results.append(entry)
    pooled = {name: iou(*np.concatenate(pairs, axis=1)) for name, pairs in sorted(agreement.items())}
    if json_out:
        emit_json({"pipeline": p.name, "logs": results, "pooled_iou_with_labels": pooled})
        return
    for entry in results:
        out_console.print(entry["path"], markup=False)
        for name, e in entry["edges"].items():
            spans = ", ".join(f"[{a:g}, {b:g})" for a, b in e["intervals"]) or "(none)"
            agree = f"   IoU with labels {e['iou_with_labels']:.2f}" if e["iou_with_labels"] is not None else ""
            out_console.print(f"  {name:<24} {spans}{agree}", markup=False)
        if "written" in entry:
            err_console.print(f"  -> {entry['written']}", markup=False)
    for name, value in pooled.items():
        err_console.print(f"{name}: IoU with the existing labels over all logs "
                          + f"{value:.3f}", markup=False)
    if not accept:
        err_console.print("check the proposals, then keep them with --accept (or label by hand with --edge/--on/--off)")


def from_log_start(ep: Episode, start_ns: int, proposed: dict[str, list[tuple[float, float]]]
                   ) -> dict[str, list[list[float]]]:
    """`suggest_labels`' intervals (seconds from the episode's first grid row) as seconds from the log's start
    (`start_ns`, its earliest message), rounded to the ms: what `--suggest` shows and `--accept` writes."""
    shift = (int(ep.frame.index[0]) - start_ns) / 1e9
    return {name: [[round(a + shift, 3), round(b + shift, 3)] for a, b in intervals]
            for name, intervals in proposed.items()}


def accept_proposals(path: Path, start_ns: int, proposals: dict[str, list[list[float]]]) -> Path:
    """Write proposals (seconds from the log's start) into the log's sidecar: each edge they name replaced,
    the sidecar's other edges kept, in the sidecar's own time base; returns the sidecar's path."""
    labels = load_labels(path) or LabelFile()
    base = start_ns / 1e9 if labels.time == "absolute" else 0.0
    edges = dict(labels.edges)
    for name, intervals in proposals.items():
        edges[name] = [(a + base, b + base) for a, b in intervals]
    return save_labels(path, LabelFile(time=labels.time, edges=edges))
