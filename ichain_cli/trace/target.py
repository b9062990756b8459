"""Where a recording goes (`--rerun none|save:PATH|spawn|serve|connect:URL`), checked before any work.

Free of rerun itself, so that parsing a command line does not pay for importing it.
"""

from __future__ import annotations

import os
import socket
import sys
from dataclasses import dataclass
from typing import Literal
from urllib.parse import urlparse

from ichain_cli.errors import UsageError, did_you_mean

KINDS = ("none", "save", "spawn", "serve", "connect")


@dataclass(frozen=True)
class RerunTarget:
    """A parsed --rerun value."""

    kind: Literal["none", "save", "spawn", "serve", "connect"]
    arg: str | None = None

    def __str__(self) -> str:
        return f"{self.kind}:{self.arg}" if self.arg else self.kind


def parse_target(text: str, option: str = "--rerun") -> RerunTarget:
    kind, _, arg = text.partition(":")
    if kind not in KINDS:
        raise UsageError(f"'{text}' is not a Rerun target ({did_you_mean(kind, KINDS)}); "
                         "use none, save:PATH, spawn, serve or connect:URL", where=option)
    if kind == "save" and not arg:
        raise UsageError("save needs a path, as in save:run.rrd", where=option)
    if kind in ("none", "spawn", "serve") and arg:
        raise UsageError(f"{kind} takes no argument (got '{arg}')", where=option)
    return RerunTarget(kind, arg or None)  # type: ignore[arg-type]


def has_display() -> bool:
    """Whether a viewer window can open here. Without one, rerun's spawn retries for ~20 s before failing."""
    if sys.platform != "linux":
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_display(option: str) -> None:
    if not has_display():
        raise UsageError("no display to open the Rerun viewer on (neither DISPLAY nor WAYLAND_DISPLAY is set)",
                         where=option, hint="save the recording with --save OUT.rrd (or --rerun save:OUT.rrd), "
                                            "or serve it with --serve and connect a viewer from elsewhere")


def check_listening(url: str) -> None:
    """Fail at once when nothing listens at a viewer's URL: rerun would retry, then block on flush."""
    parsed = urlparse(url)
    if not parsed.scheme.startswith("rerun") or not parsed.hostname:
        raise UsageError(f"'{url}' is not a Rerun URL", where="--rerun connect",
                         hint="like rerun+http://127.0.0.1:9876/proxy")
    try:
        socket.create_connection((parsed.hostname, parsed.port or 9876), timeout=2).close()
    except OSError as err:
        raise UsageError(f"no Rerun viewer listens at {url} ({err.strerror or err})", where="--rerun connect",
                         hint="start one with `rerun`, or save the trace with --rerun save:RUN.rrd") from err
