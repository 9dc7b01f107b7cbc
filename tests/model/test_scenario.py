"""Scenario loading: every validation error names the file, the field path and
the positioner id; a valid scenario round-trips through write_scenario."""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from planner import ScenarioError, load_scenario, write_scenario
from planner.io.scenario_file import scenario_to_json


def _set(path, value):
    """A mutation that sets doc[path...] = value (path: tuple of keys/indices)."""
    def mutate(d):
        for key in path[:-1]:
            d = d[key]
        d[path[-1]] = value
    return mutate


def _delete(path):
    def mutate(d):
        for key in path[:-1]:
            d = d[key]
        del d[path[-1]]
    return mutate


def _append(path, value):
    def mutate(d):
        for key in path:
            d = d[key]
        d.append(value)
    return mutate


# (case id, mutation, field path in message, positioner id in message or None, phrase)
CASES = [
    ("missing robot key", _delete(("robot", "l_beta")), "robot.l_beta", None, "missing"),
    ("missing positioner x", _delete(("positioners", 1, "x")), "positioners[1].x", 11, "missing"),
    ("mistyped x", _set(("positioners", 1, "x"), "25"), "positioners[1].x", 11, "expected a number"),
    ("bool as number", _set(("positioners", 0, "alpha0"), True), "positioners[0].alpha0", 10,
     "expected a number"),
    ("mistyped id", _set(("positioners", 2, "id"), 1.5), "positioners[2].id", None,
     "expected an integer"),
    ("positioners not a list", _set(("positioners",), {}), "positioners", None, "expected an array"),
    ("duplicate id", _set(("positioners", 2, "id"), 10), "positioners[2].id", 10, "duplicate id"),
    ("unknown target positioner", _set(("targets", 0, "positioner"), 99), "targets[0].positioner",
     99, "no positioner"),
    ("two targets", _append(("targets",), {"positioner": 11, "x": 30.0, "y": 5.0}),
     "targets[3].positioner", 11, "already has a target"),
    ("zero length", _set(("robot", "l_alpha"), 0.0), "robot.l_alpha", None, "must be > 0"),
    ("negative override length", _set(("positioners", 1, "l_beta"), -3.0),
     "positioners[1].l_beta", 11, "must be > 0"),
    ("zero buffer", _set(("robot", "collision_buffer"), 0), "robot.collision_buffer", None,
     "must be > 0"),
    ("inverted range", _set(("robot", "beta_range"), [180.0, 0.0]), "robot.beta_range", None,
     "inverted"),
    ("range beyond 360", _set(("robot", "alpha_range"), [-10.0, 370.0]), "robot.alpha_range",
     None, "[-360, 360]"),
    ("override range inverted", _set(("positioners", 2, "alpha_range"), [5.0, 5.0]),
     "positioners[2].alpha_range", 12, "inverted"),
    ("zero vmax", _set(("robot", "alpha_vmax"), 0.0), "robot.alpha_vmax", None, "must be > 0"),
    ("negative amax", _set(("robot", "beta_amax"), -1.0), "robot.beta_amax", None, "must be > 0"),
    ("negative jmax override", _set(("positioners", 0, "alpha_jmax"), -5.0),
     "positioners[0].alpha_jmax", 10, "must be > 0"),
    ("start beta outside range", _set(("positioners", 1, "beta0"), 190.0),
     "positioners[1].beta0", 11, "outside beta_range"),
    ("start alpha outside range", _set(("positioners", 2, "alpha0"), -1.0),
     "positioners[2].alpha0", 12, "outside alpha_range"),
    ("wrong format", _set(("format",), "fiberpos-scenario/9"), "format", None, "expected"),
    ("alpha without beta", _set(("targets", 0, "alpha"), 10.0), "targets[0].beta", 10,
     "together"),
    ("target pose off its xy", lambda d: d["targets"][0].update(alpha=0.0, beta=0.0),
     "targets[0].alpha", 10, "mm from (x, y)"),
    ("negative fiducial radius", _set(("fiducials", 0, "radius"), -1.0), "fiducials[0].radius",
     None, ">= 0"),
    ("D not above d", _set(("parameters",), {"D": 2.0, "d": 3.0}), "parameters.D", None,
     "must exceed"),
    ("negative lambda2", _set(("parameters", "lambda2"), -0.1), "parameters.lambda2", None,
     ">= 0"),
]


