"""`ichain learn`, `evaluate`, `store show` end to end: transfer across logs, foreign logs, integrity."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import FIXTURES, SEC, foreign_log
from ichain_cli.cli import app
from ichain_cli.resources import data_dir

pytestmark = pytest.mark.slow   # learns stores and runs tasks end to end

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def car_logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("car")
    for seed, out in ((1, "a"), (2, "b")):
        result = run("record", "car_game", "-n", "2", "--steps", "60", "--seed", seed, "--out", root / out, "--json")
        assert result.exit_code == 0, result.stderr
    return root


def test_learn_json_then_relearn_reuses_every_edge(car_logs, tmp_path):
    store = tmp_path / "store"
    first = run("learn", "car_game", car_logs / "a", "--store", store, "--json")
    assert first.exit_code == 0, first.stderr
    report = json.loads(first.stdout)
    edges = {f"{e['from']}/{e['to']}": e for e in report["edges"]}
    assert set(edges) == {"command/hand", "hand/joystick", "joystick/car"}
    assert edges["joystick/car"]["n_samples"] == 120 and not edges["joystick/car"]["reused"]
    assert edges["hand/joystick"]["forward"]["estimator"] == "gradient_boosting"   # the spec's choice
    assert edges["joystick/car"]["inverse"]["metrics"]["rmse"]["joystick.lr[t+1]"] < 0.03
    again = json.loads(run("learn", "car_game", car_logs / "a", "--store", store, "--json").stdout)
    assert all(e["reused"] for e in again["edges"]) and again["fitted"] == 0


def test_replacing_the_human_logs_refits_only_joystick_car(car_logs, tmp_path):
    """The paper's transfer (Sect. 3.1, 5.1): a new game relearns only the edge into the game."""
    store, logs = tmp_path / "store", tmp_path / "logs"
    shutil.copytree(car_logs / "a", logs)
    assert run("learn", "car_game", logs, "--store", store).exit_code == 0
    for f in logs.glob("human_drive-*.mcap"):
        shutil.copy(car_logs / "b" / f.name, f)
    report = json.loads(run("learn", "car_game", logs, "--store", store, "--json").stdout)
    reused = {f"{e['from']}/{e['to']}": e["reused"] for e in report["edges"]}
    assert reused == {"command/hand": True, "hand/joystick": True, "joystick/car": False}
    show = json.loads(run("store", "show", store, "--verify", "--json").stdout)
    assert show["verified"] and show["pipeline"] == "car_game"


def test_evaluate_on_held_out_logs(car_logs, tmp_path):
    store = tmp_path / "store"
    run("learn", "car_game", car_logs / "a", "--store", store)
    result = run("evaluate", "car_game", car_logs / "b", "--store", store, "--json")
    assert result.exit_code == 0, result.stderr
    rows = {f"{e['from']}/{e['to']}": e for e in json.loads(result.stdout)["edges"]}
    car = rows["joystick/car"]
    assert car["forward"]["n_samples"] == 120
    # joystick readings have noise 0.01 and the car 0.5 px: the inverse recovers the stick within 2x
    assert max(car["inverse"]["rmse"].values()) < 0.02 * 1.25
    assert max(car["forward"]["rmse"].values()) < 0.8


def test_learning_from_logs_another_program_wrote(tmp_path):
    """Water-dispenser-like labelled data written with mcap alone: the tank heats only while labelled."""
    rng = np.random.default_rng(0)
    for n in range(3):
        msgs, temp = [], 0.0
        depression = rng.integers(0, 7, size=60)
        for k in range(60):
            # the label at k says whether the edge drove the step k-1 -> k (the timing convention)
            active = k > 0 and bool(depression[k - 1] > 3)
            temp += (1 / 80) * active
            msgs.append(("/ichain/state/power_button", k * SEC, {"depression": int(depression[k])}))
            msgs.append(("/ichain/state/tank", k * SEC, {"water": 0.5, "temp": temp, "dwater": 0.0}))
            msgs.append(("/ichain/interaction/power_button/tank", k * SEC + 1, {"active": active}))
        (tmp_path / "logs").mkdir(exist_ok=True)
        foreign_log(tmp_path / "logs" / f"heat-{n}.mcap", sorted(msgs, key=lambda m: m[1]),
                    pipeline="water_dispenser", source="robot")
    result = run("learn", "water_dispenser", tmp_path / "logs", "--store", tmp_path / "store", "--json")
    assert result.exit_code == 0, result.stderr
    edge = next(e for e in json.loads(result.stdout)["edges"] if e["from"] == "power_button" and e["to"] == "tank")
    assert edge["n_samples"] > 50
    assert edge["forward"]["metrics"]["rmse"]["tank.temp[t+1]"] < 1e-3
    assert edge["activation"]["metrics"]["balanced_accuracy"] > 0.95
    # edges whose objects these logs do not cover are reported missing, not invented
    hand_cup = next(e for e in json.loads(result.stdout)["edges"] if e["from"] == "hand" and e["to"] == "cup")
    assert hand_cup["forward"] is None and "0 samples" in hand_cup["missing"]["forward"]


