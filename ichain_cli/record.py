"""Recording demonstrations: a simulator's scripted demonstrators written out as ichain-log/1 logs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from ichain_cli.errors import IchainError, SimulatorError, UsageError, did_you_mean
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


def record_demonstrations(env: gym.Env, p: Pipeline, out: Path, *, episodes: int, seed: int,
                          kinds: Sequence[str] | None = None, steps: int | None = None,
                          progress: Callable[[RecordedLog], None] | None = None) -> list[RecordedLog]:
    """Write `episodes` logs of each kind of demonstration to `out/<kind>-<i>.mcap`.

    Episode i of kind k draws from a generator seeded by (seed, k, i), so the same seed gives the
    same message data, and each log starts an hour after the previous one on a fixed epoch.
    """
    demos = demonstrations_of(env, p)
    if kinds:
        known = {d.kind: d for d in demos}
        for kind in kinds:
            if kind not in known:
                raise UsageError(f"no demonstration kind '{kind}' ({did_you_mean(kind, known)})", where="--kind")
        demos = tuple(known[k] for k in kinds)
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
