"""`ichain demo`: the paper's car game end to end on the bundled sample logs."""

from __future__ import annotations

from pathlib import Path

import typer

from ichain_cli.cli.common import JsonOption, emit_json, err_console, handles_errors, out_console
from ichain_cli.cli.learning import fit_store
from ichain_cli.cli.runs import ControllerOption, open_chain, run_job, track_job
from ichain_cli.cli.sim import simulator_for
from ichain_cli.errors import EXIT_FAILED
from ichain_cli.learn.estimators import usable_cores
from ichain_cli.execute import load_track
from ichain_cli.plan.collapsed import TensorCache
from ichain_cli.plan.follow import plan_levels
from ichain_cli.plan.planfile import Plan, save_plan
from ichain_cli.plan.track_control import MARGIN, ChainModel, build_track_controller, check_controller
from ichain_cli.spec import DEFAULT_MAX_STEPS, load_pipeline
from ichain_cli.trace.target import RerunTarget


PAPER_ERRORS_PX = (0.790, 1.248, 1.866)  # Sect. 5.1, its three "complex trajectories"


@handles_errors
def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", "-o", help="Folder for the store, plans and recorded runs."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the simulator's resets."),
    controller_kind: str = ControllerOption,
    json_out: bool = JsonOption,
) -> None:
    """The paper's car game end to end on the bundled sample logs.

    Learn hand->joystick from robot self-play and joystick->car from human driving, plan and execute
    every bundled track, record the runs, and print the tracking errors next to the paper's (0.790,
    1.248, 1.866 px on its three trajectories).

    Example: ichain demo --out out/demo
    """
    check_controller(controller_kind, "--controller")
    spec = load_pipeline("car_game")
    store = out / "store"
    _, learned, _ = fit_store(spec, None, store, refit=False, quiet=json_out, jobs=usable_cores())
    if not json_out:
        err_console.print(f"learned {store}: fitted {len(learned.fitted)} models, reused {len(learned.reused)}")
    st, levels = open_chain(spec, store)
    chain = ChainModel(spec, levels, st.model, st.support, TensorCache(st.root / "cache" / "tables")) \
        if controller_kind != "greedy" else None
    env = simulator_for(spec)
    rows = []
    for name, task in ((n, t) for n, t in spec.tasks.items() if t.track):
        track_path = spec.resolve(task.track)  # type: ignore[arg-type]
        waypoints = load_track(track_path, spec, levels[-1].obj)
        save_plan(out / "plans" / f"{name}.json",
                  Plan(pipeline=spec.name, task=name, track=str(track_path), waypoints=[tuple(w) for w in waypoints],
                       chain=[lv.obj for lv in levels], levels=plan_levels(levels), margin=MARGIN, store=str(store)))
        trace_file = out / "runs" / f"{name}.rrd"
        controller = build_track_controller(spec, st.manifest, st.model, waypoints, controller_kind, chain=chain)
        job = track_job(levels, waypoints, controller, name=f"demo {name} seed {seed}", description=f"demo: {name}",
                        max_steps=DEFAULT_MAX_STEPS)
        result, _ = run_job(spec, st, job, env, seed=seed, record=out / "runs" / f"{name}.mcap",
                            target=RerunTarget("save", str(trace_file)), quiet=json_out)
        rows.append({"task": name, "record": str(out / "runs" / f"{name}.mcap"), "rerun": str(trace_file),
                     **result.metrics})
    ok = all(r["success"] for r in rows)
    if json_out:
        emit_json({"store": str(store), "controller": controller_kind, "runs": rows, "paper_errors_px": list(PAPER_ERRORS_PX), "ok": ok})
    else:
        out_console.print(f"{'track':<14} {'mean error':>11} {'max':>7} {'coverage':>9} {'steps':>6} {'ms/step p99':>12}")
        for r in rows:
            out_console.print(f"{r['task']:<14} {r['mean_error_px']:>8.3f} px {r['max_error_px']:>7.2f} "
                              f"{100 * r['coverage']:>8.1f}% {r['steps']:>6} {r['compute_ms_p99']:>12.2f}")
        out_console.print("paper (Sect. 5.1, its three trajectories): "
                          + ", ".join(f"{e:.3f}" for e in PAPER_ERRORS_PX) + " px")
        out_console.print(f"runs recorded in {out / 'runs'} (see them with: ichain logs info {out / 'runs'}; "
                          f"watch one with: ichain inspect {out / 'runs' / 'circle.rrd'})")
    if not ok:
        raise typer.Exit(EXIT_FAILED)
