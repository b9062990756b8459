"""Regenerate schemas/ from the code: python -m ichain_cli.export_schemas [DEST] (a test fails when they drift)."""

from __future__ import annotations

import sys
from pathlib import Path

from ichain_cli.logs.schemas import export_schemas
from ichain_cli.resources import data_dir

if __name__ == "__main__":
    for path in export_schemas(Path(sys.argv[1]) if len(sys.argv) > 1 else data_dir("schemas")):
        print(path)
