"""Rollouts: the priority layer resolves a head-on deadlock that plain APF cannot,
CAPF completes the paper's maximum-contention neighbourhood, capsule repulsion
never lets two capsules touch, and the motion respects joint ranges and speeds."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SCENARIOS

from planner import SettingsError, load_scenario
from planner.cli import main
from planner.model.geometry import forward_kinematics, pair_clearance
from planner.model.neighbours import neighbour_graph
from planner.pipeline.rollout import rollout, rollout_problem
from planner.potential.apf import FieldSettings
from planner.potential.rollout import (
    RolloutSettings,
    Status,
    init_rollout,
    run_rollout,
    step_rollout,
)

PAPER = dict(lambda1=1.0, lambda2=0.05, lambda3=0.03)


def load(name):
    return load_scenario(SCENARIOS / f"{name}.json")


def test_head_on_deadlock_needs_the_priority_layer():
    s = load("headon-2")
    plain = rollout(s, FieldSettings(field="apf", **PAPER),
                    RolloutSettings(priority_layer=False, t_max_s=60))
    assert plain.n_converged == 0 and plain.final_error.min() > 5.0  # deadlocked mid-way
    layered = rollout(s, FieldSettings(field="apf", **PAPER), RolloutSettings(t_max_s=60))
    assert layered.status is Status.CONVERGED and layered.n_converged == 2
    assert layered.yields.sum() >= 1


def test_capf_completes_the_contention_neighbourhood():
    s = load("contention-7")
    r = rollout(s, FieldSettings(field="capf", **PAPER))
    assert r.status is Status.CONVERGED and r.n_converged == 7
    assert np.all(r.final_error < RolloutSettings().converge_tol_mm)


def test_swap_case_converges():
    r = rollout(load("swap-2"))
    assert r.n_converged == 2


def _exact_min_clearance(s, r):
    g = neighbour_graph(s.positioners)
    elbow, tip = forward_kinematics(s.positioners, r.q)
    return pair_clearance(s.positioners, elbow, tip, g.pairs).min(axis=1)


@pytest.mark.parametrize("name,t_max", [("swap-2", 60), ("headon-2", 60), ("contention-7", 60),
                                        ("moons-batch1-0052", 60), ("moons-batch2-0054", 60),
                                        ("sdss5-0500", 15)])
@pytest.mark.parametrize("field", ["apf", "capf"])
def test_capsule_repulsion_never_touches(name, t_max, field):
    s = load(name)
    r = rollout(s, FieldSettings.from_parameters(s.parameters, field=field),
                RolloutSettings(t_max_s=t_max))
    assert np.all(r.min_clearance >= 0.0)
    exact = _exact_min_clearance(s, r)  # independent: every pair, exact distances
    assert np.all(exact >= 0.0)
    assert np.all(exact >= r.min_clearance - 1e-9)  # the recorded value is a lower bound


def test_motion_respects_ranges_and_speeds():
    s = load("moons-batch1-0052")
    st = RolloutSettings(t_max_s=30)
    r = rollout(s, FieldSettings(field="capf"), st)
    rng = s.positioners.joint_range
    assert np.all(r.q >= rng[None, :, :, 0] - 1e-9) and np.all(r.q <= rng[None, :, :, 1] + 1e-9)
    speed = np.abs(np.diff(r.q, axis=0)) / st.dt_s
    assert np.all(speed <= s.positioners.vmax[None] * (1 + 1e-9))
    np.testing.assert_allclose(r.q[0], s.start)


def test_step_api_is_deterministic_and_matches_run():
    s = load("contention-7")
    fs, st = FieldSettings(), RolloutSettings(t_max_s=5, stop_when_converged=False)
    problem = rollout_problem(s, fs, st)
    state = init_rollout(problem, st)
    for _ in range(100):
        step_rollout(problem, st, state)
    r = run_rollout(problem, st)
    np.testing.assert_array_equal(r.q[-1], state.q)
    assert state.t == pytest.approx(5.0)


def test_untargeted_positioners_stay_home():
    """Under the APF a positioner without target moves only when repelled (under
    CAPF the cooperative term also moves it, by design)."""
    s = load("sdss5-0500")  # 50 of its 500 robots have no target
    r = rollout(s, FieldSettings(field="apf"), RolloutSettings(t_max_s=10))
    idle = np.setdiff1d(np.arange(s.n), s.targets.index)
    moved = np.abs(r.q[-1, idle] - s.start[idle]).max(axis=1)
    assert np.median(moved) < 1e-6
    assert not r.targeted[idle].any()


@pytest.mark.parametrize("kwargs", [{"dt_s": 0}, {"t_max_s": -1}, {"control": "pid"},
                                    {"time_constant_s": 0}, {"stall_progress_mm": -1}])
def test_bad_rollout_settings(kwargs):
    with pytest.raises(SettingsError):
        RolloutSettings(**kwargs)


def test_cli_rollout_writes_report_and_trajectories(tmp_path, capsys):
    out = tmp_path / "ro"
    code = main(["rollout", str(SCENARIOS / "headon-2.json"), "--field", "apf", "--out",
                 str(out), "--lambda3", "0.04"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["converged"] == report["targets"] == 2
    assert report["parameters"]["field"] == "apf" and report["parameters"]["lambda3"] == 0.04
    assert {p["status"] for p in report["positioners"]} == {"converged"}
    assert report["motion_time_s"] > 0 and report["wall_time_s"] > 0
    data = np.load(out / "trajectories.npz")
    assert data["q_deg"].shape == (len(data["times_s"]), 2, 2)
    assert data["positioner_id"].tolist() == [0, 1]
    assert not list(out.glob(".*"))


def test_cli_rollout_incomplete_exits_1(tmp_path):
    code = main(["rollout", str(SCENARIOS / "headon-2.json"), "--field", "apf", "--no-priority",
                 "--t-max", "20", "--out", str(tmp_path / "ro"), "-q"])
    assert code == 1
    report = json.loads((tmp_path / "ro" / "report.json").read_text())
    assert {p["status"] for p in report["positioners"]} == {"not_converged"}
