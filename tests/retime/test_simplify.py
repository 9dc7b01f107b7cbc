"""Knot budgets: simplified tables stay within their tolerance and verify, or are refused."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENARIOS
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.cli import main
from planner.io.export import read_commands
from planner.io.scenario_file import load_scenario
from planner.model.errors import SettingsError
from planner.retime.simplify import SimplifySettings, simplify, simplify_knots


@given(st.integers(3, 60), st.integers(0, 10_000), st.floats(0.01, 5.0),
       st.one_of(st.none(), st.integers(2, 40)))
@settings(max_examples=60, deadline=None)
def test_simplified_knots_stay_within_the_reported_deviation(m, seed, tol, budget):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.05, 0.5, m)) - 0.05
    q = np.cumsum(rng.normal(0, 2.0, (m, 2)), axis=0)
    keep, dev = simplify_knots(t, q, tol, budget)
    assert keep[0] == 0 and keep[-1] == m - 1 and np.all(np.diff(keep) > 0)
    if budget is not None:
        assert len(keep) <= budget
    # the simplified motion, linear between kept knots, at every original knot
    approx = np.column_stack([np.interp(t, t[keep], q[keep, j]) for j in range(2)])
    worst = np.abs(approx - q).max()
    assert worst <= dev + 1e-9
    if budget is None or len(keep) < budget:
        assert worst <= max(tol, 1e-6) + 1e-9


def test_collinear_knots_are_dropped_exactly():
    t = np.linspace(0, 1, 11)
    q = np.column_stack([10 * t, 180 - 5 * t])
    keep, dev = simplify_knots(t, q, 0.0, None)
    assert keep.tolist() == [0, 10] and dev < 1e-9


@pytest.fixture(scope="module")
def moons(tmp_path_factory):
    out = tmp_path_factory.mktemp("moons")
    assert main(["plan", str(SCENARIOS / "moons-0100.json"), "--out", str(out), "-q"]) == 0
    return load_scenario(SCENARIOS / "moons-0100.json"), read_commands(out / "commands.csv")


def test_a_knot_budget_verifies_and_keeps_the_makespan(moons):
    scenario, table = moons
    r = simplify(scenario, table, SimplifySettings(max_knots=32))
    assert r.ok and r.verification.ok
    assert r.table.knot_counts.max() <= 32 < table.knot_counts.max()
    assert r.makespan_after_s == pytest.approx(r.makespan_before_s)
    ids = scenario.positioners.ids
    np.testing.assert_allclose(r.table.end_pose(ids), table.end_pose(ids))


def test_a_loose_tolerance_is_tightened_where_clearance_broke(moons):
    scenario, table = moons
    r = simplify(scenario, table, SimplifySettings(tolerance_deg=8.0))
    assert r.ok and r.rounds > 1 and r.max_deviation_deg < 8.0


def test_an_impossible_budget_is_refused_not_written(tmp_path):
    out = tmp_path / "plan"
    code = main(["plan", str(SCENARIOS / "moons-0100.json"), "--out", str(out), "-q",
                 "--max-knots", "4"])
    assert code == 3 and not out.exists()


def test_plan_reports_the_simplification(tmp_path):
    out = tmp_path / "plan"
    assert main(["plan", str(SCENARIOS / "contention-7.json"), "--out", str(out), "-q",
                 "--max-knots", "16", "--tolerance", "0.05"]) == 0
    report = json.loads((out / "report.json").read_text())
    s = report["simplification"]
    assert s["ok"] and s["max_knots_per_positioner"] <= 16
    assert s["knots_after"] == report["knots"] < s["knots_before"]
    assert s["makespan_change_s"] == pytest.approx(s["makespan_after_s"] - s["makespan_before_s"])
    assert main(["verify", str(SCENARIOS / "contention-7.json"), str(out / "commands.csv"),
                 "-q"]) == 0


@pytest.mark.parametrize("kwargs", [{"max_knots": 1}, {"tolerance_deg": 0.0}, {"rounds": 0}])
def test_bad_simplify_settings_are_rejected(kwargs):
    with pytest.raises(SettingsError):
        SimplifySettings(**kwargs)
