"""`ichain discover`: the interaction graph from unlabelled demonstrations, written as a new spec (issue #21)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import typer
import yaml
from rich.console import Console
from rich.table import Table

from ichain_cli.cli.common import (
    JsonOption, emit_json, err_console, handles_errors, out_console, progress_bar, stage, writable_output,
)
from ichain_cli.cli.label import accept_proposals, from_log_start, read_for_labels
from ichain_cli.errors import SpecError, UsageError
from ichain_cli.learn.discover import Discovery, Evidence, every_pair
from ichain_cli.learn.discover import discover as discover_graph
from ichain_cli.learn.suggest import suggest_labels
from ichain_cli.logs.frames import Episode
from ichain_cli.logs.reader import expand_log_paths
from ichain_cli.spec import EstimatorChoice, Pipeline, load_pipeline
from ichain_cli.yamlio import load_yaml


@handles_errors
def discover(
    pipeline: str = typer.Argument(..., help="Pipeline spec (YAML path or built-in name): its objects, robot and "
                                             "variables; its interactions: are ignored."),
    logs: list[str] = typer.Argument(None, help="Logs or folders (default: the pipeline's sample logs); their "
                                                "labels, if any, are not used."),
    out: Path = typer.Option(..., "--out", "-o", help="The spec to write: the pipeline with the discovered "
                                                      "interactions: (not the pipeline's own file)."),
    labels: bool = typer.Option(
        False, "--labels", help="Also propose labels for the discovered switching edges (as ichain label --suggest "
                                "--accept does) and write them to each log's sidecar LOG.labels.yaml, next to the log."),
    json_out: bool = JsonOption,
) -> None:
    """Discover the interaction graph from demonstrations without labels, and write it as a new spec.

    Which object drives which is read from the logged states alone (the labels and the spec's own
    interactions: are never used): a pair i -> j is a candidate where i's next state helps predict j's
    change in logs held out; one the others explain, or that points back towards the robot, is dropped;
    a kept edge is always active (a chain link) where j responds whenever i moves, else it switches.
    The table shows every candidate pair (none into the robot) with its evidence: the held-out share of j's variance i explains
    (score), beyond j's other parents (cond.), the variables involved, how many steps both are logged
    (steps) and j responds (support), and why a pair was rejected.

    --out NEW.yaml is the pipeline with the discovered interactions: (its relative paths rewritten to
    point at the same files from NEW.yaml's folder). Switching edges need labels to be learned:
    --labels proposes them and writes each log's sidecar (next to the log: use a copy of logs you share).

    Example: ichain discover water_dispenser sample_logs/water_dispenser --labels --out d.yaml

    (--labels writes sample_logs/water_dispenser/*.labels.yaml: run it on a copy of the folder.)

    Then learn with the graph found: ichain learn d.yaml LOGS --store stores/d. With --labels, d.yaml says
    `label_topics: false`: its labels are the sidecars written, and the logs' own label topics (the
    hand-made graph's) are passed over. Without it, logs whose own labels name edges d.yaml lacks are
    refused by learn: discover warns of them.
    """
    p = load_pipeline(pipeline)
    paths = _log_paths(p, logs)
    out = _check_out(p, out)
    episodes, starts, labelled = _read_unlabelled(p, paths, json_out)
    with stage("discovering the interaction graph", json_out):
        found = discover_graph(p, episodes)
    discovered = write_spec(p, found, out, len(paths), sidecar_labels=labels)
    sidecars = write_labels(discovered, paths, episodes, starts, json_out) if labels else []
    warning = None if labels else _unreadable_labels(discovered, out, labelled)
    if json_out:
        if warning:
            err_console.print(warning, markup=False)
        emit_json({**found.as_json(), "out": str(out), "labels": [str(s) for s in sidecars]})
        return
    _show(p, found, len(paths))
    kinds = [("always active" if e.always_active else "switching") for e in found.edges]
    err_console.print(f"wrote {out}: {len(found.edges)} edges ({kinds.count('always active')} always active, "
                      f"{kinds.count('switching')} switching)", markup=False)
    for sidecar in sidecars:
        err_console.print(f"  -> {sidecar}", markup=False)
    if warning:
        err_console.print(warning, markup=False)
    switching = discovered.labelled_edges
    if switching and not labels:
        err_console.print(f"the switching edges ({', '.join(switching)}) need labels to be learned: --labels "
                          "proposes them (or: ichain label LOG... -p " + str(out) + " --suggest)", markup=False)


def _check_out(p: Pipeline, out: Path) -> Path:
    """--out as a file this command can write, and not the spec it reads."""
    if p.source is not None and out.resolve() == p.source.resolve():
        raise UsageError(f"{out} is the pipeline's own spec; write the discovered one elsewhere", where="--out",
                         hint="e.g. --out discovered.yaml")
    return writable_output(out, "--out")


def _log_paths(p: Pipeline, logs: list[str] | None) -> list[Path]:
    """The logs given, or the pipeline's sample logs (as `ichain learn` takes them)."""
    if not logs:
        if not p.sample_logs:
            raise UsageError(f"pipeline {p.name} names no sample_logs; give LOGS")
        logs = [str(p.resolve(s)) for s in p.sample_logs]
    return expand_log_paths(logs)


def _read_unlabelled(p: Pipeline, paths: list[Path], quiet: bool
                     ) -> tuple[list[Episode], list[int], dict[str, set[str]]]:
    """`read_for_labels` with `every_pair(p)`, which reads whatever edges the logs label (and discovery uses
    none): the episodes, each log's start, and per edge the logs that label it."""
    episodes, starts, per_log = read_for_labels(every_pair(p), paths, quiet)
    labelled: dict[str, set[str]] = {}
    for path, edges in zip(paths, per_log):
        for edge in edges:
            labelled.setdefault(edge, set()).add(str(path))
    return episodes, starts, labelled


def _unreadable_labels(discovered: Pipeline, out: Path, labelled: dict[str, set[str]]) -> str | None:
    """A warning where the logs label edges that the discovered spec has not as switching edges: a log is read
    only with a spec its labels fit, so `ichain learn NEW.yaml` refuses those logs as they are."""
    stale = sorted(e for e in labelled if e not in discovered.labelled_edges)
    if not stale:
        return None
    logs = set().union(*(labelled[e] for e in stale))
    return (f"warning: {len(logs)} of the logs label edges that {out} has not as switching edges "
            f"({', '.join(stale)}): ichain learn {out} refuses those logs as they are; learn from logs "
            "without those labels")


def spec_dict(p: Pipeline, found: Discovery, out: Path, sidecar_labels: bool = False) -> dict[str, Any]:
    """`p`'s YAML with the discovered `interactions:`, its relative paths (`sample_logs`, task tracks) pointing at
    the same files from `out`'s folder; with `sidecar_labels`, `label_topics: false` (its labels are the
    sidecars discover writes, not the logs' own label topics, which name the hand-made graph's edges)."""
    assert p.source is not None        # load_pipeline always sets it
    data = load_yaml(p.source.read_text(encoding="utf-8"))
    data["interactions"] = [{"from": e.from_, "to": e.to, "always_active": e.always_active,
                             **({"estimator": e.estimator.model_dump(exclude_defaults=True)}
                                if e.estimator != EstimatorChoice() else {}),
                             "description": e.description} for e in found.interactions()]
    if sidecar_labels:
        data["label_topics"] = False
    base = out.resolve().parent

    def moved(relative: str) -> str:
        if Path(relative).is_absolute():
            return relative
        target = p.resolve(relative)
        # relative from out's folder, unless the two share nothing but the root (/tmp/d.yaml -> /work/logs)
        shared = os.path.commonpath([target, base]) != target.anchor
        return os.path.relpath(target, base) if shared else str(target)

    if data.get("sample_logs"):
        data["sample_logs"] = [moved(s) for s in data["sample_logs"]]
    for task in (data.get("tasks") or {}).values():
        if isinstance(task, dict) and isinstance(task.get("track"), str):
            task["track"] = moved(task["track"])
    return data


class _Dumper(yaml.SafeDumper):
    """yaml.safe_dump's output, with lists of numbers on one line (`range: [-5, 5]`) as specs write them."""


def _list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flow = bool(data) and all(isinstance(x, (int, float)) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _list)


def write_spec(p: Pipeline, found: Discovery, out: Path, n_logs: int, sidecar_labels: bool = False) -> Pipeline:
    """Write the discovered spec atomically, checked to load first (nothing is written otherwise); returns it
    loaded from `out`."""
    text = (f"# {p.name} with the interaction graph `ichain discover` found in {n_logs} logs"
            f" (the rest as in {p.source})\n" + yaml.dump(spec_dict(p, found, out, sidecar_labels), Dumper=_Dumper,
                                                                    sort_keys=False))
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        try:
            load_pipeline(tmp)
        except SpecError as err:
            raise SpecError(f"the discovered spec does not load: {err.what}", file=str(out), where=err.where,
                            hint=err.hint) from err
        os.replace(tmp, out)
    except OSError as err:
        raise UsageError(f"cannot write {out}: {err.strerror or err}", where="--out") from err
    finally:
        tmp.unlink(missing_ok=True)
    return load_pipeline(out)


def write_labels(p: Pipeline, paths: list[Path], episodes: list[Episode], starts: list[int], quiet: bool
                 ) -> list[Path]:
    """Proposed labels of `p`'s switching edges in each log's sidecar (as `ichain label --suggest --accept`), naming
    every one the log covers (an empty list where none is proposed): the sidecar wins over the log's label
    topics for those. The proposals come from the episodes' states alone (`suggest_labels` reads no label
    column), so the episodes discovery read serve, whatever edges their labels name."""
    if not p.labelled_edges:
        return []
    written = []
    with progress_bar(quiet) as bar:
        task = bar.add_task("suggesting labels", total=len(paths))
        for path, ep, start in zip(paths, episodes, starts):
            proposed = suggest_labels(ep, p, context=episodes)
            if proposed:
                written.append(accept_proposals(path, start, from_log_start(ep, start, proposed)))
            bar.advance(task)
    return written


def _fmt(x: float | None, spec: str = ".3f") -> str:
    return "-" if x is None else format(x, spec)


def _row(e: Evidence) -> list[str]:
    kind = "-" if not e.kept else "always active" if e.always_active else "switching"
    return [e.source, e.target, "yes" if e.kept else "no", kind, _fmt(e.score), _fmt(e.conditional),
            ", ".join(e.variables) or "-", str(e.steps), str(e.support) if e.kept else "-",
            _fmt(e.active_share, ".0%"), e.reason]


def _show(p: Pipeline, found: Discovery, n_logs: int) -> None:
    pairs = len(found.edges) + len(found.rejected)
    table = Table(title=f"{p.name}: {n_logs} logs, {len(found.edges)} edges kept of {pairs} candidate pairs "
                        f"(none into the robot, {found.robot})")
    for col in ("from", "to", "kept", "edge", "score", "cond.", "variables", "steps", "support", "active", "reason"):
        table.add_column(col, overflow="fold")
    for e in found.edges + found.rejected:
        table.add_row(*_row(e))
    Console(highlight=False, width=max(out_console.width, 160)).print(table)
    out_console.print("score: held-out share of the target's variance the source explains beyond the target's "
                      "own dynamics; cond.: beyond its other parents; steps: transitions logging both; support: "
                      "steps the target responds; active: of the source's moves, the share with a response",
                      markup=False)
