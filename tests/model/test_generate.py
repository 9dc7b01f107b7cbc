"""The scenario generator: deterministic, hexagonal, collision-free, feasible."""
from __future__ import annotations

import numpy as np
import pytest

from planner import SettingsError, check, generate, load_scenario, write_scenario
from planner.io.scenario_file import scenario_to_json
from planner.model.generate import PRESETS, GenerateSettings, hex_layout


def test_hex_layout_is_a_round_hexagonal_patch():
    xy = hex_layout(19, 10.0)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(d.min(axis=1), 10.0, atol=1e-6)  # nearest neighbour = pitch
    assert np.all(np.linalg.norm(xy, axis=1) <= 20.0 + 1e-9)  # 1 + 6 + 12 = two rings
    assert len(np.unique(np.round(xy, 6), axis=0)) == 19


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize("start", ["folded", "random"])
def test_generated_fields_are_feasible(preset, start):
    s = generate(GenerateSettings(preset=preset, n=120, seed=7, start=start, fill=0.8))
    assert s.n == 120 and s.targets.m == 96
    assert check(s).feasible


def test_same_seed_same_field_other_seed_other_field():
    a = generate(GenerateSettings(preset="moons", n=60, seed=3, start="random"))
    b = generate(GenerateSettings(preset="moons", n=60, seed=3, start="random"))
    c = generate(GenerateSettings(preset="moons", n=60, seed=4, start="random"))
    assert scenario_to_json(a) == scenario_to_json(b)
    assert scenario_to_json(a) != scenario_to_json(c)


def test_written_field_reloads_feasible(tmp_path):
    s = generate(GenerateSettings(preset="sdss5", n=200, seed=2, start="random"))
    write_scenario(s, tmp_path / "f.json")
    assert check(load_scenario(tmp_path / "f.json")).feasible


@pytest.mark.parametrize("kwargs,name", [({"preset": "lamost"}, "preset"), ({"n": 0}, "n"),
                                         ({"fill": 1.5}, "fill"), ({"start": "up"}, "start")])
def test_bad_settings(kwargs, name):
    base = {"preset": "moons", "n": 10}
    with pytest.raises(SettingsError) as err:
        GenerateSettings(**{**base, **kwargs})
    assert err.value.name == name
