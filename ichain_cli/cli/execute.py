"""`ichain execute`: follow a track with the learned chain against a simulator, and record the run."""

from __future__ import annotations

from pathlib import Path

import typer

from ichain_cli.cli.common import JsonOption, emit_json, err_console, handles_errors, out_console
from ichain_cli.cli.sim import resolve_simulator
from ichain_cli.errors import StoreError, UsageError, did_you_mean
from ichain_cli.execute import follow_track, load_track, record_run
from ichain_cli.plan.follow import ChainController, build_levels, chain_to, chain_top
from ichain_cli.spec import load_pipeline
from ichain_cli.store.store import open_store

@handles_errors
def execute(
    pipeline: str = typer.Argument(..., help="Pipeline spec: a YAML path or a built-in name."),
    track: str = typer.Option(None, "--track", help="CSV of waypoints (header x,y) for the chain's last object."),
    task: str = typer.Option(None, "--task", help="A task of the pipeline that names a track."),
    store: Path = typer.Option(..., "--store", "-s", help="Model store learned for this pipeline."),
    sim: str = typer.Option(None, "--sim", help="Simulator: registered id, pipeline name or package.module:Class "
                                                "(default: the pipeline's)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulator's reset."),
    steps: int = typer.Option(1000, "--steps", min=1, help="Give up after this many control steps."),
    record: Path = typer.Option(None, "--record", help="Write the run as an ichain-log/1 log (learnable)."),
    json_out: bool = JsonOption,
) -> None:
    """Follow a track with successive trajectory following (paper Algorithm 1, Sect. 3.2.2): each
    control step re-reads the state, plans the car's next position along the path within what it can
    do in one step, inverts it level by level down to the robot hand, and sends the hand's target.

    Prints the paper's tracking error (mean distance of executed positions to the discretised
    path), its maximum, path coverage, steps and the controller's compute per step. Exit 1 if the
    path was not finished within --steps.

    Example: ichain execute car_game --task figure_eight --store stores/car --record runs/fig8.mcap
    """
    spec = load_pipeline(pipeline)
    if (track is None) == (task is None):
        raise UsageError("give exactly one of --track CSV or --task NAME", where="--track/--task")
    if task is not None:
        if task not in spec.tasks:
            raise UsageError(f"pipeline {spec.name} has no task '{task}' ({did_you_mean(task, spec.tasks)})",
                             where="--task")
        if spec.tasks[task].track is None:
            raise UsageError(f"task '{task}' is a goal task, not a track; trajectory following needs a track",
                             where="--task")
        track_path = spec.resolve(spec.tasks[task].track)  # type: ignore[arg-type]
    else:
        track_path = Path(track)
    st = open_store(store)
    if st.manifest.pipeline != spec.name:
        raise StoreError(f"store holds pipeline '{st.manifest.pipeline}', not '{spec.name}'", file=str(store))
    env, _ = resolve_simulator(sim or spec.simulator or spec.name, str(spec.source) if spec.source else None)
    levels = build_levels(spec, st.manifest, chain_to(spec, chain_top(spec)))
    waypoints = load_track(track_path, spec, levels[-1].obj)
    controller = ChainController(spec, levels, st.model)
    result = follow_track(env, spec, controller, waypoints, seed=seed, max_steps=steps)
    if record is not None:
        record_run(record, spec, result, seed, f"execute {track_path.name} with {store}")
    m = result.metrics
    if json_out:
        emit_json({"pipeline": spec.name, "track": str(track_path), "store": str(store), "seed": seed,
                   "record": str(record) if record else None, **m})
    else:
        out_console.print(f"{track_path.name}: {m['steps']} steps, mean error {m['mean_error_px']:.3f} px "
                          f"(max {m['max_error_px']:.2f}), coverage {100 * m['coverage']:.1f} %, "
                          f"controller {m['compute_ms_per_step']:.2f} ms/step"
                          + ("" if m["success"] else f" — not finished within {steps} steps"))
        if record is not None:
            err_console.print(f"recorded the run in {record}")
    if not m["success"]:
        raise typer.Exit(1)
