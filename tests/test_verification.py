"""Verification catches planted collisions (at a knot and between knots), velocity
and acceleration violations, a wrong start, a missing positioner; command tables
round-trip through the CSV format."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner import check
from planner.io.export import (
    CommandTable,
    CommandTableError,
    read_commands,
    table_from_grid,
    write_commands,
)
from planner.io.scenario_file import scenario_from_json
from planner.model.motion import TimingSettings, synchronous_segment
from planner.verification import verify


@pytest.fixture
def plan(doc):
    s = scenario_from_json(doc)
    t, q = synchronous_segment(s.positioners, s.start, check(s).end_pose, TimingSettings())
    return s, table_from_grid(s.positioners.ids, t, q)


@pytest.fixture
def planted(plan):
    """The plan slowed 100x, with 10's arm pointed at 11's base for one knot."""
    s, table = plan
    slow = CommandTable(table.ids, table.offsets, table.t_s * 100, table.q_deg)
    return s, slow.with_knot(0, slow.knot_counts[0] // 2, np.array([0.0, 0.0]))


def kinds(result):
    return {v.kind for v in result.violations}


def test_direct_plan_verifies(plan):
    s, table = plan
    r = verify(s, table)
    assert r.ok and r.reached.all() and r.min_clearance_mm > 0
    assert r.makespan_s == pytest.approx(table.t_s[-1])


def test_round_trip_through_csv(plan, tmp_path):
    s, table = plan
    write_commands(table, tmp_path / "commands.csv")
    back = read_commands(tmp_path / "commands.csv")
    assert back.ids.tolist() == sorted(table.ids.tolist())
    np.testing.assert_allclose(back.q_deg, table.q_deg, atol=5e-7)
    np.testing.assert_allclose(back.t_s, table.t_s, atol=5e-7)
    assert verify(s, back).ok  # the limits hold on the numbers as written
    text = (tmp_path / "commands.csv").read_text().splitlines()
    assert text[0] == "positioner_id,t_s,alpha_deg,beta_deg"
    assert text[1].split(",")[1] == "0.000000"


def test_planted_collision_at_a_knot(plan):
    s, table = plan
    # Slow everything down 100x so that moving one knot breaks no speed limit...
    slow = CommandTable(table.ids, table.offsets, table.t_s * 100, table.q_deg)
    assert verify(s, slow).ok
    # ...then point 10's arm straight at 11's base for one knot.
    k = slow.knot_counts[0] // 2
    q_bad = slow.knots(0)[1][k] * 0 + np.array([0.0, 0.0])  # alpha 0, beta 0: tip at (25, 0)
    step = np.abs(q_bad - slow.knots(0)[1][k]).max()
    bad = slow.with_knot(0, k, q_bad)
    r = verify(s, bad)
    assert "collision" in kinds(r)
    hit = next(v for v in r.violations if v.kind == "collision")
    assert {hit.positioner, hit.other} == {10, 11}
    assert step / (5 * 100 * 0.05) < s.positioners.vmax[0, 0] or "velocity" in kinds(r)


def test_collision_between_knots_is_found():
    """Two knots only: 10, fully extended, swings alpha 0 -> 90 deg past 11's upright
    arm; both knots are clear (3 mm and 20 mm), the sweep is not (-3.7 mm midway),
    so only the continuous check can see it."""
    import json

    from conftest import three_doc
    doc = three_doc()
    doc["positioners"] = doc["positioners"][:2]
    doc["targets"] = []
    doc["fiducials"] = []
    doc["positioners"][0].update(alpha0=0.0, beta0=0.0)     # 10 points at 11, tip (25, 0)
    doc["positioners"][1].update(alpha0=90.0, beta0=0.0)    # 11 upright: arm (25, 8)-(25, 25)
    s = scenario_from_json(json.loads(json.dumps(doc)))
    start = s.start
    end = start.copy()
    end[0] = [90.0, 0.0]  # 10 swings up, sweeping past 11's arm
    table = table_from_grid(s.positioners.ids, np.array([0.0, 1000.0]), np.stack([start, start]))
    table = CommandTable(table.ids, table.offsets, np.array([0.0, 1000.0, 0.0, 1000.0]),
                         np.array([start[0], end[0], start[1], start[1]]))
    from planner.model.geometry import forward_kinematics, pair_clearance
    e, t = forward_kinematics(s.positioners, np.stack([start, end]))
    assert np.all(pair_clearance(s.positioners, e, t, np.array([[0, 1]])) > 0)  # knots clear
    r = verify(s, table)
    assert "collision" in kinds(r)
    assert any("between knots" in v.detail for v in r.violations)


def test_planted_velocity_violation(plan):
    s, table = plan
    k = 3
    q = table.knots(1)[1][k].copy()
    q[1] += 2.0  # 2 deg in one 0.05 s step: 40 deg/s > 22.5
    r = verify(s, table.with_knot(1, k, q))
    vel = [v for v in r.violations if v.kind == "velocity"]
    assert vel and vel[0].positioner == 11 and abs(vel[0].value) > 22.5
    assert "acceleration" in kinds(r)


def test_wrong_start_missing_and_unknown(plan):
    s, table = plan
    r = verify(s, table.with_knot(2, 0, table.knots(2)[1][0] + [1.0, 0.0]))
    assert "start" in kinds(r)
    # Drop positioner 12 entirely and rename it 99.
    ids = table.ids.copy()
    ids[2] = 99
    r = verify(s, CommandTable(ids, table.offsets, table.t_s, table.q_deg))
    assert {"missing", "unknown"} <= kinds(r) and not r.ok


def test_unequal_end_times(plan):
    s, table = plan
    t = table.t_s.copy()
    t[table.offsets[1] - 1] += 1.0  # positioner 10 rests one second longer
    assert "timing" in kinds(verify(s, CommandTable(table.ids, table.offsets, t, table.q_deg)))


def test_unreached_target_is_reported_not_violated(plan, doc):
    s, table = plan
    doc["targets"][0].update(x=-9.0, y=16.0)  # a different target for 10
    other = scenario_from_json(doc)
    r = verify(other, table)
    assert not r.reached[0] and r.reached[1:].all()


@pytest.mark.parametrize("text,line", [("id,t\n1,0\n", 1), ("positioner_id,t_s,alpha_deg,beta_deg\n"
                                                               "1,0,0,0\n1,0,0,0\n", 3),
                                         ("positioner_id,t_s,alpha_deg,beta_deg\n2,0,0,0\n"
                                          "1,0,0,0\n", 3)])
def test_malformed_tables_rejected(tmp_path, text, line):
    p = tmp_path / "c.csv"
    p.write_text(text)
    with pytest.raises(CommandTableError) as err:
        read_commands(p)
    assert err.value.line == line


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_clearances_in_threads_find_the_same(planted, threads):
    """Parts of the pairs checked side by side in threads report what one thread
    reports: the planted collision, the same minimum clearance and samples."""
    from planner.verification import VerifySettings
    s, bad = planted
    one = verify(s, bad, VerifySettings(threads=1))
    many = verify(s, bad, VerifySettings(threads=threads))
    assert "collision" in kinds(one)
    assert many.violations == one.violations
    assert many.min_clearance_mm == one.min_clearance_mm
    assert many.samples == one.samples


def test_verify_threads_must_be_positive():
    from planner.model.errors import SettingsError
    from planner.verification import VerifySettings
    with pytest.raises(SettingsError, match="threads"):
        VerifySettings(threads=0)


def _dense_clearance(s, table, step_deg=0.01):
    """The lowest clearance of the table's two positioners at samples of every
    interval between their knots where no joint moves more than ``step_deg``,
    and how much it can dip between those samples (verify's bound)."""
    from planner.model.geometry import forward_kinematics, pair_clearance
    pos = s.positioners
    union = np.unique(table.t_s)
    times = [union[:1]]
    for t0, t1 in zip(union[:-1], union[1:], strict=True):
        q0, q1 = table.sample(np.array([t0, t1]))
        n = int(np.ceil(np.abs(q1 - q0).max() / step_deg)) + 1
        times.append(np.linspace(t0, t1, max(n, 2))[1:])
    q = table.sample(np.concatenate(times))
    e, t = forward_kinematics(pos, q)
    move = np.abs(np.diff(q, axis=0))
    arm = ((pos.l_alpha + pos.l_beta) * move[..., 0] + pos.l_beta * move[..., 1]) * np.pi / 180
    return (float(pair_clearance(pos, e, t, np.array([[0, 1]])).min()),
            0.5 * float(arm.sum(axis=1).max(initial=0.0)))


def _agrees_with_dense(r, dense, dip):
    """verify's result r against the dense check: a collision where the dense one
    finds the capsules 0.2 mm into each other, none where it finds them clear,
    and a minimum clearance never below what the dense one allows."""
    if dense < -0.2:
        assert "collision" in kinds(r)
    if dense > 0:
        assert "collision" not in kinds(r)
    assert r.min_clearance_mm >= dense - dip - 1e-9


@settings(max_examples=60, deadline=None)
@given(a0=st.floats(0.0, 360.0), b0=st.floats(0.0, 180.0), a1=st.floats(0.0, 360.0),
       b1=st.floats(0.0, 180.0), c0=st.floats(0.0, 360.0), c1=st.floats(0.0, 360.0))
def test_sampled_check_matches_a_dense_one(a0, b0, a1, b1, c0, c1):
    """Two neighbours, one sweeping from (a0, b0) to (a1, b1), the other turning
    alpha from c0 to c1 at beta 60, in one slow interval: where a dense sampling
    (0.01 deg) of the motion finds the capsules 0.2 mm into each other, verify
    reports a collision; where it finds them clear, none; its minimum clearance
    is never below the least the dense one allows between its samples (it
    only reports clearances it sampled)."""
    import json

    from conftest import three_doc
    doc = three_doc()
    doc["positioners"] = doc["positioners"][:2]
    doc["targets"], doc["fiducials"] = [], []
    doc["positioners"][0].update(alpha0=a0, beta0=b0)
    doc["positioners"][1].update(alpha0=c0, beta0=60.0)
    s = scenario_from_json(json.loads(json.dumps(doc)))
    end = np.array([[a1, b1], [c1, 60.0]])
    table = CommandTable(s.positioners.ids, np.array([0, 2, 4]), np.array([0.0, 1e4, 0.0, 1e4]),
                         np.array([s.start[0], end[0], s.start[1], end[1]]))
    _agrees_with_dense(verify(s, table), *_dense_clearance(s, table))


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_knots_at_different_times_match_a_dense_check(data):
    """Two neighbours whose knots fall at different times (as in a retimed table:
    verify samples each pair at the union of its members' knot times, the other
    interpolated there): where a dense sampling of the motion finds the capsules
    0.2 mm into each other, verify reports a collision; where it finds them
    clear, none; its minimum clearance is never below what the dense one allows."""
    import json

    from conftest import three_doc
    doc = three_doc()
    doc["positioners"] = doc["positioners"][:2]
    doc["targets"], doc["fiducials"] = [], []
    knots = []
    for _ in range(2):
        count = data.draw(st.integers(2, 4))
        inner = sorted(data.draw(st.sets(st.integers(1, 99), min_size=count - 2,
                                         max_size=count - 2)))
        t = np.array([0.0, *(10.0 * x for x in inner), 1000.0])
        q = np.array([[data.draw(st.floats(0.0, 360.0)), data.draw(st.floats(0.0, 180.0))]
                      for _ in t])
        knots.append((t, q))
    for p, (_, q) in zip(doc["positioners"], knots, strict=True):
        p.update(alpha0=float(q[0, 0]), beta0=float(q[0, 1]))
    s = scenario_from_json(json.loads(json.dumps(doc)))
    offsets = np.array([0, len(knots[0][0]), len(knots[0][0]) + len(knots[1][0])])
    table = CommandTable(s.positioners.ids, offsets, np.concatenate([k[0] for k in knots]),
                         np.concatenate([k[1] for k in knots]))
    _agrees_with_dense(verify(s, table), *_dense_clearance(s, table))


def test_a_collision_between_one_positioners_knots_is_found():
    """B, unfolded, sweeps alpha through A's folded arm between its only two
    knots, while A (at rest) has knots of its own in between: B is interpolated
    at A's knot times, and the collision is found inside B's sweep."""
    import json

    from conftest import three_doc
    doc = three_doc()
    doc["positioners"] = doc["positioners"][:2]
    doc["targets"], doc["fiducials"] = [], []
    doc["positioners"][1].update(alpha0=90.0, beta0=0.0)       # B's arm points up
    s = scenario_from_json(json.loads(json.dumps(doc)))
    table = CommandTable(s.positioners.ids, np.array([0, 4, 6]),
                         np.array([0.0, 30.0, 70.0, 100.0, 0.0, 100.0]),
                         np.array([[0.0, 180.0]] * 4 + [[90.0, 0.0], [270.0, 0.0]]))
    r = verify(s, table)
    hits = [v for v in r.violations if v.kind == "collision"]
    assert len(hits) >= 1 and all({v.positioner, v.other} == {10, 11} for v in hits)
    assert 0.0 < hits[0].t_s < 100.0 and r.min_clearance_mm < 0
    assert not [v for v in r.violations if v.kind != "collision"]
