"""`planner plan` and `planner verify`: verified tables or nothing; reasons for every
unreached target; the report's fields."""
from __future__ import annotations

import json
import logging
from dataclasses import replace

import numpy as np
import pytest
from conftest import SCENARIOS, strategy_from

from planner import check, load_scenario
from planner.cli import main
from planner.io.export import read_commands, write_commands
from planner.io.scenario_file import scenario_from_json
from planner.model.motion import TimingSettings, synchronous_segment
from planner.model.neighbours import neighbour_graph
from planner.optimise.catchup_qp import CatchUpSettings
from planner.optimise.clearance import clearances
from planner.pipeline import portfolio as portfolio_module
from planner.pipeline.goals import resolve_goals
from planner.pipeline.plan import plan
from planner.pipeline.result import PlanStatus
from planner.pipeline.settings import (
    STRATEGIES,
    PlanSettings,
    PortfolioSettings,
    WindowSettings,
    WindowTry,
)
from planner.pipeline.strategies import staged as staged_module
from planner.pipeline.strategies import windows as windows_module
from planner.pipeline.strategies.direct import straight_overlap
from planner.pipeline.strategy import Memo, PlanProblem
from planner.retime.warp import WarpSettings
from planner.verification import verify

REPORT_KEYS = {"format", "complete", "targets", "reached", "unreached", "makespan_s",
               "lower_bound_s", "min_clearance_mm", "timings_s", "settings", "planner_version"}


@pytest.mark.parametrize("name", ["headon-2", "contention-7"])
def test_direct_plans_are_complete_verified_and_near_the_bound(name):
    s = load_scenario(SCENARIOS / f"{name}.json")
    r = plan(s)
    assert r.status is PlanStatus.COMPLETE
    direct = next(a for a in r.attempts if a.strategy == "direct")
    assert direct.ok and direct.makespan_s <= 1.01 * r.lower_bound_s
    assert verify(s, r.table).ok  # again, independently of plan()
    # The spec checks finite-difference accelerations at knots, not jerk, so a
    # coarse-knot table may beat the jerk-limited (Ruckig) bound slightly.
    assert 0.95 * r.lower_bound_s <= r.makespan_s <= 1.01 * r.lower_bound_s
    assert REPORT_KEYS <= set(r.report(s))


def test_direct_moves_that_overlap_are_rejected_before_verification():
    """The swap's straight moves drive the arms through each other: the knot
    check turns them down without the verifier's time (and without its entry)."""
    s = load_scenario(SCENARIOS / "swap-2.json")
    r = plan(s, PlanSettings(strategies=("direct", "scheduled")))
    direct = r.attempts[0]
    assert direct.strategy == "direct" and not direct.ok
    assert "1 pairs overlap near t =" in direct.detail
    assert "verify_direct" not in r.timings_s and r.status is PlanStatus.COMPLETE


def test_unreachable_and_colliding_targets_get_reasons(doc):
    doc["targets"][2].update(x=80.0, y=0.0)      # 30 mm from 12's base: unreachable
    doc["targets"][0].update(x=12.5, y=5.0)      # 10 and 11 end on top of each other;
    doc["targets"][1].update(x=12.5, y=8.0)      # 11 has the higher priority (2.0)
    s = scenario_from_json(doc)
    r = plan(s)
    assert r.status is PlanStatus.INCOMPLETE
    assert {(u.positioner, u.reason) for u in r.unreached} == {(12, "unreachable"),
                                                               (10, "end_collision")}
    rep = r.report(s)
    assert rep["reached"] == 1 and not rep["complete"]
    last = r.table.q_deg[r.table.offsets[1:] - 1]
    np.testing.assert_allclose(last[[0, 2]], s.start[[0, 2]])  # the losers stay home


