"""`ichain experiment` on a tiny grid: every method runs, the rows have the documented shape, the files are written."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from conftest import FIXTURES
from ichain_cli.cli import app
from ichain_cli.experiments.grid import METHODS
from ichain_cli.experiments.report import ROW_KEYS

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def check_rows(rows, tracks):
    for r in rows:
        assert set(ROW_KEYS) <= set(r)
        assert r["method"] in METHODS and isinstance(r["steps"], int) and isinstance(r["seed"], int)
        assert r["track"] in tracks and 0.0 <= r["coverage"] <= 1.0 + 1e-9
        assert r["mean_error_px"] is None or r["mean_error_px"] >= 0.0
    for method in METHODS:   # every method learned something and drove the car on every track
        ran = [r for r in rows if r["method"] == method]
        assert len(ran) == len(tracks) and not any("error" in r for r in ran), ran
        assert all(r["run_steps"] > 0 for r in ran)


@pytest.mark.slow
def test_sample_efficiency_on_a_tiny_grid(tmp_path):
    done = run("experiment", "sample-efficiency", "--quick", "--steps", "40", "--random-tracks", "1",
               "--out", tmp_path, "--json")
    assert done.exit_code == 0, done.output
    out = json.loads(done.stdout)
    assert out["experiment"] == "sample-efficiency" and out["seeds"] == 1
    assert out["command"] == f"ichain experiment sample-efficiency --quick --steps 40 --random-tracks 1 --out {tmp_path}"
    tracks = ["circle", "square", "figure_eight", "random-0-smooth"]
    assert out["tracks"] == tracks and len(out["rows"]) == len(METHODS) * len(tracks)
    check_rows(out["rows"], tracks)
    assert {r["steps"] for r in out["rows"]} == {40}
    factored = [r for r in out["rows"] if r["method"] == "factored"]
    assert all(r["data_steps"] == 40 for r in factored)        # 20 self-play and 20 human-driving steps
    assert set(out["reach"]) == set(METHODS)
    for name in ("sample-efficiency.json", "sample-efficiency.md", "sample-efficiency.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert json.loads((tmp_path / "sample-efficiency.json").read_text())["rows"] == out["rows"]
    assert not (tmp_path / "sample-efficiency.partial.json").exists()     # complete: no partial file left
    assert sorted(p.name for p in (tmp_path / "work" / "sample-efficiency" / "steps-40" / "seed-0").iterdir()) == \
        ["end-to-end-logs", "factored-logs", "store"]

    # the table and plot are redrawn from the rows alone
    (tmp_path / "sample-efficiency.png").unlink()
    again = run("experiment", "report", tmp_path / "sample-efficiency.json")
    assert again.exit_code == 0, again.output
    assert (tmp_path / "sample-efficiency.png").exists() and "reaches 0.79 px" in again.stdout


@pytest.mark.slow
def test_transfer_on_a_tiny_grid_reuses_hand_to_joystick(tmp_path):
    done = run("experiment", "transfer", "--quick", "--logs", "0,1", "--base-steps", "60",
               "--out", tmp_path, "--json")
    assert done.exit_code == 0, done.output
    out = json.loads(done.stdout)
    assert out["experiment"] == "transfer" and out["change"] == "rotated"
    tracks = ["circle", "square", "figure_eight"]
    rows = out["rows"]
    assert len(rows) == 2 * len(METHODS) * len(tracks)
    for n in (0, 1):
        check_rows([r for r in rows if r["logs"] == n], tracks)
    assert {(r["logs"], r["steps"]) for r in rows} == {(0, 0), (1, 100)}
    relearned = [r for r in rows if r["method"] == "factored" and r["logs"] == 1]
    assert all(r["info"]["reused"] == ["command/hand", "hand/joystick"] for r in relearned)   # joystick/car refit
    assert (tmp_path / "transfer-rotated.png").exists() and (tmp_path / "transfer-rotated.json").exists()


def test_bad_grids_and_results_files_are_one_line_errors(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(FIXTURES))
    for args, words in ((["sample-efficiency", "--steps", "ten"], "not a comma-separated list"),
                        (["sample-efficiency", "--steps", "1"], "a budget of 1 steps"),
                        (["sample-efficiency", "--method", "factord"], "did you mean 'factored'"),
                        (["transfer", "--change", "rotate"], "did you mean 'rotated'"),
                        (["transfer", "--sim", "othercar:OtherCarGame"], "does not take the changed game's parameters"),
                        (["sample-efficiency", "--sim", "usersim:Slider"], "for pipeline 'slider'"),
                        (["report", tmp_path / "none.json"], "no such results file")):
        done = run("experiment", *args, "--out", tmp_path) if args[0] != "report" else run("experiment", *args)
        assert done.exit_code == 2, done.output
        assert words in done.stderr and "Traceback" not in done.output
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps({"experiment": "transfer", "rows": [{"method": "bc"}]}))
    done = run("experiment", "report", broken)
    assert done.exit_code == 2 and "row 0: no steps" in done.stderr


def test_a_run_cut_short_keeps_its_rows_so_far(tmp_path):
    from ichain_cli.cli.common import StageLines
    from ichain_cli.cli.experiment import _partial

    with pytest.raises(KeyboardInterrupt):
        with StageLines() as bar, _partial("transfer", tmp_path, {"change": "rotated"}, bar, 3) as progress:
            progress("rotated, seed 0", [{"method": "bc", "steps": 0, "logs": 0, "seed": 0, "track": "circle",
                                          "mean_error_px": 1.0, "coverage": 1.0, "bundled": True}])
            raise KeyboardInterrupt
    kept = json.loads((tmp_path / "transfer-rotated.partial.json").read_text())
    assert kept["partial"] is True and kept["change"] == "rotated" and [r["seed"] for r in kept["rows"]] == [0]
    drawn = run("experiment", "report", tmp_path / "transfer-rotated.partial.json", "--out", tmp_path / "drawn")
    assert drawn.exit_code == 0, drawn.output
    assert "**Partial**" in (tmp_path / "drawn" / "transfer-rotated.md").read_text()
