"""Recording: a simulator's scripted demonstrators, or a run of ichain's own, written out as ichain-log/1 logs.

The only place outside the simulators that reads their ground-truth labels (`info["interactions"]`), to
write them into a log; planning and execution never do."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ichain_cli.errors import IchainError, SimulatorError, UsageError, did_you_mean
from ichain_cli.logs.frames import Step
from ichain_cli.logs.writer import EPOCH_NS, write_steps
from ichain_cli.sim.demos import Demonstration, babbling
from ichain_cli.spec import Pipeline

HOUR_NS = 3_600 * 10**9


@dataclass(frozen=True)
class RecordedLog:
    path: Path
    kind: str
    source: str
    steps: int


def demonstrations_of(env: gym.Env, p: Pipeline) -> tuple[Demonstration, ...]:
    """The simulator's own demonstrators, or random babbling for a simulator that has none."""
    return tuple(getattr(env.unwrapped, "demonstrations", ()) or ()) or (babbling(p),)


def chosen_demonstrations(env: gym.Env, p: Pipeline, kinds: Sequence[str] | None = None
                          ) -> tuple[Demonstration, ...]:
    """The kinds of demonstration a recording writes: those named (a UsageError for one the simulator does
    not offer), else the simulator's default ones (`Demonstration.default`)."""
    demos = demonstrations_of(env, p)
    if not kinds:
        return tuple(d for d in demos if d.default) or demos
    known = {d.kind: d for d in demos}
    for kind in kinds:
        if kind not in known:
            raise UsageError(f"no demonstration kind '{kind}' ({did_you_mean(kind, known)})", where="--kind")
    return tuple(known[k] for k in kinds)


def record_demonstrations(env: gym.Env, p: Pipeline, out: Path, *, episodes: int, seed: int,
                          kinds: Sequence[str] | None = None, steps: int | None = None,
                          progress: Callable[[RecordedLog], None] | None = None,
                          overwrite: bool = False) -> list[RecordedLog]:
    """Write `episodes` logs of each kind of demonstration to `out/<kind>-<i>.mcap`.

    Episode i of kind k draws from a generator seeded by (seed, k, i), so the same seed gives the
    same message data, and each log starts an hour after the previous one on a fixed epoch. A log
    already there is refused before anything is recorded, unless `overwrite`.
    """
    demos = chosen_demonstrations(env, p, kinds)
    there = [out / f"{demo.kind}-{i:03d}.mcap" for demo in demos for i in range(episodes)]
    there = [path for path in there if path.exists()]
    if there and not overwrite:
        more = f" and {len(there) - 1} more of the logs it would write" if len(there) > 1 else ""
        raise UsageError(f"{there[0]} already exists{more}", where="--out",
                         hint="add --overwrite to replace them, or record into another folder")
    written: list[RecordedLog] = []
    for k, demo in enumerate(demos):
        for i in range(episodes):
            rng = np.random.default_rng([seed, k, i])
            path = out / f"{demo.kind}-{i:03d}.mcap"
            try:
                n = write_steps(path, p, demo.run(env, rng, steps or demo.steps), source=demo.source,
                                objects=demo.objects, log_command=demo.log_command, seed=seed,
                                description=f"{demo.kind} #{i}: {demo.description}",
                                start_ns=EPOCH_NS + (k * episodes + i) * HOUR_NS)
            except IchainError:
                raise
            except Exception as err:  # a user simulator may raise anything; what was recorded is kept
                raise SimulatorError(f"{type(err).__name__}: {err}", where=f"recording {demo.kind} #{i}",
                                     hint=f"the steps before it are in {path}") from err
            written.append(RecordedLog(path, demo.kind, demo.source, n))
            if progress:
                progress(written[-1])
    return written


def record_run(path: str | Path, p: Pipeline, steps: list[Step], infos: list[dict[str, Any]], seed: int,
               description: str) -> None:
    """A run (execute.run's steps, and the simulator's info at each) as ichain-log/1, so it can be learned
    from: with the simulator's ground-truth labels where it reports them at every step, else with the
    labels the run estimated (and the log's metadata says so)."""
    truth = len(infos) == len(steps) and all("interactions" in i for i in infos)
    if truth:
        steps = [replace(s, interactions=dict(i["interactions"])) for s, i in zip(steps, infos)]
    write_steps(path, p, steps, source="sim", seed=seed, description=description,
                labels=None if truth else "estimated")
