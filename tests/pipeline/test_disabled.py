"""Disabled positioners hold their start pose for the whole plan, as obstacles: their
targets and the targets they block are reported with the reason ``disabled``, the
others are planned around them, and the verifier rejects a table that moves them."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import GenerateSettings, PlanStatus, generate, plan, verify
from planner.feasibility.check import check
from planner.io.scenario_file import ScenarioError, scenario_from_json, scenario_to_json
from planner.model.geometry import capsule_cover, point_segment_distance
from tests.conftest import three_doc


def _stuck_doc(target_x: float) -> dict:
    """Three MOONS robots in a row; the middle one (11) disabled with its arm straight
    up (x = 25, y 8 to 25 mm); 12's target at (target_x, 12), left of its base, so
    that its tip comes within target_x - 25 mm of the stuck arm (buffers 2 x 2.5 mm)."""
    doc = three_doc()
    doc["positioners"][1].update(alpha0=90.0, beta0=0.0, disabled=True)
    doc["targets"][2].update(x=target_x, y=12.0)
    return doc


@settings(max_examples=40, deadline=None, derandomize=True)
@given(ax=st.floats(-50, 50), ay=st.floats(-50, 50), length=st.floats(0, 30),
       heading=st.floats(0, 6.3), buffer=st.floats(0.2, 3.0), excess=st.floats(0.001, 0.1),
       u=st.floats(0, 1), r=st.floats(0, 1), phi=st.floats(0, 6.3))
def test_capsule_cover_holds_every_point_of_the_capsule(ax, ay, length, heading, buffer,
                                                        excess, u, r, phi):
    a = np.array([[ax, ay]])
    b = a + length * np.array([[np.cos(heading), np.sin(heading)]])
    xy, radius, owner = capsule_cover(a, b, np.array([buffer]), excess)
    assert (owner == 0).all() and (radius <= buffer + excess + 1e-12).all()
    point = a[0] + u * (b[0] - a[0]) + r * buffer * np.array([np.cos(phi), np.sin(phi)])
    assert (np.linalg.norm(xy - point, axis=1) - radius).min() <= 1e-9
    # and an arm clear of every disc is clear of the capsule
    assert (point_segment_distance(xy, a, b) <= 1e-9).all()


def test_check_names_targets_on_and_blocked_by_a_disabled_positioner():
    blocked = check(scenario_from_json(_stuck_doc(29.5)))          # overlaps by 0.5 mm
    kinds = {(p.positioner, p.kind) for p in blocked.problems}
    assert kinds == {(11, "disabled"), (12, "disabled")}
    assert "disabled positioner 11" in [p.detail for p in blocked.problems
                                        if p.positioner == 12][0]
    near_miss = check(scenario_from_json(_stuck_doc(30.1)))        # clear by 0.1 mm
    assert {(p.positioner, p.kind) for p in near_miss.problems} == {(11, "disabled")}


def test_plan_goes_around_a_disabled_arm_and_holds_it():
    scenario = scenario_from_json(_stuck_doc(30.1))
    result = plan(scenario)
    assert result.status is PlanStatus.INCOMPLETE
    assert [(u.positioner, u.reason.value) for u in result.unreached] == [(11, "disabled")]
    assert verify(scenario, result.table).ok
    t, q = result.table.knots(int(result.table.rows_of(np.array([11]))[0]))
    assert np.allclose(q, [90.0, 0.0]) and t[-1] == pytest.approx(result.makespan_s)
    report = result.report(scenario)
    assert report["reached"] == 2 and report["unreached"][0]["reason"] == "disabled"


def test_verify_rejects_a_table_in_which_a_disabled_positioner_moves():
    free = scenario_from_json(three_doc())
    table = plan(free).table
    doc = three_doc()
    doc["positioners"][1]["disabled"] = True
    result = verify(scenario_from_json(doc), table)
    assert [v.positioner for v in result.violations if v.kind == "disabled"] == [11]


def test_disabled_round_trips_and_a_wrong_type_is_named():
    doc = _stuck_doc(30.1)
    scenario = scenario_from_json(doc)
    assert scenario.positioners.disabled.tolist() == [False, True, False]
    assert scenario_from_json(scenario_to_json(scenario)).positioners.disabled.tolist() == \
        [False, True, False]
    doc["positioners"][1]["disabled"] = "yes"
    with pytest.raises(ScenarioError, match=r"positioners\[1\]\.disabled.*true or false"):
        scenario_from_json(doc, file="s.json")


def test_a_joint_space_cut_by_a_stuck_arm_is_reported_not_searched():
    """On this generated field, positioners 13 and 49 start folded with a stuck arm
    across the only way to their targets (alpha does not wrap)."""
    scenario = generate(GenerateSettings(preset="moons", n=150, seed=3, disabled=0.05))
    assert int(scenario.positioners.disabled.sum()) == 8
    assert not scenario.positioners.disabled[scenario.targets.index].any()
    cut = {p.positioner for p in check(scenario).problems
           if p.kind == "disabled" and "cut its joint space" in p.detail}
    assert cut == {13, 49}


@settings(max_examples=3, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(preset=st.sampled_from(["sdss5-wok", "moons"]), n=st.integers(8, 20),
       seed=st.integers(0, 10_000))
def test_fields_with_stuck_robots_of_random_models_plan_around_them(preset, n, seed):
    scenario = generate(GenerateSettings(preset=preset, n=n, seed=seed, vary=0.05,
                                         disabled=0.15, start="random"))
    result = plan(scenario)
    assert result.status is not PlanStatus.NO_PLAN, [a.detail for a in result.attempts]
    assert verify(scenario, result.table).ok
    for i in np.flatnonzero(scenario.positioners.disabled):
        _, q = result.table.knots(int(result.table.rows_of(scenario.positioners.ids[[i]])[0]))
        assert np.allclose(q, scenario.start[i])
    assert all(u.reason.value in ("disabled", "end_collision", "no_path", "unreachable")
               for u in result.unreached)
