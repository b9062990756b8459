"""Where the files that ship with ichain live: pipelines/, schemas/ and sample_logs/."""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def data_dir(name: str) -> Path:
    """The shipped folder `name`: inside the wheel (`ichain_cli/_data/`) or, from a source tree, beside the package."""
    installed = _PACKAGE / "_data" / name
    if installed.is_dir():
        return installed
    return _PACKAGE.parent / name


def builtin_pipelines() -> dict[str, Path]:
    """Built-in pipeline names mapped to their YAML files."""
    return {p.stem: p for p in sorted(data_dir("pipelines").glob("*.yaml"))}
