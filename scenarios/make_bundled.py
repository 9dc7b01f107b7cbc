"""Regenerate the bundled scenarios: ``python scenarios/make_bundled.py``.

- The paper's two test batches on the MOONS geometry (random collision-free
  starts, a random feasible target for every positioner, fixed seeds).
- An SDSS-V field of 500 positioners (folded start, 90 % of robots assigned).
- A MOONS field of 100 positioners from the folded start (the Quickstart's).
- Hand-made hard cases: two positioners that must swap sides, two that meet
  head-on, and the paper's 7-positioner maximum-contention neighbourhood (Fig. 6).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from planner.feasibility.check import check
from planner.io.scenario_file import write_scenario
from planner.model.generate import PRESETS, GenerateSettings, generate, positioners_for
from planner.model.geometry import inverse_kinematics
from planner.model.scenario import Fiducials, FieldParameters, Scenario, Targets

HERE = Path(__file__).resolve().parent
BATCHES = {1: (52, 106, 234, 449, 730, 980), 2: (54, 114, 250, 481, 773, 1006)}
#: The paper raised lambda3 to 0.04 on the two largest fields of each batch.
PAPER_LAMBDA3 = {730: 0.04, 980: 0.04, 773: 0.04, 1006: 0.04}


def paper_batch(batch: int, n: int) -> Scenario:
    s = generate(GenerateSettings(preset="moons", n=n, seed=1000 * batch + n, start="random",
                                  name=f"moons-batch{batch}-{n:04d}"))
    params = FieldParameters(lambda1=1.0, lambda2=0.05, lambda3=PAPER_LAMBDA3.get(n, 0.03))
    notes = s.notes + f"; the paper's test batch {batch}, {n} positioners"
    return Scenario(**{**s.__dict__, "parameters": params, "notes": notes})


def hand_made(name: str, base: np.ndarray, start: np.ndarray, target_xy: np.ndarray,
              notes: str) -> Scenario:
    preset = PRESETS["moons"]
    pos = positioners_for(preset, np.asarray(base, float))
    n = pos.n
    return Scenario(name=name, robot=preset.robot, positioners=pos,
                    start=np.asarray(start, float),
                    targets=Targets(index=np.arange(n), xy=np.round(target_xy, 6),
                                    priority=np.ones(n), pose=np.full((n, 2), np.nan)),
                    fiducials=Fiducials(np.empty((0, 2)), np.empty(0)),
                    parameters=FieldParameters(), notes=notes)


def swap_case() -> Scenario:
    """Two MOONS positioners 25 mm apart; each tip starts where the other's target is
    (in the shared patrol zone, one above the axis, one below), so the arms must pass."""
    base = np.array([[0.0, 0.0], [25.0, 0.0]])
    pos = positioners_for(PRESETS["moons"], base)
    up, down = np.array([12.5, 9.0]), np.array([12.5, -9.0])
    start = _ik(pos, np.array([up, down]))
    return hand_made("swap-2", base, start, np.array([down, up]),
                     "two positioners that must swap sides of their shared patrol zone")


def contention_case() -> Scenario:
    """The paper's Fig. 6: a centre positioner 0 and its six neighbours; 0, 1, 2 have
    targets around their common triple point; pairs (3, 4) and (5, 6) have targets
    around their shared edge. Starts folded."""
    pitch = PRESETS["moons"].pitch
    ang = np.radians(np.arange(6) * 60.0)
    base = np.vstack([[0.0, 0.0], pitch * np.column_stack([np.cos(ang), np.sin(ang)])])
    targets = np.empty((7, 2))
    # Tips sit this far (mm) from the contention point towards their own base:
    # 6.2 mm apart in the triple, 6.0 mm in the pairs (buffers need 5.0 mm).
    for group, offset in (((0, 1, 2), 3.6), ((3, 4), 3.0), ((5, 6), 3.0)):
        centre = base[list(group)].mean(axis=0)
        for k in group:
            u = base[k] - centre
            targets[k] = centre + offset * u / np.linalg.norm(u)
    start = np.column_stack([np.zeros(7), np.full(7, 180.0)])
    return hand_made("contention-7", base, start, targets,
                     "the paper's Fig. 6 maximum-contention neighbourhood")


def headon_case() -> Scenario:
    """Two MOONS positioners whose tips start facing each other between their bases
    and must pass each other head-on: plain APF deadlocks, the priority layer
    (one yields) resolves it. Picked from a 0.5 mm grid of such configurations
    (analysis/headon_study.py): of 144, 46 converge under plain APF, 4 need and
    are resolved by the priority layer (this one and its grid neighbour among
    them), 94 interlock and defeat both."""
    base = np.array([[0.0, 0.0], [25.0, 0.0]])
    pos = positioners_for(PRESETS["moons"], base)
    gap, y0, depth, ty = 7.0, 1.0, 7.0, -3.0  # mm
    start_xy = np.array([[12.5 - gap / 2, y0], [12.5 + gap / 2, -y0]])
    target_xy = np.array([[12.5 + gap / 2 + depth, ty], [12.5 - gap / 2 - depth, -ty]])
    return hand_made("headon-2", base, _ik(pos, start_xy), target_xy,
                     "two positioners that meet head-on between their bases")


def _ik(pos, xy: np.ndarray) -> np.ndarray:
    ik = inverse_kinematics(pos, xy)
    return np.round(ik.q[np.arange(pos.n), np.argmax(ik.allowed, axis=1)], 6)


def main() -> int:
    scenarios = [paper_batch(b, n) for b, sizes in BATCHES.items() for n in sizes]
    scenarios.append(generate(GenerateSettings(preset="sdss5", n=500, seed=5, fill=0.9,
                                               name="sdss5-0500")))
    scenarios.append(generate(GenerateSettings(preset="moons", n=100, seed=1,
                                               name="moons-0100")))
    scenarios += [swap_case(), headon_case(), contention_case()]
    for s in scenarios:
        result = check(s)
        if not result.feasible:
            print(f"{s.name}: generated scenario is infeasible: {result.problems[:3]}")
            return 1
        write_scenario(s, HERE / f"{s.name}.json")
        print(f"{s.name}: {s.n} positioners, {s.targets.m} targets")
    return 0


if __name__ == "__main__":
    sys.exit(main())