def test_cli_plan_writes_verified_table_and_report(tmp_path):
    out = tmp_path / "plan"
    assert main(["plan", str(SCENARIOS / "contention-7.json"), "--out", str(out), "-q"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["format"] == "fiberpos-report/1" and report["complete"] is True
    assert main(["verify", str(SCENARIOS / "contention-7.json"), str(out / "commands.csv"),
                 "-q"]) == 0


def test_cli_plan_without_a_verified_plan_writes_nothing(doc, write, tmp_path, capsys):
    doc["positioners"][1].update(alpha0=180.0, beta0=0.0)  # 11's start arm lies on 10's
    out = tmp_path / "plan"
    code = main(["plan", str(write(doc)), "--out", str(out)])
    assert code == 3
    assert not out.exists() or not any(out.iterdir())
    assert "nothing written" in capsys.readouterr().err


def test_cli_verify_catches_a_planted_collision(tmp_path, capsys):
    s = load_scenario(SCENARIOS / "contention-7.json")
    table = plan(s).table
    k = table.knot_counts[0] // 2
    bad = table.with_knot(0, k, table.knots(1)[1][k] + [180.0, 0.0])  # 0 mimics 1, turned
    path = tmp_path / "bad.csv"
    write_commands(bad, path)
    assert main(["verify", str(SCENARIOS / "contention-7.json"), str(path), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is False and doc["violations"] > 0
    assert not verify(s, read_commands(path)).ok


def test_cli_verify_malformed_table_exits_2(tmp_path, capsys):
    path = tmp_path / "c.csv"
    path.write_text("id,t\n")
    assert main(["verify", str(SCENARIOS / "contention-7.json"), str(path)]) == 2
    assert "header" in capsys.readouterr().err


def test_staged_plans_retract_to_the_folded_pose_then_extend():
    """Without the retiming (which gives each positioner its own clock), the
    catch-up and the minimum-time stage (which re-time the last ones on grids of their
    own), somewhere in the middle of a ``staged`` plan every positioner is folded at
    once."""
    from planner import GenerateSettings, PlanSettings, generate
    from planner.optimise.mintime import MinTimeSettings
    scenario = generate(GenerateSettings(preset="moons", n=20, seed=2, start="random"))
    result = plan(scenario, PlanSettings(strategies=("staged",),
                                         warp=WarpSettings(active=False),
                                         catch_up=CatchUpSettings(active=False),
                                         min_time=MinTimeSettings(active=False)))
    assert result.status is PlanStatus.COMPLETE and result.strategy == "staged"
    assert verify(scenario, result.table).ok
    t = result.table.t_s[: result.table.offsets[1]]
    q = result.table.sample(t)
    fold = staged_module.folded_pose(scenario, PortfolioSettings().tuck)
    folded = np.abs(q - fold[None]).max(axis=(1, 2)) < 1e-6
    assert folded.any() and not folded[0] and not folded[-1]


def test_the_folded_pose_tucks_alpha_against_the_fold():
    """Beta at its range maximum, alpha turned from its start against beta's
    fold by ``tuck`` of it (so the tip heads for the centre), within alpha's range;
    a folded start stays where it is."""
    from planner import GenerateSettings, generate
    scenario = generate(GenerateSettings(preset="moons", n=60, seed=4, start="random"))
    pos = scenario.positioners
    tuck = PortfolioSettings().tuck
    fold = staged_module.folded_pose(scenario, tuck)
    lo, hi = pos.joint_range[:, 0, 0], pos.joint_range[:, 0, 1]
    turned = scenario.start[:, 0] - tuck * (pos.beta_range[:, 1] - scenario.start[:, 1])
    assert np.array_equal(fold[:, 1], pos.beta_range[:, 1])
    assert np.allclose(fold[:, 0], np.clip(turned, lo, hi))
    inside = (turned > lo) & (turned < hi)
    assert inside.any() and (~inside).any()          # both cases are in the field
    assert np.all(fold[:, 0] >= lo) and np.all(fold[:, 0] <= hi)
    at_fold = replace(scenario, start=fold)
    assert np.array_equal(staged_module.folded_pose(at_fold, tuck), fold)


def _rest_one_row(scenario, graph, out):
    """A retract phase's outcome with one row (the one whose fold is longest,
    that can) resting on its start throughout, as if its refinement had left it."""
    from dataclasses import replace as with_
    times, q = out.grid
    fold = staged_module.folded_pose(scenario, PortfolioSettings().tuck)
    for row in np.argsort(-np.abs(scenario.start[:, 1] - fold[:, 1])):
        still = q.copy()
        still[:, row] = scenario.start[row]
        if clearances(scenario.positioners, still, graph.pairs).min() >= 0:
            return with_(out, grid=(times, still), resting=np.array([row]))
    raise AssertionError("no row can rest")


def test_the_retract_folds_what_its_phase_leaves_on_the_starts(monkeypatch):
    """Where the retract's phase leaves positioners resting on their starts,
    ``retract`` adds a tail that folds them once everyone else is folded: its
    grid starts on the starts, ends with everyone folded, and stays clear."""
    from planner import GenerateSettings, generate
    scenario = generate(GenerateSettings(preset="moons", n=20, seed=2, start="random"))
    pos = scenario.positioners
    graph = neighbour_graph(pos, scenario.fiducials)
    fold = staged_module.folded_pose(scenario, PortfolioSettings().tuck)
    real = staged_module.phase
    rested = []

    def phase(*args, **kwargs):     # the same phase, one row resting on its start
        out = _rest_one_row(scenario, graph, real(*args, **kwargs))
        rested.append(int(out.resting[0]))
        return out
    monkeypatch.setattr(staged_module, "phase", phase)
    (times, q), detail, unfolded = staged_module.retract(scenario, graph, PlanSettings(),
                                                         fold)
    assert len(rested) == 1 and not len(unfolded)
    assert "retract tail for 1 positioners short of their folded poses" in detail
    assert np.allclose(q[0], scenario.start) and np.allclose(q[-1], fold)
    assert np.all(np.diff(times) > 0) and clearances(pos, q, graph.pairs).min() >= 0
    moving = np.abs(np.diff(q, axis=0)).max(axis=2) > 1e-9        # (K-1, N)
    last = len(q) - 2 - np.argmax(moving[::-1], axis=0)
    assert last[rested[0]] == last.max()        # it folds last, in the tail


def test_staged_plans_the_extend_around_what_the_retract_cannot_fold(monkeypatch):
    """Where the retract's own tail fails too, the rows it leaves on their starts
    stay there through the extend (its search goes on around them) and the tail
    at the goals takes them home: the plan is complete and verifies."""
    from dataclasses import replace

    from planner import GenerateSettings, generate
    scenario = generate(GenerateSettings(preset="moons", n=20, seed=2, start="random"))
    real_phase, real_tail = staged_module.phase, staged_module.tail

    def phase(sc, g, st, start, goal, rest, *args, **kwargs):
        out = real_phase(sc, g, st, start, goal, rest, *args, **kwargs)
        return _rest_one_row(sc, g, out) if np.array_equal(goal, sc.start) else out

    def tail(sc, g, st, grid, goal, aim="their goals"):
        if aim != "their goals":
            return (*grid, "tail (failing, for this test); not kept")
        return real_tail(sc, g, st, grid, goal, aim)
    monkeypatch.setattr(staged_module, "phase", phase)
    monkeypatch.setattr(staged_module, "tail", tail)
    st = PlanSettings(strategies=("staged",))
    result = plan(scenario, replace(st, schedule=replace(st.schedule, workers=1)))
    assert result.status is PlanStatus.COMPLETE and verify(scenario, result.table).ok
    detail = next(a.detail for a in result.attempts if a.strategy == "staged")
    assert "extend went on with 1 positioners left unfolded" in detail
    assert "; tail for" in detail


def test_staged_phases_make_the_staged_window_tries(monkeypatch):
    """What a phase's window tries leave rests and the tail takes home, so both
    phases make narrow first tries (one round, no group widened; no third):
    the retract's deadlines and tries are the settings' retract_stretch and
    retract_tries, the extend's extend_stretch and extend_tries; with the
    retiming on, their knots are retimed without the smoothing."""
    from dataclasses import replace

    from planner import GenerateSettings, PlanSettings, generate
    from planner.pipeline.settings import Patience, Source
    seen = []
    real = staged_module.schedule_grid

    def spy(scenario, graph, st, request):
        retract = np.array_equal(request.goal, scenario.start)
        seen.append((request.tries, retract, request.settings.stretch, request.smoothing))
        assert request.tries[0].source is Source.SCHEDULE
        assert request.tries[0].patience is Patience.NARROW
        return real(scenario, graph, st, request)
    monkeypatch.setattr(staged_module, "schedule_grid", spy)
    scenario = generate(GenerateSettings(preset="moons", n=20, seed=2, start="random"))
    st = PlanSettings(strategies=("staged",))
    result = plan(scenario, replace(st, schedule=replace(st.schedule, workers=1)))
    assert result.status is PlanStatus.COMPLETE
    assert len(seen) >= 2
    pf, win = st.portfolio, st.windows
    assert {(tries, retract, stretch) for tries, retract, stretch, _ in seen} == {
        (win.retract_tries, True, pf.retract_stretch),
        (win.extend_tries, False, pf.extend_stretch)}
    assert all(smoothing is False for *_, smoothing in seen)


def test_retiming_without_the_smoothing_skips_smooth_but_not_slow_down(monkeypatch):
    """retimed without ``smoothing`` (for a grid the per-positioner retiming times
    again): at 1x the knots stay as they are, timed as knot_times does, with
    neither slow_down nor smooth called; at 2x, slow_down runs (and its knots
    are kept where they retime shorter), smooth does not."""
    from planner.model.generate import GenerateSettings, generate
    from planner.optimise.refine import knot_times
    from planner.optimise.settings import RefineSettings
    s = generate(GenerateSettings(preset="sdss5", n=10, seed=1))
    pos = s.positioners
    g = neighbour_graph(pos, s.fiducials)
    q = np.linspace(s.start, resolve_goals(s, check(s, g), g)[0], 30)
    faster = np.concatenate([q[::2], np.repeat(q[-1:], 15, axis=0)])  # twice the steps
    called = []
    monkeypatch.setattr(windows_module, "slow_down",
                        lambda *a, **k: called.append("slow") or (faster, 3, 7))
    monkeypatch.setattr(windows_module, "smooth", lambda *a, **k: called.append("smooth"))
    st = PlanSettings().schedule
    h0 = np.full(len(q) - 1, st.dt_s)
    args = (pos, g, q, h0, 1.0, pos.vmax * st.dt_s, st, 0.995, RefineSettings(), None)
    times, out, detail = windows_module.retimed(*args, smoothing=False)
    assert out is q and detail == "" and not called
    assert np.allclose(times, knot_times(pos, q, 0.995, h0=h0))
    times, out, detail = windows_module.retimed(*args[:4], 2.0, *args[5:], smoothing=False)
    assert called == ["slow"] and "3 positioners slowed" in detail
    assert out is q     # twice the steps at the same spacing retime longer: not kept


def test_a_plan_far_above_the_bound_lets_the_next_strategies_try():
    from planner.io.export import table_from_grid
    s = load_scenario(SCENARIOS / "headon-2.json")
    calls = []

    def slowed(name, factor):
        def strategy(scenario, graph, goal, st):
            calls.append(factor)
            times, q = synchronous_segment(scenario.positioners, scenario.start, goal, st.timing)
            return table_from_grid(scenario.positioners.ids, times * factor, q), f"x{factor}"
        return strategy_from(name, strategy)

    mine = [slowed("direct", 3.0), slowed("scheduled", 2.0), slowed("staged", 1.2),
            slowed("refined", 1.1)]
    from planner.optimise.mintime import MinTimeSettings
    r = plan(s, PlanSettings(warp=WarpSettings(active=False),   # (it would retime the 1.2x)
                             catch_up=CatchUpSettings(active=False),
                             min_time=MinTimeSettings(active=False)), strategies=mine)
    # 3x and 2x are above short_enough: go on; 1.2x is short enough: stop there.
    assert calls == [3.0, 2.0, 1.2] and r.strategy == "staged"
    assert [a.ok for a in r.attempts] == [True, True, True]
    assert r.makespan_s == pytest.approx(1.2 * r.attempts[0].makespan_s / 3.0)


def test_a_verified_plan_short_of_some_goals_is_kept_when_none_is_complete():
    from planner.io.export import table_from_grid
    s = load_scenario(SCENARIOS / "contention-7.json")

    def leaves(row):
        def strategy(scenario, graph, goal, st):
            goal = goal.copy()
            goal[row] = scenario.start[row]        # this one never moves
            times, q = synchronous_segment(scenario.positioners, scenario.start, goal, st.timing)
            return table_from_grid(scenario.positioners.ids, times, q), f"leaves row {row}"
        return strategy

    r = plan(s, strategies=[strategy_from("direct", leaves(2))])
    assert r.status is PlanStatus.INCOMPLETE and r.strategy == "direct"
    assert verify(s, r.table).ok
    pid = int(s.positioners.ids[2])
    assert [(u.positioner, u.reason) for u in r.unreached] == [(pid, "no_path")]
    assert "direct plan leaves it short" in r.unreached[0].detail
    assert not r.attempts[0].ok and "1 positioners end short" in r.attempts[0].detail
    # a complete plan found later wins over the one that leaves a positioner short
    from planner.pipeline.strategies import Direct
    later = Direct()
    later.name = "scheduled"
    r = plan(s, strategies=[strategy_from("direct", leaves(2)), later])
    assert r.status is PlanStatus.COMPLETE and r.strategy == "scheduled" and not r.unreached


@pytest.mark.parametrize("name, crossed", [("swap-2", 2), ("contention-7", 0)])
def test_positioners_left_in_collision_rest_on_the_phase_start(name, crossed):
    s = load_scenario(SCENARIOS / f"{name}.json")
    graph = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, graph), graph)
    _, q = synchronous_segment(s.positioners, s.start, goal, TimingSettings())
    rested, rows = windows_module.resting(s.positioners, graph, q, s.start)
    assert len(rows) == crossed
    assert (clearances(s.positioners, rested, graph.pairs) >= 0).all()
    assert np.array_equal(rested[:, rows], np.broadcast_to(s.start[rows], rested[:, rows].shape))
    others = np.setdiff1d(np.arange(s.n), rows)
    assert np.array_equal(rested[:, others], q[:, others])


def test_a_tail_phase_brings_home_the_positioners_a_grid_left_short():
    from planner.pipeline.strategies.tail import tail
    s = load_scenario(SCENARIOS / "swap-2.json")
    graph = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, graph), graph)
    # a grid that leaves both on their starts (crossing straight moves collide)
    rest = (np.array([0.0, 1.0]), np.repeat(s.start[None], 2, axis=0))
    times, q, detail = tail(s, graph, PlanSettings(), rest, goal)
    assert detail.startswith("tail for 2 positioners short of their goals")
    assert np.allclose(q[:2], s.start) and np.allclose(q[-1], goal)
    assert times[1] == pytest.approx(1.0) and (np.diff(times) > 0).all()
    assert (clearances(s.positioners, q, graph.pairs) >= 0).all()
    # its three warm starts, refined side by side, give what one process gives
    from dataclasses import replace
    st = PlanSettings()
    two = tail(s, graph, replace(st, schedule=replace(st.schedule, workers=2)), rest, goal)
    alone = tail(s, graph, replace(st, schedule=replace(st.schedule, workers=1)), rest, goal)
    assert alone[2] == two[2] == detail
    np.testing.assert_array_equal(alone[0], two[0])
    np.testing.assert_array_equal(alone[1], two[1])
    # nothing short: the grid is returned as it is
    done = (np.array([0.0, 1.0]), np.stack([s.start, goal]))
    assert tail(s, graph, PlanSettings(), done, goal)[2] == ""


