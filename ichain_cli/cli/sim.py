"""`ichain sim`: list the registered simulators and check any simulator against the protocol."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import typer

from ichain_cli.cli.common import (
    JsonOption,
    emit_json,
    err_console,
    handles_errors,
    out_console,
    stage,
)
from ichain_cli.errors import SimulatorError
from ichain_cli.sim.protocol import check_simulator
from ichain_cli.sim.registry import (
    BUILTIN,
    BY_PIPELINE,
    make_simulator,
    simulator_pipeline,
)
from ichain_cli.spec import Pipeline, load_pipeline

app = typer.Typer(rich_markup_mode="markdown", help="Simulators: the built-in ones, and checking your own against docs/simulator-protocol.md.",
                  no_args_is_help=True)


def resolve_simulator(name: str, pipeline: str | None, near: Path | None = None) -> tuple[gym.Env, Pipeline]:
    """The simulator and the pipeline spec it follows (its own `pipeline`, or --pipeline); a module:Class is
    also looked for in `near` (the folder of a spec that names it)."""
    env = make_simulator(name, near)
    declared = simulator_pipeline(env, name)
    spec = load_pipeline(pipeline or declared)
    if not spec.names_this_domain(declared):
        raise SimulatorError(f"simulator is for pipeline '{declared}' but the spec is '{spec.name}'", file=name,
                             where="--pipeline", hint="a spec of another name serves when its objects, command "
                                                      "and edges are the simulator's pipeline's")
    return env, spec


def simulator_for(spec: Pipeline, sim: str | None = None) -> gym.Env:
    """The simulator a command runs a pipeline's task against: `--sim` if given, else the one the spec
    names, else the built-in of the pipeline's name; checked to follow the spec."""
    near = spec.source.parent if spec.source and spec.simulator and not sim else None
    env, _ = resolve_simulator(sim or spec.simulator or spec.name, str(spec.source) if spec.source else None, near)
    return env


@app.command("list")
@handles_errors
def list_(json_out: bool = JsonOption) -> None:
    """List the built-in simulators and the kinds of demonstration each records."""
    rows = []
    for env_id, entry in BUILTIN.items():
        env = make_simulator(env_id)
        pipe = simulator_pipeline(env, env_id)
        demos = getattr(env.unwrapped, "demonstrations", ())
        rows.append({"id": env_id, "entry_point": entry, "pipeline": pipe, "demonstrations": [d.kind for d in demos],
                     "on_request": [d.kind for d in demos if not d.default]})
    if json_out:
        emit_json({"simulators": rows})
        return
    for r in rows:
        kinds = [k + (" (with --kind)" if k in r["on_request"] else "") for k in r["demonstrations"]]
        out_console.print(f"{r['id']:<26} pipeline {r['pipeline']:<16} demonstrations: {', '.join(kinds)}")
    out_console.print(f"Short names: {', '.join(BY_PIPELINE)}; your own: package.module:Class")


@app.command()
@handles_errors
def check(
    sim: str = typer.Argument(..., help="A registered id, a pipeline name, or package.module:Class."),
    pipeline: str = typer.Option(None, "--pipeline", help="The spec it follows, if not a built-in pipeline."),
    steps: int = typer.Option(20, "--steps", min=1, help="Steps per rollout."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the simulator's resets."),
    json_out: bool = JsonOption,
) -> None:
    """Check a simulator against the protocol of docs/simulator-protocol.md.

    Gymnasium's own check_env first (spaces, reset and step, seeding); then dict observations with
    every object and variable inside the spec's ranges, info["time"] increasing, info["interactions"]
    (optional: a real robot has none) with a bool for every edge where reported, a `pipeline`
    attribute, and identical rollouts after reset(seed=...). Exit 2 naming the first broken rule.

    Example: ichain sim check mypackage.sims:MyCarGame --pipeline my_car.yaml
    """
    env, spec = resolve_simulator(sim, pipeline)
    with stage(f"checking {sim}: Gymnasium's checker, then two rollouts of {steps} steps", json_out):
        check_simulator(env, spec, steps=steps, seed=seed)
    if json_out:
        emit_json({"simulator": sim, "pipeline": spec.name, "ok": True, "steps": steps})
    else:
        err_console.print(f"{sim}: follows the simulator protocol for pipeline {spec.name} ({steps} steps, seed {seed})")
