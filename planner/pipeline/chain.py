"""A night planned move to move: the next field starts where the last plan ended
(``plan NEXT --from PLAN_DIR``), and the way back to the fold (``plan S --to fold``)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..io.export import CommandTable
from ..model.errors import ScenarioError
from ..model.geometry import RANGE_TOL_DEG, forward_kinematics
from ..model.scenario import Scenario, Targets


def starting_from(scenario: Scenario, table: CommandTable, where: str) -> Scenario:
    """``scenario`` with every positioner starting at its last knot in ``table`` (a
    previous plan, read from ``where``); the table must hold exactly the scenario's
    positioners, each ending within its joint ranges."""
    pos = scenario.positioners
    have = {int(pid): k for k, pid in enumerate(table.ids)}
    missing = [int(pid) for pid in pos.ids if int(pid) not in have]
    if missing:
        raise ScenarioError(f"the previous plan has no knots for positioner {missing[0]} "
                            f"({len(missing)} missing)", file=where,
                            positioner_id=missing[0])
    extra = sorted(set(have) - {int(pid) for pid in pos.ids})
    if extra:
        raise ScenarioError(f"the previous plan moves positioner {extra[0]}, which the "
                            f"scenario {scenario.name!r} does not have", file=where,
                            positioner_id=extra[0])
    last = table.q_deg[table.offsets[1:] - 1]
    start = last[[have[int(pid)] for pid in pos.ids]]
    rng = pos.joint_range
    out = (start < rng[:, :, 0] - RANGE_TOL_DEG) | (start > rng[:, :, 1] + RANGE_TOL_DEG)
    for i in np.flatnonzero(out.any(axis=1)):
        raise ScenarioError(f"ends at ({start[i, 0]:g}, {start[i, 1]:g}) deg, outside the "
                            "scenario's joint ranges", file=where,
                            positioner_id=int(pos.ids[i]))
    return replace(scenario, start=np.clip(start, rng[:, :, 0], rng[:, :, 1]))


def fold_poses(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The movable rows (M,) and their fold poses (M, 2) deg: beta at ``fold_beta``;
    alpha at ``fold_alpha``, or held at its start where the model parks at any alpha."""
    pos = scenario.positioners
    rows = np.flatnonzero(~pos.disabled)
    fold = scenario.start[rows].copy()
    fold[:, 1] = pos.fold_beta[rows]
    parks = ~np.isnan(pos.fold_alpha[rows])
    fold[parks, 0] = pos.fold_alpha[rows][parks]
    return rows, fold


def to_fold(scenario: Scenario) -> Scenario:
    """``scenario`` with every movable positioner's target its fold pose
    (:func:`fold_poses`), given as an explicit pose; disabled positioners keep none."""
    pos = scenario.positioners
    rows, fold = fold_poses(scenario)
    _, tip = forward_kinematics(pos.subset(rows), fold)
    targets = Targets(index=rows, xy=tip, priority=np.ones(len(rows)), pose=fold)
    return replace(scenario, targets=targets, name=f"{scenario.name}-to-fold")
