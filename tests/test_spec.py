"""Pipeline specs: the built-ins load, bad specs give one line naming file, key path and problem."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml

from conftest import FIXTURES

from ichain_cli.errors import SpecError
from ichain_cli.export_schemas import schema_files
from ichain_cli.resources import builtin_pipelines, data_dir
from ichain_cli.spec import load_pipeline, parse_condition, pipeline_from_dict

CAR_YAML = builtin_pipelines()["car_game"]


def test_builtins_load(car, water):
    assert car.robot == "hand" and car.rate_hz == 3 and car.period_ns == 333_333_333
    assert [e.name for e in car.interactions] == ["hand/joystick", "joystick/car"]
    assert car.labelled_edges == []
    assert len(water.labelled_edges) == 7
    assert water.objects["power_button"].variables["depression"].type == "int"
    assert water.conditions("hot_water")[0] == ("cup", "temp", ">=", 0.9)
    assert car.resolve(car.tasks["circle"].track).is_file()


def test_pipeline_by_name_or_path():
    assert load_pipeline("car_game").source == load_pipeline(CAR_YAML).source
    assert load_pipeline("pipelines/car_game.yaml").name == "car_game"
    with pytest.raises(SpecError, match="did you mean 'car_game'"):
        load_pipeline("car_gam")


def _broken(tmp_path: Path, edit) -> str:
    data = yaml.safe_load(CAR_YAML.read_text())
    edit(data)
    path = tmp_path / "car_game.yaml"
    (tmp_path / "tracks").mkdir(exist_ok=True)
    for track in (CAR_YAML.parent / "tracks").iterdir():
        (tmp_path / "tracks" / track.name).write_text(track.read_text())
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(SpecError) as info:
        load_pipeline(path)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_unknown_object_in_edge(tmp_path):
    msg = _broken(tmp_path, lambda d: d["interactions"][1].update(to="carr"))
    assert msg == "car_game.yaml: interactions[1].to: unknown object 'carr' (did you mean 'car'?)"


def test_unknown_key_suggests(tmp_path):
    msg = _broken(tmp_path, lambda d: d["interactions"][0].update(alwys_active=True))
    assert msg == ("car_game.yaml: interactions[0]: unknown key 'alwys_active' (did you mean 'always_active'?)")
    msg = _broken(tmp_path, lambda d: d.update(rate=3))
    assert msg.startswith("car_game.yaml: (top level): unknown key 'rate' (did you mean 'rate_hz'?)")


def test_estimators_are_one_name_or_a_list_and_unknown_ones_are_named(tmp_path, car):
    assert car.edges["hand/joystick"].estimator.forward == ["gradient_boosting", "mlp"]
    msg = _broken(tmp_path, lambda d: d["interactions"][0]["estimator"].update(forward=["gradient_boostin", "mlp"]))
    assert msg == ("car_game.yaml: interactions[0].estimator.forward: unknown estimator 'gradient_boostin' "
                   "(did you mean 'gradient_boosting'?)")
    msg = _broken(tmp_path, lambda d: d["interactions"][1].update(estimator={"inverse": []}))
    assert msg.startswith("car_game.yaml: interactions[1].estimator.inverse: an empty list: name at least one of ")


def test_structural_errors_name_the_key(tmp_path):
    assert _broken(tmp_path, lambda d: d.update(rate_hz=-1)).startswith("car_game.yaml: rate_hz: ")
    assert _broken(tmp_path, lambda d: d["objects"]["car"]["variables"]["x"].update(type="double")) \
        .startswith("car_game.yaml: objects.car.variables.x.type: ")
    msg = _broken(tmp_path, lambda d: d["objects"]["car"]["variables"]["x"].pop("range"))
    assert msg == "car_game.yaml: objects.car.variables.x.range: a float variable needs a range [low, high]"
    msg = _broken(tmp_path, lambda d: d["objects"]["car"]["variables"]["y"].update(range=[600, 0]))
    assert "objects.car.variables.y.range: low 600.0 must be below high 0.0" in msg
    assert _broken(tmp_path, lambda d: d.pop("robot")) == "car_game.yaml: robot: required key is missing"


def test_graph_errors(tmp_path):
    msg = _broken(tmp_path, lambda d: d["interactions"].append({"from": "car", "to": "hand"}))
    assert "interactions[2].to: the robot 'hand' cannot be acted on" in msg
    msg = _broken(tmp_path, lambda d: d["interactions"].append(
        {"from": "car", "to": "joystick", "always_active": True}))
    assert "always-active edges form a cycle joystick -> car -> joystick" in msg
    msg = _broken(tmp_path, lambda d: d["interactions"].append(dict(d["interactions"][0])))
    assert "interactions[2]: duplicate edge hand/joystick" in msg
    msg = _broken(tmp_path, lambda d: d["objects"].update(command={"variables": {"a": {"type": "bool"}}}))
    assert "objects.command: 'command' is reserved" in msg


def test_task_errors(tmp_path):
    msg = _broken(tmp_path, lambda d: d["tasks"].update(bad={"goal": ["car.z >= 3"]}))
    assert msg == "car_game.yaml: tasks.bad.goal[0]: object 'car' has no variable 'z' (available: x, y)"
    msg = _broken(tmp_path, lambda d: d["tasks"].update(bad={"goal": ["car.x is big"]}))
    assert "tasks.bad.goal[0]: cannot parse condition" in msg
    msg = _broken(tmp_path, lambda d: d["tasks"]["circle"].update(track="tracks/nope.csv"))
    assert "tasks.circle.track: no such file tracks/nope.csv" in msg


def test_a_spec_that_is_not_utf8_is_one_error_with_its_line(tmp_path):
    """Found by tests/test_fuzz_files.py: a flipped byte was a UnicodeDecodeError traceback."""
    path = tmp_path / "latin.yaml"
    path.write_bytes(b"name: car\nrate_hz: 10\n# caf\xe9\n")
    with pytest.raises(SpecError, match=r"^latin.yaml: line 3: not UTF-8 text \(byte 0xe9\)"):
        load_pipeline(path)


def test_yaml_syntax_error_has_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\nrate_hz: 3\nobjects: {hand: [\n")
    with pytest.raises(SpecError, match=r"^bad.yaml: line \d+, column \d+: YAML syntax error"):
        load_pipeline(path)


def test_aliases_that_expand_past_any_spec_are_refused(tmp_path, car):
    """A "billion laughs" (10^9 nodes from 9 lines of anchors and aliases) is refused at load,
    before anything expands it; the same spec with its few aliases written plainly loads."""
    text = Path(car.source).read_text(encoding="utf-8")
    laughs = "x0: &l0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
        f"x{k}: &l{k} [{', '.join([f'*l{k - 1}'] * 10)}]\n" for k in range(1, 9))
    path = tmp_path / "bomb.yaml"
    path.write_text(laughs + text.replace("interactions:", "laughs: *l8\ninteractions:", 1))
    with pytest.raises(SpecError, match=r"^bomb.yaml: YAML error: its aliases expand to more than 100,000 nodes"):
        load_pipeline(path)
    from ichain_cli.yamlio import load_yaml
    assert load_yaml("a: &x [1, 2]\nb: *x\nc: *x\n") == {"a": [1, 2], "b": [1, 2], "c": [1, 2]}
    assert load_yaml("") is None


def test_a_key_named_twice_is_refused_at_its_second_line(tmp_path, car):
    """YAML keys are unique; the loader would keep the last object or variable without a word."""
    text = Path(car.source).read_text(encoding="utf-8")
    path = tmp_path / "twice.yaml"
    path.write_text(text.replace("objects:\n", "objects:\n  car:\n    variables: {x: {type: float}}\n", 1))
    line = 1 + path.read_text().splitlines().index("  car:", text.splitlines().index("objects:") + 2)
    with pytest.raises(SpecError, match=rf"^twice.yaml: line {line}, column 3: YAML syntax error: duplicate key 'car' "
                                        r"\(first at line \d+\)"):
        load_pipeline(path)
    from ichain_cli.yamlio import DuplicateKey, load_yaml
    assert load_yaml("base: &b {x: 1, y: 2}\nmore: {<<: *b, y: 3}\n")["more"] == {"x": 1, "y": 3}   # a merge may override
    with pytest.raises(DuplicateKey, match="duplicate key 'a'"):
        load_yaml("a: 1\nb: 2\na: 3\n")


def test_not_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(SpecError, match="list.yaml: a pipeline spec must be a mapping"):
        load_pipeline(path)


def test_parse_condition():
    assert parse_condition("hand.closed == false") == ("hand", "closed", "==", False)
    assert parse_condition(" tank.water<0.5 ") == ("tank", "water", "<", 0.5)
    with pytest.raises(ValueError):
        parse_condition("tank.water ~ 1")


def test_schemas_folder_matches_the_code():
    """schemas/ is generated from the pydantic models and specs: regenerate with python -m ichain_cli.export_schemas."""
    expected = schema_files([load_pipeline(p) for p in builtin_pipelines().values()])
    folder = data_dir("schemas")
    on_disk = {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*.json")}
    assert sorted(on_disk) == sorted(expected)
    for rel, data in expected.items():
        assert on_disk[rel] == data, f"schemas/{rel} drifted: run python -m ichain_cli.export_schemas"
    assert json.loads(on_disk["pipeline.schema.json"])["title"] == "Pipeline"


def test_same_domain_is_objects_command_and_edges_not_the_name():
    base = yaml.safe_load((FIXTURES / "slider.yaml").read_text())
    renamed = {**base, "name": "slider_bags"}
    assert pipeline_from_dict(base).same_domain(pipeline_from_dict(renamed))
    wider = yaml.safe_load((FIXTURES / "slider.yaml").read_text())
    wider["objects"]["block"]["variables"]["x"]["range"] = [-3, 3]
    assert not pipeline_from_dict(base).same_domain(pipeline_from_dict(wider))


@pytest.mark.parametrize("key, value, message", [
    ("rate_hz", ".inf", "rate_hz: Input should be a finite number"),
    ("rate_hz", "1e-300", "rate_hz: Input should be greater than or equal to 0.001"),
    ("rate_hz", "1e9", "rate_hz: Input should be less than or equal to 10000"),
    ("tolerance_s", ".inf", "resample.tolerance_s: Input should be a finite number"),
])
def test_rates_and_tolerances_that_no_log_could_be_resampled_at_are_refused(tmp_path, car, key, value, message):
    text = Path(car.source).read_text(encoding="utf-8")
    text = re.sub(r"^rate_hz: .*$", f"rate_hz: {value}", text, flags=re.M) if key == "rate_hz" \
        else text + f"\nresample: {{tolerance_s: {value}}}\n"
    path = tmp_path / "r.yaml"
    path.write_text(text)
    with pytest.raises(SpecError, match=re.escape(message)):
        load_pipeline(path)


def test_a_log_longer_than_any_grid_is_refused_before_the_grid_is_made(car):
    from ichain_cli.errors import LogError
    from ichain_cli.logs.frames import control_grid
    fast = car.model_copy(update={"rate_hz": 1e4})
    with pytest.raises(LogError, match=r"2,000.0 s at 10000 Hz is 20,000,[0-9]{3} control steps, more than 10,000,000"):
        control_grid(fast, 0, 0, 2000 * 10**9, "long.mcap")
    assert len(control_grid(car, 0, 0, 10 * 10**9, "short.mcap")) == 10 * int(car.rate_hz) + 1
