"""A plan is a function of the scenario, the settings and the seed: the same bytes of
``commands.csv`` with 1, 2 or 4 worker processes, and from run to run."""
from __future__ import annotations

from dataclasses import replace

import pytest
from conftest import SCENARIOS

from planner import GenerateSettings, PlanSettings, generate, load_scenario, plan, write_commands


def _table_bytes(scenario, workers: int, tmp_path, **settings) -> bytes:
    st = PlanSettings(**settings)
    st = replace(st, schedule=replace(st.schedule, workers=workers))
    result = plan(scenario, st)
    assert result.table is not None, [a.detail for a in result.attempts]
    path = tmp_path / f"commands-{workers}.csv"
    write_commands(result.table, path)
    return path.read_bytes()


FIELDS = {
    "swap-2": lambda: load_scenario(SCENARIOS / "swap-2.json"),
    "moons-0100": lambda: load_scenario(SCENARIOS / "moons-0100.json"),
    "sdss5-120-s2": lambda: generate(GenerateSettings(preset="sdss5", n=120, seed=2)),
    "nextgen-120-s1": lambda: generate(GenerateSettings(preset="nextgen", n=120, seed=1)),
    "pfs-300-s2-random": lambda: generate(GenerateSettings(preset="pfs", n=300, seed=2,
                                                           start="random")),
}


@pytest.mark.parametrize("name", list(FIELDS))
def test_the_plan_does_not_depend_on_the_worker_count(name, tmp_path):
    scenario = FIELDS[name]()
    one, two = (_table_bytes(scenario, w, tmp_path) for w in (1, 2))
    assert one == two


@pytest.mark.slow
def test_staged_plans_the_same_on_one_and_three_workers(tmp_path):
    """``staged`` runs its retract beside its extend where there are workers, one
    after the other where there are none: the same plan either way."""
    scenario = generate(GenerateSettings(preset="moons", n=20, seed=2, start="random"))
    tables = {w: _table_bytes(scenario, w, tmp_path, strategies=("staged",)) for w in (1, 3)}
    assert tables[1] == tables[3]


def test_the_same_plan_from_run_to_run(tmp_path):
    scenario = FIELDS["moons-0100"]()
    assert _table_bytes(scenario, 2, tmp_path) == _table_bytes(scenario, 2, tmp_path)
