"""`planner check`: feasible bundled scenarios pass; each kind of infeasibility is
found and names the right positioner ids; malformed input exits 2 with one line."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENARIOS

from planner import check, forward_kinematics, inverse_kinematics, load_scenario
from planner.cli import main
from planner.io.scenario_file import scenario_from_json

BUNDLED = sorted(SCENARIOS.glob("*.json"))


def test_there_are_bundled_scenarios():
    names = {p.stem for p in BUNDLED}
    assert {"swap-2", "headon-2", "contention-7", "sdss5-0500", "moons-batch1-0052",
            "moons-batch2-1006"} <= names
    assert len(BUNDLED) == 17


@pytest.mark.parametrize("path", BUNDLED, ids=[p.stem for p in BUNDLED])
def test_bundled_scenarios_are_feasible(path, capsys):
    assert main(["check", str(path)]) == 0
    assert "feasible" in capsys.readouterr().out


def _check_doc(doc):
    return check(scenario_from_json(doc))


def test_three_is_feasible(doc):
    r = _check_doc(doc)
    assert r.feasible and r.branch.tolist() == [0, 0, 0]
    _, tip = forward_kinematics(scenario_from_json(doc).positioners, r.end_pose)
    np.testing.assert_allclose(tip, [[-10, 15], [25, 20], [60, -15]], atol=1e-9)


def test_unreachable_target(doc):
    doc["targets"][1].update(x=25.0, y=30.0)  # 30 mm from its base; reach is 25
    r = _check_doc(doc)
    assert [(p.positioner, p.kind) for p in r.problems] == [(11, "unreachable")]
    assert "30.000 mm from the base" in r.problems[0].detail


def test_target_inside_the_inner_hole(doc):
    doc["targets"][2].update(x=55.0, y=0.0)  # 5 mm from the base; |17 - 8| = 9
    assert [(p.positioner, p.kind) for p in _check_doc(doc).problems] == [(12, "unreachable")]


def test_explicit_pose_outside_range_is_unreachable(doc):
    doc["positioners"][0]["beta_range"] = [-180.0, 180.0]
    s = scenario_from_json(doc)
    ik = inverse_kinematics(s.positioners.subset(np.array([0])), np.array([[-10.0, 15.0]]))
    doc["positioners"][0]["beta_range"] = [0.0, 180.0]
    doc["targets"][0].update(alpha=float(ik.q[0, 1, 0]), beta=float(ik.q[0, 1, 1]))  # beta < 0
    r = _check_doc(doc)
    assert [(p.positioner, p.kind) for p in r.problems] == [(10, "unreachable")]
    assert "outside the joint ranges" in r.problems[0].detail


def test_colliding_end_poses(doc):
    doc["targets"][0].update(x=12.5, y=5.0)
    doc["targets"][1].update(x=12.5, y=8.0)
    r = _check_doc(doc)
    assert r.problem_ids("end_collision") == {10, 11}
    assert {p.kind for p in r.problems} == {"end_collision"}
    assert "positioner 11" in next(p.detail for p in r.problems if p.positioner == 10)


@pytest.mark.parametrize("gap,collides", [(0.001, False), (-0.001, True)])
def test_near_miss_versus_collision(doc, gap, collides):
    """11 stays folded (untargeted): its arm ends at (16, 0). 10's tip on the axis at
    x = 16 - 5 - gap leaves exactly ``gap`` mm between the capsules (buffers 2.5)."""
    del doc["targets"][1]
    doc["targets"][0].update(x=16.0 - 5.0 - gap, y=0.0)
    r = _check_doc(doc)
    assert r.feasible is not collides
    if collides:
        assert r.problem_ids("end_collision") == {10, 11}
        assert "by 0.001 mm" in r.problems[0].detail


def test_start_collision(doc):
    doc["positioners"][1].update(alpha0=180.0, beta0=0.0)  # 11 points at 10's base
    r = _check_doc(doc)
    assert r.problem_ids("start_collision") == {10, 11}
    assert all("start pose" in p.detail for p in r.problems if p.kind == "start_collision")


def test_fiducial_hit(doc):
    doc["fiducials"].append({"x": 58.0, "y": -10.0, "radius": 1.0})  # on 12's end arm
    r = _check_doc(doc)
    assert [(p.positioner, p.kind) for p in r.problems] == [(12, "fiducial_collision")]
    assert "fiducial 1" in r.problems[0].detail and "end pose" in r.problems[0].detail


def test_fiducial_hit_at_start(doc):
    doc["fiducials"].append({"x": -5.0, "y": 0.0, "radius": 0.5})  # on 10's folded arm
    r = _check_doc(doc)
    assert r.problem_ids("fiducial_collision") == {10}
    assert all("start pose" in p.detail for p in r.problems)


def test_untargeted_positioner_counts_at_its_start(doc):
    del doc["targets"][1]  # 11 stays folded: arm from (33, 0) to (16, 0)
    doc["targets"][0].update(x=14.0, y=0.0)
    r = _check_doc(doc)
    assert r.problem_ids("end_collision") == {10, 11}


def test_branch_choice_avoids_end_collision(doc):
    """10 may use either elbow to reach (15, 0); 11's arm (explicit pose, elbow below
    the axis) blocks the lower elbow: the check must pick the upper one."""
    doc["positioners"][0]["beta_range"] = [-180.0, 180.0]
    doc["positioners"][1]["beta_range"] = [-180.0, 180.0]
    doc["targets"][0].update(x=15.0, y=0.0)
    doc["targets"][1].update(x=3.0, y=-10.0)
    s = scenario_from_json(doc)
    one = s.positioners.subset(np.array([1]))
    ik = inverse_kinematics(one, np.array([[3.0, -10.0]]))
    elbows = [forward_kinematics(one, ik.q[:, b])[0][0] for b in (0, 1)]
    below = int(np.argmin([e[1] for e in elbows]))
    doc["targets"][1].update(alpha=float(ik.q[0, below, 0]), beta=float(ik.q[0, below, 1]))
    s = scenario_from_json(doc)
    r = check(s)
    assert r.feasible, r.problems
    elbow, _ = forward_kinematics(s.positioners, r.end_pose)
    assert elbow[0, 1] > 0
    # With 10 held to the lower elbow only, the same assignment is infeasible.
    lower = 0 if forward_kinematics(s.positioners.subset(np.array([0])),
                                    inverse_kinematics(s.positioners.subset(np.array([0])),
                                                       np.array([[15.0, 0.0]])).q[:, 0]
                                    )[0][0, 1] < 0 else 1
    rng = [0.0, 180.0] if lower == 0 else [-180.0, 0.0]
    doc["positioners"][0]["beta_range"] = rng
    doc["positioners"][0]["beta0"] = 180.0 if lower == 0 else -180.0
    assert _check_doc(doc).problem_ids("end_collision") == {10, 11}


# ----------------------------------------------------------------------------- CLI


def test_cli_json_lists_problems(doc, write, capsys):
    doc["targets"][1].update(x=25.0, y=30.0)
    assert main(["check", str(write(doc)), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["feasible"] is False and out["positioners"] == 3
    assert out["problems"] == [{"positioner": 11, "kind": "unreachable",
                                "detail": out["problems"][0]["detail"]}]


@pytest.mark.parametrize("mutate,field", [
    (lambda d: d["positioners"][1].pop("y"), "positioners[1].y"),
    (lambda d: d["positioners"][2].update(id=10), "positioners[2].id"),
    (lambda d: d["robot"].update(beta_range=[90, 10]), "robot.beta_range"),
    (lambda d: d["targets"].append({"positioner": 5, "x": 1, "y": 1}), "targets[3].positioner"),
])
def test_cli_malformed_exits_2_with_one_line(doc, write, capsys, mutate, field):
    mutate(doc)
    assert main(["check", str(write(doc))]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err and "Traceback" not in err


def test_cli_bad_json_exits_2(write, capsys):
    assert main(["check", str(write("{oops"))]) == 2
    assert "malformed JSON" in capsys.readouterr().err


def test_cli_generate_then_check(tmp_path, capsys):
    out = tmp_path / "g.json"
    assert main(["scenario", "generate", "--preset", "pfs", "--n", "40", "--seed", "3",
                 "--start", "random", "--fill", "0.5", "-o", str(out)]) == 0
    s = load_scenario(out)
    assert s.n == 40 and s.targets.m == 20
    assert main(["check", str(out)]) == 0


def test_cli_generate_bad_fill_exits_2(tmp_path, capsys):
    assert main(["scenario", "generate", "--preset", "pfs", "--n", "4", "--fill", "0",
                 "-o", str(tmp_path / "x.json")]) == 2
    assert "fill" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
