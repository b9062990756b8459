"""The IchainError tree: every failure a user can cause, each with what, where and a hint."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

# The exit codes scripts rely on (docs/cli.md): the one place they are numbers.
EXIT_FAILED = 1        # the task was understood and ran (or was planned for) but did not succeed
EXIT_BAD_INPUT = 2     # a spec, log, store, plan, simulator or option that is wrong
EXIT_INTERRUPTED = 130  # Ctrl-C


class IchainError(Exception):
    """Base of ichain's own errors; the CLI prints `str(err)` as one line and exits with `exit_code`."""

    exit_code = EXIT_BAD_INPUT

    def __init__(self, what: str, *, file: str | None = None, where: str | None = None,
                 hint: str | None = None, problems: list[dict[str, str | None]] | None = None) -> None:
        self.what = what
        self.file = file
        self.where = where
        self.hint = hint
        self.problems = problems   # every problem found, where the line names the first ("and N more")
        super().__init__(self.message())

    def __reduce__(self) -> tuple[object, ...]:
        # rebuilt whole where it crosses processes (a worker of `ichain learn --jobs`), not from str(self) alone
        return (_rebuilt, (type(self), self.what, self.file, self.where, self.hint, self.problems))

    def as_json(self) -> dict[str, object]:
        """The error as `--json` prints it (docs/cli.md): the line's parts, and every problem found."""
        problems = self.problems or [{"where": self.where, "what": self.what, "hint": self.hint}]
        return {"message": self.what, "file": self.file, "where": self.where, "hint": self.hint,
                "problems": problems}

    def message(self) -> str:
        head = ": ".join(p for p in (self.file, self.where) if p)
        text = f"{head}: {self.what}" if head else self.what
        if self.hint:
            text += f" (hint: {self.hint})"
        return text


def _rebuilt(cls: type[IchainError], what: str, file: str | None, where: str | None, hint: str | None,
             problems: list[dict[str, str | None]] | None) -> IchainError:
    return cls(what, file=file, where=where, hint=hint, problems=problems)


class SpecError(IchainError):
    """A pipeline spec (YAML) that does not parse or does not validate."""


def first_of(cls: type[IchainError], problems: list[tuple[str, str]], *, file: str | None = None,
             hint: str | None = None, more_hint: str = "") -> IchainError:
    """One error for several (where, what) problems: the line names the first and counts the others
    ("and 3 more problems"); `--json` lists them all (`IchainError.problems`)."""
    where, what = problems[0]
    more = len(problems) - 1
    if more:
        what += f" (and {more} more problem{'s' * (more > 1)}{more_hint})"
    return cls(what, file=file, where=where, hint=hint,
               problems=[{"where": w, "what": t, "hint": None} for w, t in problems])


class LogError(IchainError):
    """A demonstration log that cannot be read or breaks the ichain-log/1 contract."""


class SimulatorError(IchainError):
    """A simulator that cannot be found, constructed, or breaks the protocol of docs/simulator-protocol.md."""


class UsageError(IchainError):
    """Command-line arguments that make no sense together."""


SUGGEST_LIMIT = 200   # names longer than this get no "did you mean": difflib's cost grows with the product of lengths
LISTED = 20           # an "available" list names at most this many


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """'(did you mean 'x'?)' for the closest of `choices`, else an 'available: ...' list — short whatever the
    input: a 10 MB field name in a log is neither compared nor quoted in full."""
    choices = sorted(set(choices))
    sane = [c for c in choices if len(c) <= SUGGEST_LIMIT]
    close = difflib.get_close_matches(name, sane, n=1, cutoff=0.6) if len(name) <= SUGGEST_LIMIT else []
    if close:
        return f"did you mean '{close[0]}'?"
    if not choices:
        return "available: none"
    listed = ", ".join(c if len(c) <= 80 else shown(c) for c in choices[:LISTED])
    return "available: " + listed + (f", ... ({len(choices):,} in all)" if len(choices) > LISTED else "")


class StoreError(IchainError):
    """A model store that is missing, damaged, edited by hand, or holds types ichain does not write."""


class PlanError(IchainError):
    """A goal, chain or store the controller cannot work with."""


class TrackError(SpecError):
    """A track file that cannot be followed: missing, malformed, empty, or off the object's range."""


def shown(value: object, limit: int = 80) -> str:
    """`repr(value)` for an error message, cut to `limit` characters (a 10 MB string in a log stays a line);
    a numpy scalar or array as the plain value it holds (`300`, `nan`, not `np.int64(300)`)."""
    plain = getattr(value, "tolist", None)     # numpy scalars and arrays; nothing else ichain shows has it
    if callable(plain) and type(value).__module__ == "numpy":
        value = plain()
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text):,} characters)"
