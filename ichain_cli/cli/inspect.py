"""`ichain inspect`: a demonstration log, a model store or a saved trace, in Rerun."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import typer

from ichain_cli.cli.common import (
    JsonOption, RecoverOption, emit_json, err_console, handles_errors, out_console, pipeline_of_log, progress_bar,
    serve_until_interrupted,
)
from ichain_cli.cli.learning import read_segments
from ichain_cli.errors import UsageError
from ichain_cli.learn.explain import explain_store
from ichain_cli.logs.reader import expand_log_paths, read_episode
from ichain_cli.spec import Pipeline, load_pipeline
from ichain_cli.store.store import MANIFEST, open_store


def _kind(path: Path) -> str:
    if path.is_dir() and (path / MANIFEST).is_file():
        return "store"
    if path.suffix == ".rrd":
        return "rrd"
    return "log"


@handles_errors
def inspect(
    paths: list[Path] = typer.Argument(..., help="ichain-log/1 logs (or folders of them), model stores, .rrd files."),
    save: Path = typer.Option(None, "--save", help="Write everything as one .rrd file (several recordings)."),
    spawn: bool = typer.Option(False, "--spawn", help="Open a Rerun viewer here (needs a display)."),
    serve: bool = typer.Option(False, "--serve", help="Serve over gRPC for a viewer elsewhere; Ctrl-C to stop."),
    pipeline: str = typer.Option(None, "--pipeline", "-p", help="Pipeline spec of the logs or store (YAML path or "
                                                                "built-in name; default: the one they name)."),
    recover: bool = RecoverOption,
    json_out: bool = JsonOption,
) -> None:
    """Show demonstration logs, model stores and saved traces in Rerun.

    - a **log** is shown in the layout of an execution trace (world, state series, command,
      interactions as 1/0, events), so a demonstration and a run compare side by side; several logs
      are several recordings;
    - a **store** shows, per edge, each model's predictions against its training data, the
      residuals, the learned inverse along each input and the classifiers' accept regions over
      their training samples (the data is re-read from the logs the store learned from);
    - an **.rrd** is opened in the viewer; with no display (or with --json) what it holds is printed.

    With no --save/--spawn/--serve, a viewer is spawned when there is a display.

    Example: ichain inspect sample_logs/water_dispenser/carry_cup-000.mcap --save carry.rrd
    """
    from ichain_cli.trace.target import check_display, has_display
    from ichain_cli.trace.inspect import describe_rrd, merge_rrds

    if sum([save is not None, spawn, serve]) > 1:
        raise UsageError("give at most one of --save, --spawn and --serve", where="--save/--spawn/--serve")
    kinds = [(p, _kind(p)) for p in paths]
    for p, kind in kinds:
        if kind != "store" and not p.exists():
            raise UsageError("no such file or folder", where=str(p))
    rrds = [p for p, k in kinds if k == "rrd"]
    if rrds and len(rrds) != len(kinds):
        raise UsageError("give .rrd files on their own, not mixed with logs or stores", where=str(rrds[0]))
    if rrds:
        descriptions = [describe_rrd(p) for p in rrds]
        if save is not None:
            merge_rrds(rrds, save)
            _report({"save": str(save), "files": descriptions}, json_out, f"wrote {save}")
        elif spawn or serve or (has_display() and not json_out):
            if spawn:
                check_display("--spawn")
            _run_viewer(rrds, serve)
        elif json_out:
            emit_json({"files": descriptions})
        else:
            for d in descriptions:
                _print_description(d)
        return

    mode = "save" if save is not None else "serve" if serve else "spawn"
    if mode == "spawn":
        check_display("--spawn" if spawn else "inspect")
    items = _items(kinds, pipeline, json_out, recover)
    sent = _send(items, mode, save)
    _report({"save": str(save) if save else None, "recordings": sent}, json_out,
            f"wrote {save}: " + ", ".join(f"{r['kind']} {r['path']}" for r in sent) if save else None)


def _items(kinds: list[tuple[Path, str]], pipeline: str | None, quiet: bool, recover: bool = False
           ) -> list[tuple[str, Path, Pipeline, Any]]:
    """(kind, path, pipeline, what to send) per recording, read and checked before anything is sent."""
    items: list[tuple[str, Path, Pipeline, Any]] = []
    for path, kind in kinds:
        if kind == "store":
            st = open_store(path)
            spec = load_pipeline(pipeline or st.manifest.pipeline)
            logs = _store_logs(st, path)
            if len(logs) < len(st.manifest.logs):
                err_console.print(f"warning: {path}: {len(st.manifest.logs) - len(logs)} of the "
                                  f"{len(st.manifest.logs)} logs it learned from are not here; models are shown "
                                  "on the data that is")
            seg = read_segments(spec, [str(log) for log in logs], quiet=True)[0] if logs else None
            with progress_bar(quiet) as bar:
                task = bar.add_task("explaining models", total=sum(1 for _ in st.manifest.entries()))
                views = explain_store(st.manifest, st.model, seg, progress=lambda label: bar.update(
                    task, advance=1, description=f"explaining {label}"))
            items.append(("store", path, spec, (st, views)))
            continue
        logs = expand_log_paths([path])
        with progress_bar(quiet) as bar:
            task = bar.add_task("reading logs", total=len(logs))
            for log in logs:
                spec = pipeline_of_log(log, pipeline, recover=recover)
                episode = read_episode(log, spec, recover=recover)
                if episode.recovery is not None and not quiet:
                    err_console.print(f"{log}: {episode.recovery.text()}", markup=False)
                items.append(("log", log, spec, episode))
                bar.advance(task)
    return items


def _store_logs(st: Any, path: Path) -> list[Path]:
    """The logs a store learned from, as written in its manifest (relative to here, else to the store)."""
    found = []
    for log in st.manifest.logs:
        candidate = Path(log)
        if not candidate.exists() and not candidate.is_absolute():
            candidate = path.parent / log
        if candidate.exists():
            found.append(candidate)
    return found


def _send(items: list[tuple[str, Path, Pipeline, Any]], mode: str, save: Path | None) -> list[dict[str, Any]]:
    from ichain_cli.trace.layout import blueprint
    from ichain_cli.trace.sink import Recording
    from ichain_cli.trace.target import RerunTarget
    from ichain_cli.trace.inspect import log_episode, log_store, merge_rrds, store_blueprint

    sent: list[dict[str, Any]] = []
    url: str | None = None
    with tempfile.TemporaryDirectory(prefix="ichain-inspect-") as tmp:
        parts: list[Path] = []
        for k, (kind, path, spec, payload) in enumerate(items):
            if mode == "save":
                parts.append(Path(tmp) / f"{k}.rrd")
                target = RerunTarget("save", str(parts[-1]))
            else:
                target = RerunTarget(mode)  # type: ignore[arg-type]
            bp = blueprint(spec) if kind == "log" else store_blueprint(spec, payload[1])
            props = {"pipeline": spec.name, "kind": kind, "path": str(path)}
            if kind == "store":
                props["store_fingerprint"] = payload[0].manifest.checksum
            with Recording(target, name=f"{kind} {path.name}", properties=props, default_blueprint=bp,
                           serve_url=url) as recording:
                url = url or recording.url
                rows = (log_episode(recording.rec, spec, payload) if kind == "log"
                        else log_store(recording.rec, spec, payload[1]))
            sent.append({"kind": kind, "path": str(path), "pipeline": spec.name,
                         "recording_id": recording.rec.get_recording_id(), "rows": rows})
        if mode == "save":
            assert save is not None
            if len(parts) == 1:
                save.parent.mkdir(parents=True, exist_ok=True)
                os.replace(parts[0], save)
            else:
                merge_rrds(parts, save)
    if mode == "serve":
        serve_until_interrupted(url, f"{len(sent)} recording(s)")
    return sent


def _run_viewer(rrds: list[Path], serve: bool) -> None:
    cmd = [sys.executable, "-m", "rerun", *(["--serve-web"] if serve else []), *map(str, rrds)]
    if serve:
        with contextlib.suppress(KeyboardInterrupt):
            subprocess.run(cmd, check=False)
        return
    subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    err_console.print(f"opened {', '.join(map(str, rrds))} in the Rerun viewer")


def _report(payload: dict[str, Any], json_out: bool, line: str | None) -> None:
    if json_out:
        emit_json(payload)
    elif line:
        out_console.print(line)


def _print_description(d: dict[str, Any]) -> None:
    out_console.print(f"{d['file']}: {len(d['recordings'])} recording(s), {d['blueprints']} blueprint(s)")
    for r in d["recordings"]:
        props = ", ".join(f"{k}={v}" for k, v in r["properties"].items() if k != "store_fingerprint")
        out_console.print(f"  {r['name'] or r['recording_id']}  ({props})", markup=False)
        out_console.print(f"    timelines: {', '.join(r['timelines']) or '-'}")
        for entity, rows in r["entities"].items():
            out_console.print(f"    {entity:<40} {rows:>7} rows" if rows else f"    {entity:<40}  static")
