"""Export formats: the jaeger trajectory (YAML with int robot ids, times on its 0.5 ms
grid) carries the verified motion; malformed documents are rejected."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from conftest import SCENARIOS
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import load_scenario, verify
from planner.cli import main
from planner.io.export import CommandTable, CommandTableError, read_commands
from planner.io.jaeger import TIME_STEP_S, read_jaeger, snap_times


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan")
    ids = tmp_path_factory.mktemp("ids") / "robots.csv"
    ids.write_text("positioner_id,robot_id\n0,101\n1,102\n")
    assert main(["plan", str(SCENARIOS / "swap-2.json"), "--out", str(out), "--format",
                 "jaeger", "--id-map", str(ids), "-q"]) == 0
    return out, ids


def test_jaeger_export_is_yaml_with_int_robot_ids_on_the_half_ms_grid(plan_dir, tmp_path):
    folder, ids = plan_dir
    path = tmp_path / "trajectory.yaml"
    assert main(["export", str(folder), "--format", "jaeger", "--id-map", str(ids),
                 "-o", str(path), "-q"]) == 0
    assert path.read_text() == (folder / "trajectory.yaml").read_text()
    doc = yaml.safe_load(path.read_text())
    assert sorted(doc) == [101, 102]                       # ints, as jaeger looks them up
    table = read_commands(folder / "commands.csv")
    for k, rid in ((0, 101), (1, 102)):
        t, q = table.knots(k)
        for j, name in enumerate(("alpha", "beta")):
            pts = np.array(doc[rid][name])
            steps = pts[:, 1] / TIME_STEP_S
            assert pts[0, 1] == 0.0 and np.all(np.diff(pts[:, 1]) > 0)
            np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)   # on the grid
            # the knots as planned, their times stretched by at most 1 % (snapping a
            # segment that runs at its acceleration limit may break it by a hair)
            assert np.all(pts[:, 1] >= t - 1e-9) and pts[-1, 1] <= 1.01 * t[-1] + TIME_STEP_S
            np.testing.assert_allclose(pts[:, 0], q[:, j], atol=1e-6)
    back = read_jaeger(path)
    scenario = load_scenario(SCENARIOS / "swap-2.json")
    renamed = CommandTable(np.array([0, 1]), back.offsets, back.t_s, back.q_deg)
    assert verify(scenario, renamed).ok                    # what jaeger runs still verifies


def test_jaeger_json_is_wrapped_and_t0_shifts_every_time(plan_dir, tmp_path):
    folder, ids = plan_dir
    path = tmp_path / "trajectory.json"
    assert main(["export", str(folder), "--format", "jaeger", "--id-map", str(ids),
                 "--t0", "0.1", "-o", str(path), "-q"]) == 0
    doc = json.loads(path.read_text())
    assert sorted(doc) == ["trajectory"] and sorted(doc["trajectory"]) == ["101", "102"]
    assert doc["trajectory"]["101"]["alpha"][0][1] == pytest.approx(0.1)
    assert read_jaeger(path).t_s.min() == pytest.approx(0.1)


def test_jaeger_refuses_robot_id_zero_without_an_id_map(plan_dir, tmp_path, capsys):
    folder, _ = plan_dir
    code = main(["export", str(folder), "--format", "jaeger", "-o", str(tmp_path / "t.yaml")])
    err = capsys.readouterr().err
    assert code == 2 and not (tmp_path / "t.yaml").exists()
    assert "positioner 0" in err and "broadcast" in err and "--id-map" in err
    assert len(err.strip().splitlines()) == 1


@settings(max_examples=30, deadline=None, derandomize=True)
@given(times=st.lists(st.floats(0.0, 30.0), min_size=2, max_size=30, unique=True))
def test_snapped_times_lie_on_the_grid_in_order_never_early(times):
    t = np.sort(np.array(times))
    t -= t[0]
    table = CommandTable(np.array([5]), np.array([0, len(t)]), t, np.zeros((len(t), 2)))
    out = snap_times(table).t_s
    steps = out / TIME_STEP_S
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert np.all(np.diff(out) >= TIME_STEP_S - 1e-9) and np.all(out >= t - 1e-9)


def test_jaeger_joints_with_their_own_times_are_interpolated(tmp_path):
    path = tmp_path / "j.json"
    path.write_text(json.dumps({"7": {"alpha": [[0, 0], [10, 2]],
                                      "beta": [[180, 0], [170, 1], [170, 2]]}}))
    t = read_jaeger(path)
    np.testing.assert_allclose(t.t_s, [0, 1, 2])
    np.testing.assert_allclose(t.q_deg, [[0, 180], [5, 170], [10, 170]])


@pytest.mark.parametrize("doc, message", [
    ({"x": {"alpha": [[0, 0]], "beta": [[0, 0]]}}, "'x' is not an integer"),
    ({"3": {"alpha": [[0, 0], [1, 0]], "beta": [[0, 0]]}}, "positioner 3: alpha: times"),
    ({"3": {"alpha": [[0, 0]]}}, "positioner 3: beta: expected"),
    ([], "expected an object"),
])
def test_malformed_jaeger_documents_are_rejected(tmp_path, doc, message):
    path = tmp_path / "j.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(CommandTableError, match=message):
        read_jaeger(path)


def test_export_of_a_missing_plan_exits_2(tmp_path, capsys):
    assert main(["export", str(tmp_path), "--format", "jaeger", "-o",
                 str(tmp_path / "x.json")]) == 2
    assert "commands.csv: no such file" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_parquet_export_round_trips_the_table_exactly(plan_dir, tmp_path):
    pytest.importorskip("pyarrow")
    from planner.io.export import read_parquet
    path = tmp_path / "commands.parquet"
    folder, _ = plan_dir
    assert main(["export", str(folder), "--format", "parquet", "-o", str(path), "-q"]) == 0
    table, back = read_commands(folder / "commands.csv"), read_parquet(path)
    np.testing.assert_array_equal(back.ids, table.ids)
    np.testing.assert_array_equal(back.offsets, table.offsets)
    np.testing.assert_array_equal(back.t_s, table.t_s)       # typed: no decimal loss
    np.testing.assert_array_equal(back.q_deg, table.q_deg)
    import pyarrow.parquet as pq
    schema = pq.read_schema(path)
    assert [str(schema.field(i).type) for i in range(4)] == ["int64", "double", "double",
                                                             "double"]
    assert schema.metadata[b"format"] == b"fiberpos-commands/1"


def test_a_grid_round_trips_through_a_table_and_only_a_grid_comes_back():
    """grid_from_table inverts table_from_grid; a table whose positioners have
    knots at different times is no grid."""
    from planner.io.export import CommandTable, grid_from_table, table_from_grid
    rng = np.random.default_rng(3)
    times, q = np.array([0.0, 0.5, 1.25]), rng.uniform(0, 180, (3, 4, 2))
    table = table_from_grid(np.arange(10, 14), times, q)
    back = grid_from_table(table)
    assert back is not None
    np.testing.assert_array_equal(back[0], times)
    np.testing.assert_array_equal(back[1], q)
    shifted = table.t_s.copy()
    shifted[4] += 0.1                        # positioner 1's second knot
    assert grid_from_table(CommandTable(table.ids, table.offsets, shifted, table.q_deg)) is None