def _crossed_schedule(s, graph, goal, k=40):
    """A schedule that left the straight lines (which cross) in conflict."""
    from planner.search.settings import ScheduleResult
    q = s.start[None] + np.linspace(0.0, 1.0, k)[:, None, None] * (goal - s.start)[None]
    return ScheduleResult(False, np.arange(k) * 0.1, q, np.zeros(2, dtype=np.int64), 1.2,
                          0, graph.pairs)


def _window_run(s, graph, r, st, tries, rest=None, quick=False, restart=None, workers=None):
    from planner.pipeline.strategies.windows import GridRequest, WindowRun
    request = GridRequest(s.start, s.start, st.schedule, 1.0, tries, rest=rest, quick=quick,
                          restart=restart)
    return WindowRun(s.positioners, graph, r, st, request, workers).refine()


def test_the_extend_window_tries_narrow_first_and_back_to_it(monkeypatch):
    """The extend's tries: a "narrow" one (one round, no group widened), the
    patient 2x from its knots; where that leaves collisions, a 1x try with
    widened groups from the narrow try's knots (not the 2x try's), then 2x."""
    from planner.optimise.settings import RefineResult
    from planner.workers import Workers
    s = load_scenario(SCENARIOS / "swap-2.json")
    graph = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, graph), graph)
    k = 40
    crossed = _crossed_schedule(s, graph, goal, k)
    q = crossed.q
    calls = []

    def stuck(pos, graph, q, *a, **kw):     # each try leaves its own knots, still crossed
        calls.append((q, kw))
        out = q.copy()
        out[1:-1] += 1e-3
        clear = clearances(pos, out, graph.pairs)
        return RefineResult(out, False, (2,), 1, float(clear.min()), 0.0, clear)
    monkeypatch.setattr(windows_module, "refine_windows", stuck)
    st = PlanSettings()
    with Workers(1) as workers:
        _window_run(s, graph, crossed, st, st.windows.extend_tries, rest=s.start,
                    workers=workers)
    kws = [kw for _, kw in calls]
    assert [(kw.get("rounds"), kw.get("widen")) for kw in kws] == [(1, 0)] + [(None, None)] * 3
    assert [kw["hasty"] for kw in kws] == [True, False, True, False]
    assert [kw["patient_last"] for kw in kws][2] is False      # hasty throughout
    first = calls[0][0] + np.where(np.arange(k)[:, None, None] % (k - 1) == 0, 0.0, 1e-3)
    assert calls[0][0] is q and kws[0]["clear"] is None
    np.testing.assert_array_equal(calls[1][0], first)          # the 2x from the narrow try
    np.testing.assert_array_equal(calls[2][0], first)          # and the 1x, back to it
    assert not np.array_equal(calls[3][0], first)              # the last from the 1x try


