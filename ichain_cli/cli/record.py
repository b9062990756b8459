"""`ichain record`: labelled demonstration logs from a built-in or user simulator."""

from __future__ import annotations

from pathlib import Path

import typer

from ichain_cli.cli.common import JsonOption, emit_json, err_console, handles_errors, progress_bar
from ichain_cli.cli.sim import resolve_simulator
from ichain_cli.record import chosen_demonstrations, record_demonstrations


@handles_errors
def record(
    sim: str = typer.Argument(..., help="car_game, water_dispenser, microwave, a registered id (ichain/CarGame-v0) "
                                        "or package.module:Class of your own simulator."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder to write the logs to (created if missing)."),
    episodes: int = typer.Option(5, "--episodes", "-n", min=1, help="Logs to write of EACH kind of demonstration."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed: the same seed gives the same message data."),
    kind: list[str] = typer.Option(None, "--kind", help="Only these kinds of demonstration (repeatable)."),
    steps: int = typer.Option(None, "--steps", min=1, help="Control steps per episode (default: each kind's own)."),
    pipeline: str = typer.Option(None, "--pipeline", help="Pipeline spec of a module:Class simulator "
                                                          "(default: the built-in named by its `pipeline`)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace logs of the same names already in --out "
                                                              "(without it, they are refused before recording)."),
    json_out: bool = JsonOption,
) -> None:
    """Record labelled demonstrations (ichain-log/1 MCAP) with the simulator's scripted demonstrators.

    car_game writes robot self-play logs (hand, joystick, command; no car) and human-driving logs
    (joystick, car; no hand), as the paper's Sect. 5.1 learned each chain level from a different source;
    `--kind end_to_end` writes the robot babbling while the car moves, everything logged (the data of
    the monolithic baselines of `ichain experiment`).
    water_dispenser and microwave write short unordered skill demonstrations (Sect. 5.2, Sect. 4),
    labelled from the simulator's ground truth. A simulator without demonstrators of its own gets random babbling.

    Example: ichain record car_game --episodes 5 --out logs/car --seed 1
    """
    env, spec = resolve_simulator(sim, pipeline)
    total = episodes * len(chosen_demonstrations(env, spec, kind or None))
    with progress_bar(json_out) as bar:
        task = bar.add_task(f"recording {spec.name}", total=total)
        logs = record_demonstrations(env, spec, out, episodes=episodes, seed=seed, kinds=kind or None,
                                     steps=steps, progress=lambda log: bar.advance(task), overwrite=overwrite)
    if json_out:
        emit_json({"pipeline": spec.name, "out": str(out), "seed": seed,
                   "logs": [{"path": str(l.path), "kind": l.kind, "source": l.source, "steps": l.steps}
                            for l in logs]})
        return
    for log in logs:
        err_console.print(f"wrote {log.path}  ({log.kind}, {log.source}, {log.steps} steps)")
    held = len(list(out.glob("*.mcap")))
    err_console.print(f"wrote {len(logs)} logs ({held} in {out}); see them with: ichain logs info {out}")
