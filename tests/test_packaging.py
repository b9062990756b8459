"""The wheel carries pipelines/, schemas/ and sample_logs/, so a non-editable install works from any folder."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_ships_the_data_and_works_elsewhere(tmp_path):
    from hatchling.builders.wheel import WheelBuilder

    wheel = Path(next(WheelBuilder(str(ROOT)).build(directory=str(tmp_path / "dist"), versions=["standard"])))
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        zf.extractall(tmp_path / "site")
    for required in ("ichain_cli/_data/pipelines/car_game.yaml", "ichain_cli/_data/pipelines/water_dispenser.yaml",
                     "ichain_cli/_data/pipelines/tracks/figure_eight.csv", "ichain_cli/_data/schemas/pipeline.schema.json",
                     "ichain_cli/_data/schemas/messages/car_game/ichain.state.car.json",
                     "ichain_cli/_data/sample_logs/car_game/self_play-000.mcap", "ichain_cli/cli/__init__.py"):
        assert required in names, required
    assert any(n.endswith("entry_points.txt") for n in names)
    # Import the unpacked wheel from an unrelated folder: specs, tracks and sample logs resolve inside it.
    code = ("from ichain_cli.spec import load_pipeline; p = load_pipeline('car_game'); "
            "print(p.source); print(p.resolve(p.sample_logs[0]).is_dir(), p.resolve(p.tasks['circle'].track).is_file())")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env={"PYTHONPATH": str(tmp_path / "site")},
                         capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0].startswith(str(tmp_path / "site" / "ichain_cli" / "_data" / "pipelines"))
    assert out[1] == "True True"