def test_on_large_fields_scheduled_rests_what_refinement_leaves_and_adds_a_tail(monkeypatch):
    """Where no window try gets clear, a field of tail_field_min positioners or
    more keeps the schedule for the rest, rests the colliding positioners on
    their starts and brings them home with a tail (instead of failing the
    strategy); so does ``scheduled-slack`` above whole_field_max."""
    from planner.optimise.settings import RefineResult
    s = load_scenario(SCENARIOS / "swap-2.json")
    graph = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, graph), graph)
    crossed = _crossed_schedule(s, graph, goal)
    monkeypatch.setattr(windows_module, "schedule_tiled", lambda *a, **kw: crossed)
    monkeypatch.setattr(windows_module, "untangle", lambda *a, **kw: crossed)  # none untangled

    tries = []

    def stuck(pos, graph, q, *a, **kw):     # a refinement that gets nothing clear
        tries.append((kw["hasty"], kw.get("patient_last", True)))
        clear = clearances(pos, q, graph.pairs)
        return RefineResult(q, False, (2,), 1, float(clear.min()), 0.0, clear)
    monkeypatch.setattr(windows_module, "refine_windows", stuck)
    tail_at = lambda n: PlanSettings(strategies=("scheduled",),  # noqa: E731
                                     portfolio=PortfolioSettings(tail_field_min=n))
    r = plan(s, tail_at(2))
    assert r.status is PlanStatus.COMPLETE, [a.detail for a in r.attempts]
    detail = next(a for a in r.attempts if a.strategy == "scheduled").detail
    assert "2 positioners left resting" in detail and "tail for 2 positioners" in detail
    assert "2 positioners in collision" in detail
    assert verify(s, r.table).ok
    assert len(tries) == len(WindowSettings().tail_tries) == 2     # not the third
    assert tries == [(True, False), (False, True)]      # the first hasty throughout
    # Below tail_field_min the strategy fails instead (others come after it) ...
    tries.clear()
    assert plan(s, tail_at(3)).status is PlanStatus.NO_PLAN
    assert len(tries) == 1 + len(WindowSettings().tries) == 4      # the quick try first
    assert tries[1:] == [(True, True), (False, True), (False, True)]
    # ... and scheduled-slack rests and adds the tail above whole_field_max.
    r = plan(s, PlanSettings(strategies=("scheduled-slack",), whole_field_max=1))
    detail = next(a for a in r.attempts if a.strategy == "scheduled-slack").detail
    assert r.status is PlanStatus.COMPLETE and "tail for 2 positioners" in detail
    assert plan(s, PlanSettings(strategies=("scheduled-slack",))).status is PlanStatus.NO_PLAN


