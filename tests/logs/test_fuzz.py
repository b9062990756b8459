"""Mutated logs, byte by byte and field by field: ichain reads them or raises its own LogError, nothing else."""

from __future__ import annotations

import json

from conftest import SEC, foreign_log
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ichain_cli.errors import LogError
from ichain_cli.logs.reader import check_log, episode_from_raw, read_raw
from ichain_cli.spec import load_pipeline

CAR = load_pipeline("car_game")


def _valid(tmp_path_factory):
    msgs = []
    for k in range(40):
        msgs.append(("/ichain/state/joystick", k * SEC // 3, {"lr": 0.1, "fb": -0.2}))
        msgs.append(("/ichain/state/car", k * SEC // 3, {"x": 400.0 + k, "y": 300.0}))
    return foreign_log(tmp_path_factory.mktemp("fuzz") / "valid.mcap", msgs, chunk_size=512)


def _read_everything(path) -> None:
    for recover in (False, True):
        try:
            raw = read_raw(path, recover=recover)
            check_log(raw, CAR)
            episode_from_raw(raw, CAR)
        except LogError:
            pass


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_bytes_mutated_anywhere(tmp_path_factory, data):
    valid = _valid(tmp_path_factory)
    blob = bytearray(valid.read_bytes())
    for _ in range(data.draw(st.integers(1, 8))):
        at = data.draw(st.integers(0, len(blob) - 1))
        blob[at] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        blob = blob[: data.draw(st.integers(0, len(blob)))]
    bad = valid.with_name("mutated.mcap")
    bad.write_bytes(bytes(blob))
    _read_everything(bad)


VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True),
                   st.text(max_size=5), st.lists(st.integers(), max_size=2), st.dictionaries(st.text(max_size=3),
                                                                                             st.integers(), max_size=2))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(["x", "y", "lr", "fb", "extra"]), value=VALUES, at=st.integers(0, 79),
       topic=st.sampled_from(["/ichain/state/car", "/ichain/state/joystick", "/ichain/interaction/car/hand",
                              "/ichain/command", "/other"]), time_ns=st.integers(-10, 40 * SEC))
def test_fields_mutated(tmp_path_factory, field, value, at, topic, time_ns):
    msgs = []
    for k in range(40):
        msgs.append(("/ichain/state/joystick", k * SEC // 3, {"lr": 0.1, "fb": -0.2}))
        msgs.append(("/ichain/state/car", k * SEC // 3, {"x": 400.0 + k, "y": 300.0}))
    _, t, msg = msgs[at]
    msgs[at] = (topic, time_ns if time_ns >= 0 else t, {**msg, field: value})
    try:
        json.dumps(msgs[at][2])
    except ValueError:
        return
    _read_everything(foreign_log(tmp_path_factory.mktemp("fields") / "f.mcap", sorted(msgs, key=lambda m: m[1])))