def test_a_tampered_store_is_one_line_exit_2(car_logs, tmp_path):
    store = tmp_path / "store"
    run("learn", "car_game", car_logs / "a", "--store", store)
    model = sorted((store / "models").iterdir())[0]
    data = bytearray(model.read_bytes())
    data[100] ^= 0xFF
    model.write_bytes(bytes(data))
    result = run("store", "show", store, "--verify")
    assert result.exit_code == 2
    assert result.stderr.strip().startswith(f"error: {model}: model file was changed")
    assert len(result.stderr.strip().splitlines()) == 1
    other = run("learn", "water_dispenser", car_logs / "a", "--store", store)
    assert other.exit_code == 2 and "store holds pipeline 'car_game'" in other.stderr


def test_an_edge_learned_from_nothing_is_no_data_not_fitted(tmp_path):
    """Issue #23 item 6: without the press_dispense logs, hand/dispense_button has no forward model; learn
    warns, naming the edge, and --json says "no data"."""
    logs = [str(p) for p in sorted((data_dir("sample_logs") / "water_dispenser").glob("*.mcap"))
            if not p.name.startswith("press_dispense")]
    result = run("learn", "water_dispenser", *logs, "--store", tmp_path / "store", "--json")
    assert result.exit_code == 0, result.stderr
    status = {f"{e['from']}/{e['to']}": e["status"] for e in json.loads(result.stdout)["edges"]}
    assert status["hand/dispense_button"] == "no data"
    assert status["hand/cup"] == "fitted" and status["command/hand"] == "fitted"
    assert "warning: edge hand/dispense_button has no data" in result.stderr
    assert "hand and dispense_button are both logged" in result.stderr
    again = run("learn", "water_dispenser", *logs, "--store", tmp_path / "store", "--json")
    status = {f"{e['from']}/{e['to']}": e["status"] for e in json.loads(again.stdout)["edges"]}
    assert status["hand/cup"] == "reused" and status["hand/dispense_button"] == "no data"


def test_one_process_learns_the_store_that_forked_workers_learn(tmp_path, learned_car_store):
    """`--jobs 1` against the default (a worker process per core for the slow families' folds): the
    manifest and every model file byte for byte."""
    done = run("learn", "car_game", "--store", tmp_path / "s", "--jobs", "1", "--json")
    assert done.exit_code == 0, done.output

    def files(root):
        return {f.relative_to(root): f.read_bytes() for f in sorted(root.rglob("*"))
                if f.is_file() and "cache" not in f.parts and not f.name.startswith(".")}

    ours, theirs = files(tmp_path / "s"), files(learned_car_store)
    assert ours.keys() == theirs.keys() and ours == theirs


def test_no_workers_is_refused(tmp_path):
    done = run("learn", "car_game", "--store", tmp_path / "s", "--jobs", "0")
    assert done.exit_code == 2 and "--jobs" in done.output
    assert not (tmp_path / "s").exists()


def test_a_worker_that_dies_is_one_line_and_the_store_is_not_written(tmp_path, monkeypatch):
    from ichain_cli.learn import estimators
    monkeypatch.syspath_prepend(str(FIXTURES))
    import dying_fit     # by name, so the worker processes (forked after this) find it
    monkeypatch.setattr(estimators, "_fold_prediction", dying_fit.die)
    done = run("learn", "car_game", "--store", tmp_path / "s", "--jobs", "2")
    assert done.exit_code == 1
    assert "--jobs: a worker process died before its cross-validation fits were done" in done.stderr
    assert "Traceback" not in done.output and len(done.stderr.strip().splitlines()) <= 2
    assert not (tmp_path / "s" / "manifest.json").exists()