def _problem(s, st=None):
    graph = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, graph), graph)
    from planner.model.motion import lower_bound_s
    return PlanProblem(s, graph, goal, lower_bound_s(s.positioners, s.start, goal),
                       st or PlanSettings(), Memo())


@pytest.mark.parametrize("name, second", [("moons-batch1-0234", "staged"),
                                          ("moons-batch1-0052", "scheduled"),
                                          ("sdss5-0500", "scheduled")])
def test_large_fields_that_start_unfolded_try_staged_second(name, second):
    order = portfolio_module.strategy_order(_problem(load_scenario(SCENARIOS / f"{name}.json")))
    assert order[:2] == ("direct", second) and sorted(order) == sorted(STRATEGIES)


def test_a_large_unfolded_field_whose_straight_moves_seldom_cross_is_scheduled_first():
    """Random-start DESI, 200 positioners: its straight moves cross in few pairs
    per positioner (under staged_crossings), so ``staged`` keeps its place and
    ``scheduled`` plans it near the bound; a MOONS batch crosses in most."""
    from planner import GenerateSettings, generate
    from planner.pipeline.strategies.direct import straight_crossings
    st = PlanSettings()
    sparse = generate(GenerateSettings(preset="desi", n=200, seed=3, start="random"))
    crowded = load_scenario(SCENARIOS / "moons-batch1-0234.json")
    share, problems = [], []
    for s in (sparse, crowded):
        problem = _problem(s, st)
        problems.append(problem)
        share.append(straight_crossings(problem))
        assert portfolio_module.large_and_unfolded(problem)
    assert share[0] < st.portfolio.staged_crossings < share[1]
    order = portfolio_module.strategy_order
    assert order(problems[0], share[0])[:2] == ("direct", "scheduled")
    assert order(problems[1], share[1])[:2] == ("direct", "staged")
    result = plan(sparse, st)
    assert result.status is PlanStatus.COMPLETE and result.strategy == "scheduled"
    assert result.makespan_s < 1.1 * result.lower_bound_s
    assert "staged" not in [a.strategy for a in result.attempts]


