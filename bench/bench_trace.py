"""What Rerun tracing costs, with baselines measured in the same run:

1. `execute` of one track with the trace saved (`--rerun save:`) against the same run with `--rerun none`
   (same store, seed and track: the runs are identical step for step);
2. `inspect` of a 100,000-message log (columns: `send_columns`) against logging the same episode row
   by row with `rec.log`, both to an .rrd file.

Run: .venv/bin/python bench/bench_trace.py [--store DIR] [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

from ichain_cli.execute import follow_track, load_track
from ichain_cli.learn.fit import learn
from ichain_cli.learn.segment import segment
from ichain_cli.logs.frames import Step
from ichain_cli.logs.reader import iter_episodes, read_episode
from ichain_cli.logs.writer import write_steps
from ichain_cli.plan.follow import build_levels, chain_to, chain_top
from ichain_cli.plan.track_control import ChainModel, build_track_controller
from ichain_cli.sim.registry import make_simulator
from ichain_cli.spec import Pipeline, load_pipeline
from ichain_cli.store.store import open_store, save_store
from ichain_cli.trace.inspect import log_episode
from ichain_cli.trace.layout import blueprint, command_path, interaction_path, state_path, world_path
from ichain_cli.trace.sink import ExecutionTrace, Recording, log_path, set_step
from ichain_cli.trace.target import RerunTarget


def bench_execute(p: Pipeline, root: Path, tmp: Path, repeats: int, task: str) -> None:
    st = open_store(root)
    levels = build_levels(p, st.manifest, chain_to(p, chain_top(p)))
    waypoints = load_track(p.resolve(p.tasks[task].track), p, "car")
    chain = ChainModel(p, levels, st.model, st.support)
    env = make_simulator("car_game")
    times: dict[str, list[float]] = {"none": [], "save": []}
    steps = 0
    for r in range(repeats):
        for kind in ("none", "save"):
            controller = build_track_controller(p, st.manifest, st.model, waypoints, chain=chain)
            start = time.perf_counter()
            if kind == "none":
                result = follow_track(env, p, controller, seed=0)
            else:
                with Recording(RerunTarget("save", str(tmp / f"run{r}.rrd")), name="bench", properties={},
                               default_blueprint=blueprint(p, "car")) as rec:
                    log_path(rec.rec, waypoints)
                    trace = ExecutionTrace(rec, p, {lv.obj: lv.variables for lv in levels})
                    result = follow_track(env, p, controller, seed=0, observer=trace)
            times[kind].append(time.perf_counter() - start)
            steps = result.metrics["steps"]
    none, save = min(times["none"]), min(times["save"])
    print(f"execute {task}: {steps} steps, best of {repeats}")
    print(f"  --rerun none   {none:7.3f} s")
    print(f"  --rerun save:  {save:7.3f} s   ratio {save / none:.3f}   "
          f"(trace {1000 * (save - none) / (steps + 1):.2f} ms per step)")


def _big_log(p: Pipeline, path: Path, rows: int) -> int:
    """A car-game episode of `rows` control steps: hand, joystick, car and command, 4 messages a step."""
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(0, 0.1, size=(rows, 6)), axis=0)
    steps = [Step(k / p.rate_hz,
                  {"hand": {"x": float(np.clip(w[0], -5, 5)), "y": float(np.clip(w[1], -5, 5))},
                   "joystick": {"lr": float(np.tanh(w[2])), "fb": float(np.tanh(w[3]))},
                   "car": {"x": float(400 + np.clip(w[4], -399, 399)), "y": float(300 + np.clip(w[5], -299, 299))}},
                  {}, {"x": float(np.clip(w[0], -5, 5)), "y": float(np.clip(w[1], -5, 5))} if k < rows - 1 else None)
             for k, w in enumerate(walk)]
    write_steps(path, p, steps, source="sim")
    return 4 * rows - 1


def _row_by_row(rec: rr.RecordingStream, p: Pipeline, frame, times: np.ndarray) -> None:
    """The plain way: one rec.log per series per row."""
    values = {c: frame[c].to_numpy(dtype=float) for c in frame.columns}
    for k in range(len(frame)):
        set_step(rec, k, float(times[k]))
        for obj, spec in p.objects.items():
            for var in spec.variables:
                rec.log(state_path(obj, var), rr.Scalars(values[f"{obj}.{var}"][k]))
        for obj in ("hand", "car"):
            rec.log(world_path(obj), rr.Points2D([[values[f"{obj}.x"][k], values[f"{obj}.y"][k]]]))
        for var in p.command:
            rec.log(command_path(var), rr.Scalars(values[f"command.{var}"][k]))
        for edge in p.interactions:
            rec.log(interaction_path(edge.name), rr.Scalars(1.0))


def bench_inspect(p: Pipeline, tmp: Path, repeats: int) -> None:
    log = tmp / "big.mcap"
    messages = _big_log(p, log, 25_001)
    start = time.perf_counter()
    ep = read_episode(log, p)
    read = time.perf_counter() - start
    times: dict[str, list[float]] = {"columns": [], "rows": []}
    for r in range(repeats):
        for kind in ("columns", "rows"):
            start = time.perf_counter()
            with Recording(RerunTarget("save", str(tmp / f"{kind}{r}.rrd")), name="bench", properties={},
                           default_blueprint=blueprint(p)) as rec:
                if kind == "columns":
                    log_episode(rec.rec, p, ep)
                else:
                    _row_by_row(rec.rec, p, ep.frame, ep.times_s)
            times[kind].append(time.perf_counter() - start)
    cols, rows = min(times["columns"]), min(times["rows"])
    print(f"inspect of a {messages:,}-message log ({len(ep.frame):,} control steps; reading it: {read:.2f} s), "
          f"best of {repeats}")
    print(f"  columns (ichain inspect)  {cols:7.3f} s")
    print(f"  row by row (rec.log)      {rows:7.3f} s   columns take {cols / rows:.3f} of its time "
          f"({rows / cols:.0f}x faster)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--store", type=Path)
    parser.add_argument("--task", default="figure_eight")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    p = load_pipeline("car_game")
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        root = args.store
        if root is None:
            root = tmp / "store"
            result = learn(p, segment(p, iter_episodes([p.resolve(s) for s in p.sample_logs], p)))
            save_store(root, result.manifest, result.blobs)
        bench_execute(p, root, tmp, args.repeats, args.task)
        bench_inspect(p, tmp, args.repeats)


if __name__ == "__main__":
    main()
