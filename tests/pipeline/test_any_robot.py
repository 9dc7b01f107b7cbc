"""Any robot, any instrument: fields where every positioner carries its own calibrated
model (arm lengths, buffers, offsets, speeds, beta ranges mixed between [0, 180],
[-10, 190] and [0, 360]) plan to a verified table; the fold comes from the model."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import GenerateSettings, PlanStatus, generate, plan, verify
from planner.io.scenario_file import scenario_from_json, scenario_to_json
from planner.pipeline.settings import PortfolioSettings
from planner.pipeline.strategies.staged import folded_pose


@settings(max_examples=5, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(preset=st.sampled_from(["sdss5", "moons", "sdss5-wok"]), n=st.integers(3, 10),
       seed=st.integers(0, 10_000), start=st.sampled_from(["folded", "random"]))
def test_fields_of_random_robot_models_plan_complete_and_verified(preset, n, seed, start):
    scenario = generate(GenerateSettings(preset=preset, n=n, seed=seed, start=start,
                                         vary=0.05))
    scenario = scenario_from_json(scenario_to_json(scenario))   # as a file carries it
    result = plan(scenario)
    assert result.status is PlanStatus.COMPLETE, [a.detail for a in result.attempts]
    assert verify(scenario, result.table).ok


@settings(max_examples=3, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(7, 19), seed=st.integers(0, 10_000))
def test_fields_with_fiducials_plan_verified_and_name_what_they_leave(n, seed):
    """With fiducials between the robots a target may have a clear end pose and no
    way there; the plan is verified anyway, and every target it leaves has a reason."""
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=n, seed=seed, vary=0.05,
                                         fiducials=n // 3))
    result = plan(scenario)
    assert result.status is not PlanStatus.NO_PLAN, [a.detail for a in result.attempts]
    assert verify(scenario, result.table).ok
    assert result.targets - len(result.unreached) == result.report(scenario)["reached"]
    assert all(u.reason.value in ("unreachable", "end_collision", "no_path")
               for u in result.unreached)


def test_the_fold_is_the_models_not_the_top_of_the_range():
    """SDSS-V's beta range is [0, 360], where 360 is the arm extended: the fold (and
    the folded start) is beta 180, and a robot may name its own."""
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=7, seed=1))
    pos = scenario.positioners
    assert np.all(pos.beta_range[:, 1] == 360.0) and np.all(pos.fold_beta == 180.0)
    assert np.allclose(scenario.start[:, 1], 180.0)
    fold = folded_pose(scenario, PortfolioSettings().tuck)
    assert np.allclose(fold[:, 1], 180.0)


@pytest.mark.parametrize("bad, message", [(400.0, "fold_beta"), (-20.0, "fold_beta")])
def test_a_fold_outside_the_range_is_rejected(bad, message):
    from planner import ScenarioError
    doc = scenario_to_json(generate(GenerateSettings(preset="moons", n=3, seed=1)))
    doc["positioners"][1]["fold_beta"] = bad
    with pytest.raises(ScenarioError, match=message):
        scenario_from_json(doc, file="f.json")


@pytest.mark.slow
def test_a_robot_whose_searched_motions_all_meet_a_fiducial_gets_home_by_a_tail():
    """Varied SDSS-V as built, 500 robots, seed 1: every motion the schedule finds for
    positioner 293 meets a fiducial; the tail (whose refinement keeps clear of the
    fiducials, on knots made denser where a tail grazes one between them) brings it
    home. Only the target no path reaches is left."""
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=500, seed=1, vary=0.05,
                                         fiducials=60))
    result = plan(scenario)
    assert result.table is not None and verify(scenario, result.table).ok
    assert [(u.positioner, u.reason.value) for u in result.unreached] == [(366, "unreachable")]


@pytest.mark.slow
def test_min_time_goes_on_with_the_positioners_that_end_the_plan_now():
    """SDSS-V as built, 1,000 robots, seed 1: after the first minimum-time success a
    positioner outside the group ends the plan; the group is chosen again, and the
    plan ends within 1.20x of the bound."""
    scenario = generate(GenerateSettings(preset="sdss5-wok", n=1000, seed=1, fiducials=60))
    result = plan(scenario)
    assert result.table is not None and verify(scenario, result.table).ok
    detail = next(a.detail for a in result.attempts if a.strategy == "min-time")
    assert "then IPOPT on" in detail
    assert result.makespan_s <= 1.20 * result.bound_s