def test_joined_phases_keep_the_acceleration_limits_where_they_meet():
    from planner.pipeline.strategies.tail import joined
    pos = load_scenario(SCENARIOS / "headon-2.json").positioners
    # Two grids at full alpha speed, the second going back: each has zero
    # acceleration at its own knots, but the shared knot reverses at once.
    h = 0.1
    step = pos.vmax[:, 0] * 0.99 * h
    there = np.zeros((11, pos.n, 2))
    there[:, :, 0] = np.arange(11)[:, None] * step[None]
    back = there[::-1].copy()
    times, q = joined(pos, (np.arange(11) * h, there), (np.arange(11) * h, back), 0.995)
    assert np.array_equal(q, np.concatenate([there, back[1:]]))
    v = np.diff(q, axis=0) / np.diff(times)[:, None, None]
    a = np.diff(v, axis=0) / ((times[2:] - times[:-2]) / 2)[:, None, None]
    assert (np.abs(v) <= pos.vmax[None]).all() and (np.abs(a) <= pos.amax[None]).all()
    naive = np.diff(np.diff(q[9:12, :, 0], axis=0), axis=0)[0] / h**2
    assert (np.abs(naive) > pos.amax[:, 0]).all()       # what the plain concatenation had
    h_new = np.diff(times)
    assert np.allclose(h_new[:7], h) and np.allclose(h_new[-7:], h)   # only near the junction


def test_the_schedule_grid_is_fine_enough_for_fast_arms():
    from planner import GenerateSettings, generate
    from planner.model.geometry import DEG
    for preset, expect_default in (("sdss5", True), ("moons", True), ("desi", False)):
        pos = generate(GenerateSettings(preset=preset, n=7, seed=1)).positioners
        dt = windows_module.schedule_dt(pos, 0.1, PortfolioSettings())
        assert (dt == 0.1) == expect_default
        travel = ((pos.l_alpha + pos.l_beta) * pos.vmax[:, 0] + pos.l_beta * pos.vmax[:, 1]) * DEG
        assert np.all(travel * dt <= pos.buffer + 1e-12)   # an arm moves <= its buffer per step


@pytest.mark.parametrize("name,crossed", [("swap-2", True), ("contention-7", False)])
def test_the_overlap_search_agrees_with_every_clearance(name, crossed):
    """Searched chunk by chunk from the middle out, the straight moves overlap
    exactly where the clearances of every knot and midpoint say so."""
    s = load_scenario(SCENARIOS / f"{name}.json")
    g = neighbour_graph(s.positioners, s.fiducials)
    goal, _ = resolve_goals(s, check(s, g), g)
    _, q = synchronous_segment(s.positioners, s.start, goal, TimingSettings())
    chunk = PortfolioSettings().overlap_chunk
    found = straight_overlap(s.positioners, q, g.pairs, chunk)
    assert bool(clearances(s.positioners, q, g.pairs).min() < 0) is crossed is (found is not None)
    if crossed:      # the knot it names is in a chunk where the arms do overlap
        k0 = found[0]
        part = clearances(s.positioners, q[k0:k0 + chunk + 1], g.pairs)
        assert (part < 0).any(axis=0).sum() == found[1] >= 1


def test_which_strategies_a_long_plan_lets_try_after_it():
    """Over short_enough times the bound: on small fields every later strategy; on
    fields up to tail_field_min only the restart with the next seed (up to
    reseed_max) and the slack schedule after ``scheduled``; beyond, none."""
    from types import SimpleNamespace

    from planner.pipeline.polish import Candidate
    st = PlanSettings()
    pf = st.portfolio
    long, short = SimpleNamespace(makespan_s=1.6), SimpleNamespace(makespan_s=1.4)

    def worth(n, table, made_by, name):
        problem = SimpleNamespace(scenario=SimpleNamespace(n=n), settings=st, bound_s=1.0)
        return portfolio_module.worth_more(problem, Candidate(table, None, made_by), name)
    assert worth(100, long, "scheduled", "staged") and not worth(100, short, "scheduled", "staged")
    assert worth(500, long, "scheduled", "scheduled-slack")
    assert not worth(500, long, "scheduled", "staged")
    assert not worth(500, long, "staged", "scheduled-slack")    # (a random-start field)
    assert not worth(500, short, "scheduled", "scheduled-slack")
    assert not worth(pf.tail_field_min, long, "scheduled", "scheduled-slack")
    # the restart with the next seed: after a long `scheduled` plan, up to reseed_max
    assert worth(500, long, "scheduled", "scheduled-reseeded")
    assert worth(500, long, "scheduled-reseeded", "scheduled-slack")
    assert not worth(500, short, "scheduled", "scheduled-reseeded")
    assert not worth(pf.reseed_max + 1, long, "scheduled", "scheduled-reseeded")
    assert worth(100, long, "scheduled", "scheduled-reseeded")


