"""The export fed through the SDSS-V controller's own trajectory code, where it can be
installed: ``pip install 'sdss-jaeger==1.11.1'`` on Python 3.10 (its dependency
``sdss-kaiju`` builds from source; the two headers its build downloads ship in the
source package). Skipped, with that reason, elsewhere."""
from __future__ import annotations

import pytest
from conftest import SCENARIOS

from planner.cli import main


def test_jaeger_loads_our_trajectory(tmp_path):
    trajectory = pytest.importorskip(
        "jaeger.trajectory", reason="jaeger (sdss-jaeger 1.11.1, Python 3.10) is not "
        "installed; see this module's docstring")
    ids = tmp_path / "robots.csv"
    ids.write_text("0,1\n1,2\n")
    out = tmp_path / "plan"
    assert main(["plan", str(SCENARIOS / "swap-2.json"), "--out", str(out), "--format",
                 "jaeger", "--id-map", str(ids), "-q"]) == 0
    # jaeger reads a non-.json path as YAML and looks robots up by int id
    traj = trajectory.Trajectory(None, str(out / "trajectory.yaml"))
    assert sorted(traj.trajectories) == [1, 2]
