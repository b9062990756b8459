"""Inputs that once took gigabytes, run as a user runs them — `ichain` in its own process — with the address
space capped at 1 GiB (resource.setrlimit): each answers its one line and exit 2 within the cap."""

from __future__ import annotations

import json
import resource
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from ichain_cli.resources import builtin_pipelines
from ichain_cli.store.store import MANIFEST, manifest_checksum

CAP = 1 << 30
pytestmark = pytest.mark.slow   # each runs ichain in its own process; most need a learned store


def run_capped(*args: str) -> subprocess.CompletedProcess[str]:
    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (CAP, CAP))
    return subprocess.run([sys.executable, "-m", "ichain_cli", *args], capture_output=True, text=True,
                          preexec_fn=cap, timeout=300)


def one_line(result: subprocess.CompletedProcess[str], expected: str) -> None:
    assert result.returncode == 2, result.stderr[-2000:]
    assert expected in result.stderr and result.stderr.strip().count("\n") == 0
    assert "Traceback" not in result.stderr and "MemoryError" not in result.stderr


def test_the_cap_leaves_room_for_a_real_run(learned_car_store, tmp_path):
    """Not vacuous: a real execute runs to its end under the same cap."""
    track = tmp_path / "short.csv"
    track.write_text("x,y\n400,300\n460,300\n")
    result = run_capped("execute", "car_game", "--track", str(track), "--store", str(learned_car_store), "--json")
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout)["steps"] > 0


def test_a_zig_zag_track_of_2000_waypoints(learned_car_store, tmp_path):
    track = tmp_path / "zz.csv"
    track.write_text("x,y\n" + "".join(f"{50 if i % 2 else 750},{i % 500}\n" for i in range(2000)))
    one_line(run_capped("execute", "car_game", "--track", str(track), "--store", str(learned_car_store),
                        "--steps", "5"), "the path is 1,399,780 long")


def test_a_billion_laughs_under_estimator_params(tmp_path):
    source = builtin_pipelines()["car_game"]
    text = source.read_text(encoding="utf-8")
    laughs = "x0: &l0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
        f"x{k}: &l{k} [{', '.join([f'*l{k - 1}'] * 10)}]\n" for k in range(1, 9))
    shutil.copytree(source.parent / "tracks", tmp_path / "tracks")
    spec = tmp_path / "bomb.yaml"
    spec.write_text(laughs + text.replace("interactions:", "laughs: *l8\ninteractions:", 1))
    one_line(run_capped("pipeline", "check", str(spec)), "its aliases expand to more than 100,000 nodes")


def test_collapsed_bins_of_10_to_the_8(learned_car_store, tmp_path):
    one_line(run_capped("plan", "car_game", "--task", "reach_corner", "--store", str(learned_car_store),
                        "--method", "collapsed", "--bins", "car.x=100000000", "--out", str(tmp_path / "p.json")),
             "car.x=100,000,000: a level tensor over that many cells would hold at least")


def test_a_model_file_that_unpacks_to_gigabytes(learned_car_store, tmp_path):
    import hashlib
    import io

    root = tmp_path / "store"
    shutil.copytree(learned_car_store, root)
    bomb = io.BytesIO()
    with zipfile.ZipFile(bomb, "w") as z:
        info = zipfile.ZipInfo("1.npy")
        info.compress_type = zipfile.ZIP_DEFLATED
        with z.open(info, "w", force_zip64=True) as member:
            zeros = bytes(64 << 20)
            for _ in range(32):                       # 2 GiB unpacked, twice the cap
                member.write(zeros)
        z.writestr("schema.json", "{}")
    data = bomb.getvalue()
    payload = json.loads((root / MANIFEST).read_text())
    entry = payload["edges"]["joystick/car"]["models"]["forward"]
    digest = hashlib.sha256(data).hexdigest()
    (root / "models" / f"{digest}.skops").write_bytes(data)
    entry["file"], entry["sha256"] = f"models/{digest}.skops", digest
    payload["checksum"] = manifest_checksum(payload)
    (root / MANIFEST).write_text(json.dumps(payload))
    one_line(run_capped("store", "show", str(root), "--verify"), "model file unpacks to 2.0 GiB")


@pytest.mark.parametrize("target", ["/dev/zero", "fifo"])
def test_a_model_file_that_is_a_device_or_a_fifo(learned_car_store, tmp_path, target):
    import os

    root = tmp_path / "store"
    shutil.copytree(learned_car_store, root)
    payload = json.loads((root / MANIFEST).read_text())
    entry = payload["edges"]["joystick/car"]["models"]["forward"]
    path = root / entry["file"]
    path.unlink()
    if target == "fifo":
        os.mkfifo(path)
    else:
        path.symlink_to(Path(target))
    result = run_capped("store", "show", str(root), "--verify")
    assert result.returncode == 2 and result.stderr.strip().count("\n") == 0 and "Traceback" not in result.stderr


def test_a_log_with_a_10_mb_field_name(tmp_path):
    from conftest import foreign_log

    path = foreign_log(tmp_path / "big.mcap", [("/ichain/state/joystick", 0, {"lr": 0.0, "fb": 0.0, "k" * (10 << 20): 1})])
    result = run_capped("logs", "validate", "car_game", str(path))
    assert result.returncode == 2 and "(10,485,762 characters)" in result.stderr and len(result.stderr) < 1000


def test_a_log_of_a_million_small_messages(tmp_path):
    """Took 850 MB once; read under the cap (the reader still holds every decoded message: 630 MB resident)."""
    from conftest import SEC, foreign_log

    messages = []
    for k in range(500_000):
        messages.append(("/ichain/state/joystick", k * SEC // 100, {"lr": 0.1, "fb": -0.2}))
        messages.append(("/ichain/state/car", k * SEC // 100, {"x": 400.0, "y": 300.0}))
    path = foreign_log(tmp_path / "many.mcap", messages)
    result = run_capped("logs", "validate", "car_game", str(path))
    assert result.returncode == 0, result.stderr[-2000:]
    assert "15000 transitions" in result.stdout + result.stderr


def test_a_rate_of_a_million_hz(tmp_path):
    source = builtin_pipelines()["car_game"]
    shutil.copytree(source.parent / "tracks", tmp_path / "tracks")
    spec = tmp_path / "fast.yaml"
    spec.write_text(source.read_text(encoding="utf-8").replace("rate_hz: 3\n", "rate_hz: 1000000\n", 1))
    assert "rate_hz: 1000000" in spec.read_text()
    one_line(run_capped("pipeline", "check", str(spec)), "rate_hz")


def test_plan_waypoints_a_million_px_away(learned_car_store, tmp_path):
    plan = tmp_path / "p.json"
    made = run_capped("plan", "car_game", "--task", "circle", "--store", str(learned_car_store), "--out", str(plan))
    assert made.returncode == 0, made.stderr[-2000:]
    content = json.loads(plan.read_text())
    content["waypoints"] = [[-1e6, -1e6], [1e6, 1e6]]
    plan.write_text(json.dumps(content))
    one_line(run_capped("execute", "car_game", "--plan", str(plan), "--store", str(learned_car_store)),
             "is outside car.x's range")


def test_a_log_with_a_10_mb_string_value(tmp_path):
    from conftest import foreign_log

    path = foreign_log(tmp_path / "s.mcap", [("/ichain/state/joystick", 0, {"lr": "x" * (10 << 20), "fb": 0.0})])
    result = run_capped("logs", "validate", "car_game", str(path))
    assert result.returncode == 2 and "characters" in result.stderr and len(result.stderr) < 1000