def test_the_reseeded_schedule_starts_afresh_with_the_next_seed(monkeypatch):
    """``scheduled-reseeded`` runs the schedule from scratch (no resume) with seed
    + 1, and leaves the search ``scheduled-slack`` goes on from in the memo."""
    from planner.model.generate import GenerateSettings, generate
    from planner.pipeline.strategies import ScheduledReseeded
    seen = []
    real = windows_module.schedule_tiled
    monkeypatch.setattr(windows_module, "schedule_tiled",
                        lambda *a: seen.append(a[-1].seed) or real(*a))
    s = generate(GenerateSettings(preset="sdss5", n=30, seed=2))
    problem = _problem(s)
    earlier = object()
    problem.memo.schedule = earlier
    outcome = ScheduledReseeded().run(problem)
    assert seen == [PlanSettings().schedule.seed + 1] and outcome.detail.startswith("seed 1: ")
    assert problem.memo.schedule is earlier
    assert outcome.table is not None and verify(s, outcome.table).ok
    # where it ran as scheduled's restart, it is not run again
    again = ScheduledReseeded().run(problem)
    assert again.table is None and again.detail.startswith("ran as the restart")
    assert len(seen) == 1 and again.status.value == "failed"


def test_ends_covered_by_rows_left_on_their_starts_wait_on_their_folds():
    """clear_ends: where a row that stays on its start covers a neighbour's goal,
    the neighbour ends folded instead (and any whose goal that covers, in turn);
    the other goals are kept, and the ends are then clear of each other."""
    from planner.model.generate import GenerateSettings, generate
    from planner.model.geometry import forward_kinematics, pair_clearance
    s = generate(GenerateSettings(preset="moons", n=200, seed=1, start="random"))
    pos = s.positioners
    g = neighbour_graph(pos, s.fiducials)
    goal, _ = resolve_goals(s, check(s, g), g)
    fold = staged_module.folded_pose(s, PortfolioSettings().tuck)

    def overlaps(q):
        elbow, tip = forward_kinematics(pos, q)
        return g.pairs[pair_clearance(pos, elbow, tip, g.pairs) < 0]
    covering = []
    for i in range(pos.n):      # rows whose start covers a neighbour's goal
        q = goal.copy()
        q[i] = s.start[i]
        at_fold = fold.copy()   # (and is clear of the folds, as where a retract ends)
        at_fold[i] = s.start[i]
        if len(overlaps(q)) and not len(overlaps(at_fold)):
            covering.append(i)
    assert len(covering) >= 2
    fixed = np.array(covering[:2])
    held = goal.copy()
    held[fixed] = s.start[fixed]
    from planner.pipeline.goals import clear_ends
    ends, waiting = clear_ends(pos, g, held, fold, fixed)
    assert len(waiting) and not np.isin(waiting, fixed).any()
    assert not len(overlaps(ends))
    np.testing.assert_array_equal(ends[waiting], fold[waiting])
    others = np.setdiff1d(np.arange(pos.n), waiting)
    np.testing.assert_array_equal(ends[others], held[others])


@pytest.mark.parametrize("quick_s, slow_s, kept, pairs", [
    (3.95, None, "quick", 2), (4.5, 4.2, "tries", 2), (4.5, 4.8, "quick", 2),
    (4.2, 4.0, "tries", 2), (None, 4.2, "tries", 0)])
def test_the_quick_window_try_is_kept_when_it_retimes_short(monkeypatch, quick_s, slow_s,
                                                            kept, pairs):
    """Where the schedule leaves at most quick_pairs pairs, the quick 2x try from
    the schedule comes first and is kept, without the tries, if it retimes within
    quick_slack of the schedule's makespan; else the tries run and the shorter
    plan wins, the first of them narrow (one round, no group widened) where the
    quick try retimed within quick_fair. With more pairs, only the tries run."""
    from planner.optimise.settings import RefineResult
    from planner.search.settings import ScheduleResult
    s = load_scenario(SCENARIOS / "swap-2.json")
    graph = neighbour_graph(s.positioners, s.fiducials)
    k = 40
    q = np.repeat(s.start[None], k, axis=0)
    r = ScheduleResult(False, np.arange(k) * 0.1, q, np.zeros(2, dtype=np.int64), 1.2, 0,
                       graph.pairs)      # makespan 3.9 s, one pair left
    steps, narrow, makespans = [], [], [m for m in (quick_s, slow_s) if m is not None]

    def refined(pos, graph, q, *a, **kw):   # every try gets clear
        steps.append(round(float(kw["step_max"].max() / (pos.vmax.max() * 0.995 * 0.1)), 6))
        narrow.append(kw.get("rounds") == 1 and kw.get("widen") == 0)
        return RefineResult(q, True, (2,), 1, 1.0, 0.0,
                            np.ones((2 * len(q) - 1, len(graph.pairs))))

    def retimed(pos, graph, q, *a):
        return np.linspace(0.0, makespans.pop(0), len(q)), q, ""
    monkeypatch.setattr(windows_module, "refine_windows", refined)
    monkeypatch.setattr(windows_module, "retimed", retimed)
    win = WindowSettings(quick_pairs=max(pairs - 1, 0))   # (the schedule left 1 pair)
    st = PlanSettings(windows=win)
    grid, detail, resting = _window_run(s, graph, r, st, win.tries, quick=True)
    quick_only = quick_s is not None and quick_s <= win.quick_slack * 3.9
    assert steps == ([win.quick_factor] if quick_only else [1.0] if quick_s is None
                     else [win.quick_factor, 1.0])
    fair = quick_s is not None and quick_s <= win.quick_fair * 3.9
    assert narrow[1:] == ([fair] if len(steps) == 2 else [])
    assert grid[0][-1] == pytest.approx(quick_s if kept == "quick" else slow_s)
    assert ("the quick try kept" in detail) == (kept == "quick" and len(steps) == 2)


