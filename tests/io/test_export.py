"""Export formats: the jaeger trajectory document round-trips the command table."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENARIOS

from planner.cli import main
from planner.io.export import CommandTableError, read_commands, read_jaeger


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan")
    assert main(["plan", str(SCENARIOS / "swap-2.json"), "--out", str(out), "--format",
                 "jaeger", "-q"]) == 0
    return out


def test_jaeger_export_round_trips_the_table(plan_dir, tmp_path):
    path = tmp_path / "jaeger.json"
    assert main(["export", str(plan_dir), "--format", "jaeger", "-o", str(path), "-q"]) == 0
    assert path.read_text() == (plan_dir / "trajectory.json").read_text()
    table = read_commands(plan_dir / "commands.csv")
    doc = json.loads(path.read_text())
    assert sorted(doc) == sorted(str(i) for i in table.ids)
    for k, pid in enumerate(table.ids):
        t, q = table.knots(k)
        for j, name in enumerate(("alpha", "beta")):
            pts = np.array(doc[str(pid)][name])
            assert pts[0, 1] == 0.0 and np.all(np.diff(pts[:, 1]) > 0)
            # the same motion: the table's linear interpolation at the document's times
            np.testing.assert_allclose(pts[:, 0], np.interp(pts[:, 1], t, q[:, j]), atol=1e-6)
    back = read_jaeger(path)
    np.testing.assert_array_equal(back.ids, np.sort(table.ids))
    np.testing.assert_allclose(back.q_deg, table.q_deg, atol=1e-6)
    np.testing.assert_allclose(back.t_s, table.t_s, atol=1e-9)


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
    assert main(["export", str(plan_dir), "--format", "parquet", "-o", str(path), "-q"]) == 0
    table, back = read_commands(plan_dir / "commands.csv"), read_parquet(path)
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