@pytest.mark.parametrize("case,mutate,field,pid,phrase", CASES, ids=[c[0] for c in CASES])
def test_validation_error_names_file_field_and_id(doc, write, case, mutate, field, pid, phrase):
    mutate(doc)
    path = write(doc)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    e = err.value
    msg = str(e)
    assert e.path == field and field in msg
    assert str(path) in msg and e.file == str(path)
    assert e.positioner_id == pid
    if pid is not None:
        assert f"(positioner {pid})" in msg
    assert phrase in msg
    assert "\n" not in msg


@pytest.mark.parametrize("text", ["{not json", '{"format": NaN}', "[1, 2", ""])
def test_malformed_json(write, text):
    path = write(text)
    with pytest.raises(ScenarioError, match="malformed JSON") as err:
        load_scenario(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("value", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_rejected(doc, write, value):
    text = json.dumps(doc).replace('"x": 25.0', f'"x": {value}', 1)
    with pytest.raises(ScenarioError) as err:
        load_scenario(write(text))
    assert "JSON" in str(err.value) or "finite" in str(err.value)


def test_huge_number_overflowing_to_inf_rejected(doc, write):
    text = json.dumps(doc).replace('"x": 25.0', '"x": 1e999', 1)
    with pytest.raises(ScenarioError, match="must be finite") as err:
        load_scenario(write(text))
    assert err.value.path == "positioners[1].x" and err.value.positioner_id == 11


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read file"):
        load_scenario(tmp_path / "nope.json")


def test_overrides_and_defaults(doc, write):
    doc["positioners"][1]["l_beta"] = 15.0
    doc["positioners"][2]["beta_range"] = [-180.0, 180.0]
    doc["positioners"][2]["alpha_offset"] = 30.0
    s = load_scenario(write(doc))
    pos = s.positioners
    np.testing.assert_array_equal(pos.l_beta, [17.0, 15.0, 17.0])
    np.testing.assert_array_equal(pos.beta_range[2], [-180.0, 180.0])
    np.testing.assert_array_equal(pos.alpha_offset, [0.0, 0.0, 30.0])
    np.testing.assert_array_equal(pos.vmax[:, 1], 22.5)
    assert s.targets.priority.tolist() == [1.0, 2.0, 1.0]
    assert s.target_row().tolist() == [0, 1, 2]
    assert s.parameters.D is None and s.parameters.lambda3 == 0.03


def test_unknown_keys_warn_but_load(doc, write, caplog):
    doc["telescope"] = "apo"
    doc["positioners"][0]["serial"] = "P0042"
    with caplog.at_level(logging.WARNING, logger="planner.model.scenario"):
        s = load_scenario(write(doc))
    assert s.n == 3
    assert "telescope" in caplog.text and "serial" in caplog.text


def test_round_trip(doc, write, tmp_path):
    doc["positioners"][1]["l_beta"] = 15.0
    doc["positioners"][2]["alpha_offset"] = 12.5
    doc["targets"][1]["x"], doc["targets"][1]["y"] = 25.0, 23.0  # l_beta 15
    doc["targets"][1].update(alpha=90.0, beta=0.0)
    doc["notes"] = "hello"
    s = load_scenario(write(doc))
    out = tmp_path / "again.json"
    write_scenario(s, out)
    s2 = load_scenario(out)
    assert scenario_to_json(s2) == scenario_to_json(s)
    for f in s.positioners.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(s.positioners, f), getattr(s2.positioners, f))
    np.testing.assert_array_equal(s.start, s2.start)
    np.testing.assert_array_equal(s.targets.pose, s2.targets.pose)
    assert s2.notes == "hello" and s2.parameters == s.parameters
    assert not list(tmp_path.glob(".*.tmp"))