@pytest.mark.parametrize("restart_clear", [True, False])
def test_a_failed_first_window_try_restarts_before_the_other_tries(monkeypatch, restart_clear):
    """With a ``restart``: where the first window try leaves collisions, the restart
    runs before the other tries, and its grid, where it has one, is the answer;
    where it has none, the other tries follow (and the restart runs once)."""
    from types import SimpleNamespace

    from planner.model.generate import GenerateSettings, generate
    from planner.optimise.settings import RefineResult
    from planner.workers import Workers
    s = generate(GenerateSettings(preset="sdss5", n=30, seed=2))
    g = neighbour_graph(s.positioners, s.fiducials)
    q = np.repeat(s.start[None], 5, axis=0)
    clear = np.ones((9, len(g.pairs)))
    clear[4, 0] = -1.0                                   # one pair in collision, always
    calls = []
    monkeypatch.setattr(windows_module, "refine_windows", lambda *a, **k: calls.append("try")
                        or RefineResult(q, False, (2,), 3, -1.0, 0.0, clear))
    grid = (np.arange(5.0), q)

    def restart():
        calls.append("restart")
        return (grid if restart_clear else None), "seed 1: a restart"
    r = SimpleNamespace(q=q, times=np.arange(5.0) * 0.1, conflicts=g.pairs[:1])
    st = PlanSettings()
    with Workers(1) as workers:
        out, detail, resting = _window_run(s, g, r, st, st.windows.tries, restart=restart,
                                           workers=workers)
    assert "; restart: seed 1: a restart" in detail and not len(resting)
    if restart_clear:
        assert calls == ["try", "restart"] and out is grid
    else:
        assert calls == ["try", "restart"] + ["try"] * (len(st.windows.tries) - 1)
        assert out is None


def test_window_tries_must_start_from_the_schedule():
    from planner import SettingsError
    from planner.pipeline.settings import Patience, Source
    with pytest.raises(SettingsError):
        WindowSettings(tries=(WindowTry(1.0, Source.LAST_TRY, Patience.HASTY),))
    with pytest.raises(SettingsError):
        PortfolioSettings(min_knots=500)


def test_report_carries_the_precheck_and_every_stage_in_order():
    from planner import load_scenario, plan
    scenario = load_scenario(SCENARIOS / "headon-2.json")
    result = plan(scenario)
    report = result.report(scenario)
    pre = report["precheck"]
    assert set(pre) >= {"predicted_complete", "flagged", "neighbourhoods", "seconds"}
    assert pre["seconds"] >= 0 and set(pre["flagged"]) <= set(scenario.positioners.ids.tolist())
    assert pre["predicted_complete"] == (pre["neighbourhoods"] == 0)
    names = [s["name"] for s in report["stages"]]
    assert names[:3] == ["check", "precheck", "lower_bound"]
    assert names[3:] == [a["strategy"] for a in report["attempts"]]
    last = report["stages"][-1]
    assert last["makespan_after_s"] == pytest.approx(report["makespan_s"], abs=1e-6)
    off = plan(scenario, PlanSettings(precheck=False)).report(scenario)
    assert off["precheck"] is None and "precheck" not in [s["name"] for s in off["stages"]]


def test_each_stage_is_logged_as_soon_as_it_ends(caplog):
    """`plan -v` shows each stage when the next begins, not all at the end: by the time
    the polishing begins, the strategy that made the table has been logged, and the
    log holds the report's stages in the same order."""
    from planner import load_scenario, plan
    scenario = load_scenario(SCENARIOS / "swap-2.json")
    seen: dict[str, list[str]] = {}

    def logged() -> list[str]:
        return [r.getMessage().split()[1] for r in caplog.records
                if r.getMessage().startswith("stage ")]

    with caplog.at_level(logging.INFO, logger="planner.pipeline.plan"):
        result = plan(scenario, on_stage=lambda name: seen.setdefault(name, logged()))
    assert "scheduled" in seen["warp"] and "warp" not in seen["warp"]
    assert seen["check"] == []
    assert logged() == [s.name for s in result.stages]
