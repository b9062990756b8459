"""`ichain learn`, `ichain evaluate` and `ichain store show`: fit, score and list the per-edge models."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from ichain_cli.cli.common import (
    JsonOption,
    RecoverOption,
    emit_json,
    err_console,
    handles_errors,
    out_console,
    progress_bar,
    stage,
)
from ichain_cli.errors import UsageError
from ichain_cli.learn.estimators import check_estimator_params, local_workers, usable_cores
from ichain_cli.learn.evaluate import evaluate as evaluate_models
from ichain_cli.learn.evaluate import models_to_score
from ichain_cli.learn.distributed import cluster_client, fitting_on, parse_cluster, segment_on
from ichain_cli.learn.fit import LearnResult
from ichain_cli.learn.fit import learn as fit_models
from ichain_cli.learn.segment import Segments, segment
from ichain_cli.logs.reader import expand_log_paths, read_episode
from ichain_cli.spec import Pipeline, load_pipeline
from ichain_cli.store.manifest import EdgeEntry, ModelEntry
from ichain_cli.store.store import (
    Store,
    library_versions,
    open_store,
    save_store,
    store_lock,
)

store_app = typer.Typer(rich_markup_mode="markdown", help="Model stores: what a store holds.", no_args_is_help=True)


def read_segments(spec: Pipeline, logs: list[str] | None, quiet: bool, recover: bool = False, client: Any = None
                  ) -> tuple[Segments, list[Path]]:
    """Read the logs (default: the pipeline's sample logs) with a progress bar, and segment them: here, or a
    task per log on a Dask cluster's `client` (`learn.distributed`: the same segments)."""
    if not logs:
        if not spec.sample_logs:
            raise UsageError(f"pipeline {spec.name} names no sample_logs; give LOGS")
        logs = [str(spec.resolve(s)) for s in spec.sample_logs]
    paths = expand_log_paths(logs)
    with progress_bar(quiet) as bar:
        task = bar.add_task("reading logs" + (" on the cluster" if client is not None else ""), total=len(paths))
        if client is not None:
            seg, recovered = segment_on(client, spec, paths, recover, lambda: bar.advance(task))
        else:
            episodes = []
            for path in paths:
                episodes.append(read_episode(path, spec, recover=recover))
                bar.advance(task)
            seg = segment(spec, episodes)
            recovered = [(ep.path, ep.recovery) for ep in episodes if ep.recovery is not None]
    for path, recovery in recovered if not quiet else ():
        err_console.print(f"{path}: {recovery.text()}", markup=False)
    return seg, paths


def _summary(entry: ModelEntry | None) -> dict[str, Any] | None:
    if entry is None:
        return None
    return {"estimator": entry.estimator, "params": entry.params, "n_samples": entry.n_samples,
            "metrics": entry.metrics, "file": entry.file}


def _mean(d: dict[str, Any] | None) -> float | None:
    values = [v for v in (d or {}).values() if v is not None]
    return sum(values) / len(values) if values else None


def _fmt(x: float | None, spec: str = ".3g") -> str:
    return "-" if x is None else format(x, spec)


def edge_status(e: EdgeEntry) -> str:
    """"reused", "fitted", or "no data": an edge without a forward model was learned from nothing (its
    classifiers alone, fitted on steps where it never worked, cannot move anything)."""
    if "forward" not in e.models:
        return "no data"
    return "reused" if e.reused else "fitted"


def _no_data_warning(name: str, e: EdgeEntry) -> str:
    why = e.missing.get("forward", "no steps with the edge active")
    return (f"warning: edge {name} has no data ({why}): nothing can be planned through it; logs in which "
            f"{e.from_} and {e.to} are both logged and the edge is active (labelled) would cover it")


def _edge_row(name: str, e: EdgeEntry) -> list[str]:
    fwd, inv = e.models.get("forward"), e.models.get("inverse")
    act, deact = e.models.get("activation"), e.models.get("deactivation")
    ba = [m.metrics.get("balanced_accuracy") for m in (act, deact) if m is not None]
    return [name, str(fwd.n_samples if fwd else 0),
            _fmt(_mean(fwd.metrics.get("rmse")) if fwd else None), _fmt(_mean(fwd.metrics.get("r2")) if fwd else None),
            _fmt(_mean(inv.metrics.get("rmse")) if inv else None), _fmt(_mean(inv.metrics.get("r2")) if inv else None),
            " / ".join(_fmt(b, ".3f") for b in ba) or "-",
            edge_status(e) + ("" if "forward" in e.models else ": " + "; ".join(e.missing.values()))]


def fit_store(spec: Pipeline, logs: list[str] | None, store: Path, *, refit: bool, quiet: bool,
              recover: bool = False, cluster: str | None = None, jobs: int = 1
              ) -> tuple[Store, LearnResult, list[Path]]:
    """Read, segment, fit (reusing what the store already holds) and save: the work of `ichain learn`, in this
    process (with `jobs` worker processes to fit in, `estimators.local_workers`) or on a
    Dask cluster (`learn.distributed`): the same store either way. The store is held for the whole of it: a
    second learner on the same store waits."""
    check_estimator_params(spec)   # before the store is touched or any log read
    if cluster is not None:
        parse_cluster(cluster)
    with store_lock(store, on_wait=lambda: err_console.print(f"waiting for another ichain learn on {store} ...")):
        if cluster is None:
            with local_workers(jobs):
                return _fit_store(spec, logs, store, refit=refit, quiet=quiet, recover=recover)
        with contextlib.ExitStack() as stack:
            with stage(f"starting the cluster {cluster}", quiet):
                client = stack.enter_context(cluster_client(cluster))
            return _fit_store(spec, logs, store, refit=refit, quiet=quiet, recover=recover, client=client)


def _fit_store(spec: Pipeline, logs: list[str] | None, store: Path, *, refit: bool, quiet: bool,
               recover: bool, client: Any = None) -> tuple[Store, LearnResult, list[Path]]:
    previous = None
    if (store / "manifest.json").exists() and not refit:
        previous = open_store(store, spec.name, hint="use another --store, or --refit to replace it")
    seg, paths = read_segments(spec, logs, quiet, recover, client)
    total = sum(1 + 1 + (e.activation is not None) * 2 for e in seg.edges.values()) + len(seg.passive) + len(seg.joint)
    with progress_bar(quiet) as bar:
        task = bar.add_task("fitting", total=total)
        with fitting_on(client) if client is not None else contextlib.nullcontext():
            result = fit_models(spec, seg, previous=previous.manifest if previous else None, refit=refit,
                                exists=previous.has if previous else (lambda e: False),
                                load=previous.model if previous else None, logs=[str(p) for p in paths],
                                progress=lambda label: bar.update(task, advance=1, description=f"fitting {label}"))
    saved = save_store(store, result.manifest, result.blobs)
    return saved, result, paths


@handles_errors
def learn(
    pipeline: str = typer.Argument(..., help="Pipeline spec: a YAML path or a built-in name."),
    logs: list[str] = typer.Argument(None, help="Logs or folders (default: the pipeline's sample logs)."),
    store: Path = typer.Option(..., "--store", "-s", help="Model store folder (created or updated)."),
    refit: bool = typer.Option(False, "--refit", help="Refit every model, even those whose data is unchanged."),
    recover: bool = RecoverOption,
    cluster: str = typer.Option(None, "--cluster", metavar="local[:N]|tcp://HOST:PORT",
                                help="Read and fit on a Dask cluster (the `dask` extra): local:N starts N worker "
                                     "processes here, tcp://HOST:PORT uses a running `dask scheduler` (its workers "
                                     "must see the logs and the store at the same paths). The same store as without."),
    jobs: int = typer.Option(None, "--jobs", "-j", min=1,
                             help="Worker processes, forked from this one, to fit the models in (whole models, "
                                  "and the cross-validation folds of boosted trees, networks and Gaussian processes). "
                                  "Default: one per core; 1: everything in this process. The same store either way."),
    json_out: bool = JsonOption,
) -> None:
    """Segment the logs by interaction and fit every edge's models into a model store.

    Per edge i->j: forward (s_j(t), s_i(t+1)) -> s_j(t+1) with a noise model, inverse
    (s_j(t), s_j(t+1)) -> s_i(t+1), and for labelled edges activation and deactivation classifiers;
    per object its passive dynamics (paper Sect. 3.1, 4.1). Logs may be unordered and each may cover
    only part of the graph. Models whose data and estimator are unchanged are reused, not refit —
    the paper's transfer: swap the game's logs and only joystick->car is relearned.

    Example: ichain learn car_game --store stores/car
    """
    spec = load_pipeline(pipeline)
    saved, result, paths = fit_store(spec, logs, store, refit=refit, quiet=json_out, recover=recover, cluster=cluster,
                                     jobs=jobs or usable_cores())
    m = saved.manifest
    empty = [name for name, e in m.edges.items() if edge_status(e) == "no data"]
    for name in empty:
        err_console.print(_no_data_warning(name, m.edges[name]), markup=False)
    if json_out:
        emit_json({"store": str(store), "pipeline": spec.name, "logs": len(paths),
                   "edges": [{"from": e.from_, "to": e.to, "n_samples": e.models["forward"].n_samples
                              if "forward" in e.models else 0,
                              **{role: _summary(e.models.get(role)) for role in
                                 ("forward", "inverse", "activation", "deactivation")},
                              "missing": e.missing, "reused": e.reused, "status": edge_status(e)}
                             for e in m.edges.values()],
                   "passive": {o: _summary(x) for o, x in m.passive.items()},
                   "joint": {k: _summary(x) for k, x in m.joint.items()},
                   "fitted": len(result.fitted), "reused": len(result.reused)})
        return
    table = Table(title=f"{spec.name}: {len(paths)} logs -> {store}", show_lines=False)
    for col in ("edge", "samples", "fwd RMSE", "fwd R²", "inv RMSE", "inv R²", "act / deact bal. acc.", ""):
        table.add_column(col)
    for name, e in m.edges.items():
        table.add_row(*_edge_row(name, e))
    Console(highlight=False, width=max(out_console.width, 120)).print(table)
    reused = [n for n, e in m.edges.items() if e.reused]
    out_console.print(f"fitted {len(result.fitted)} models, reused {len(result.reused)}"
                      + (f" (edges reused: {', '.join(reused)})" if reused else "")
                      + "; RMSE is the mean over outputs, in their units, cross-validated")


@handles_errors
def evaluate(
    pipeline: str = typer.Argument(..., help="Pipeline spec: a YAML path or a built-in name."),
    logs: list[str] = typer.Argument(..., help="Held-out logs or folders."),
    store: Path = typer.Option(..., "--store", "-s", help="Model store to score."),
    json_out: bool = JsonOption,
) -> None:
    """Score the stored models on held-out logs.

    Forward and inverse RMSE (in the variables' units) and R², the inverse's effect error through the
    forward model, and the classifiers' balanced accuracy.

    Example: ichain evaluate car_game heldout/ --store stores/car --json
    """
    spec = load_pipeline(pipeline)
    st = open_store(store, spec.name)
    seg, paths = read_segments(spec, logs, json_out)
    with progress_bar(json_out) as bar:
        task = bar.add_task("scoring", total=models_to_score(st.manifest, seg))
        report = evaluate_models(st.manifest, seg, st.model,
                                 progress=lambda label: bar.update(task, advance=1, description=f"scoring {label}"))
    if json_out:
        emit_json({"store": str(store), "pipeline": spec.name, "logs": len(paths), **report})
        return
    table = Table(title=f"{spec.name}: stored models on {len(paths)} held-out logs")
    for col in ("edge", "samples", "fwd RMSE", "fwd R²", "inv RMSE", "inv R²", "effect RMSE", "act / deact bal. acc."):
        table.add_column(col)
    for row in report["edges"]:
        fwd, inv = row.get("forward", {}), row.get("inverse", {})
        ba = [row[r].get("balanced_accuracy") for r in ("activation", "deactivation") if r in row]
        table.add_row(f"{row['from']}/{row['to']}", str(row["n_samples"]), _fmt(_mean(fwd.get("rmse"))),
                      _fmt(_mean(fwd.get("r2"))), _fmt(_mean(inv.get("rmse"))), _fmt(_mean(inv.get("r2"))),
                      _fmt(_mean(inv.get("effect_rmse"))), " / ".join(_fmt(b, ".3f") for b in ba) or "-")
    Console(highlight=False, width=max(out_console.width, 120)).print(table)


@store_app.command()
@handles_errors
def show(
    store: Path = typer.Argument(..., help="Model store folder."),
    verify: bool = typer.Option(False, "--verify", help="Load every model file, checking its sha256 and types."),
    json_out: bool = JsonOption,
) -> None:
    """List what a model store holds.

    Per edge its models, estimators, samples and metrics; passive and joint models; the library
    versions it was fitted with, and any drift from those installed.

    Example: ichain store show stores/car --verify
    """
    st = open_store(store)
    if verify:
        with progress_bar(json_out) as bar:
            task = bar.add_task("verifying models", total=sum(1 for _ in st.manifest.entries()))
            st.verify(progress=lambda: bar.advance(task))
    m = st.manifest
    drift = {k: (v, library_versions().get(k)) for k, v in m.versions.items() if library_versions().get(k) != v}
    if json_out:
        emit_json({"store": str(store), "verified": verify, "drift": drift,
                   **m.model_dump(mode="json", by_alias=True)})
        return
    out_console.print(f"{store}: pipeline {m.pipeline}, {len(m.logs)} logs, "
                      f"{sum(1 for _ in m.entries())} models" + (" (all verified)" if verify else ""))
    for name, e in m.edges.items():
        roles = ", ".join(f"{r} {x.estimator}({x.n_samples})" for r, x in e.models.items())
        missing = "; ".join(f"{r}: {why}" for r, why in e.missing.items())
        out_console.print(f"  edge {name:<24} {roles}" + (f"  [missing {missing}]" if missing else ""))
    for obj, x in m.passive.items():
        out_console.print(f"  passive {obj:<21} {x.estimator}({x.n_samples})")
    for key, x in m.joint.items():
        out_console.print(f"  joint {key:<23} {x.estimator}({x.n_samples})")
    for lib, (was, now) in drift.items():
        out_console.print(f"  [yellow]fitted with {lib} {was}, installed {now}[/]")
