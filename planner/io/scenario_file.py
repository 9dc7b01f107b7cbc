"""Scenario files (``fiberpos-scenario/1``): load, validate, write.

Everything a scenario says is validated here, once, at the boundary; the rest of
the planner trusts the frozen dataclasses of :mod:`planner.model.scenario`. Units:
mm, deg, s. ``docs/formats.md`` describes the format.
"""
from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..model.errors import ScenarioError
from ..model.scenario import (
    FORMAT,
    RANGE_LIMIT_DEG,
    RANGE_TOL_DEG,
    ROBOT_FOLD_KEYS,
    ROBOT_KEYS,
    ROBOT_POSITIVE_KEYS,
    ROBOT_RANGE_KEYS,
    TARGET_POSE_TOL_MM,
    Fiducials,
    FieldParameters,
    Positioners,
    RobotModel,
    Scenario,
    Targets,
    default_fold_beta,
)
from .atomic import atomic_write_text

log = logging.getLogger(__name__)

_TOP_KEYS = {"format", "name", "robot", "positioners", "targets", "fiducials", "notes",
             "parameters"}
_POSITIONER_KEYS = {"id", "x", "y", "alpha0", "beta0", "alpha_offset", "disabled",
                    *ROBOT_KEYS}
_TARGET_KEYS = {"positioner", "x", "y", "priority", "alpha", "beta"}
_FIDUCIAL_KEYS = {"x", "y", "radius"}
_PARAMETER_KEYS = {"lambda1", "lambda2", "lambda3", "D", "d"}

# --------------------------------------------------------------------------- reading


class _Reader:
    """Typed access to parsed JSON that raises :class:`ScenarioError` with the path."""

    def __init__(self, file: str | None) -> None:
        self.file = file

    def fail(self, path: str, reason: str, pid: int | None = None) -> ScenarioError:
        return ScenarioError(reason, file=self.file, path=path, positioner_id=pid)

    def obj(self, value: Any, path: str, pid: int | None = None) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(path, f"expected an object, got {_kind(value)}", pid)
        return value

    def array(self, value: Any, path: str) -> list[Any]:
        if not isinstance(value, list):
            raise self.fail(path, f"expected an array, got {_kind(value)}")
        return value

    def number(self, obj: dict[str, Any], key: str, path: str, pid: int | None = None,
               *, default: float | None = None, positive: bool = False,
               nonnegative: bool = False) -> float:
        p = f"{path}.{key}" if path else key
        if key not in obj:
            if default is not None:
                return default
            raise self.fail(p, "missing required field", pid)
        value = obj[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(p, f"expected a number, got {_kind(value)}", pid)
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(p, f"must be finite, got {value}", pid)
        if positive and value <= 0:
            raise self.fail(p, f"must be > 0, got {value:g}", pid)
        if nonnegative and value < 0:
            raise self.fail(p, f"must be >= 0, got {value:g}", pid)
        return value

    def integer(self, obj: dict[str, Any], key: str, path: str) -> int:
        p = f"{path}.{key}"
        if key not in obj:
            raise self.fail(p, "missing required field")
        value = obj[key]
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(p, f"expected an integer, got {_kind(value)}")
        return value

    def boolean(self, obj: dict[str, Any], key: str, path: str, pid: int | None = None,
                *, default: bool = False) -> bool:
        if key not in obj:
            return default
        value = obj[key]
        if not isinstance(value, bool):
            raise self.fail(f"{path}.{key}", f"expected true or false, got {_kind(value)}", pid)
        return value

    def joint_range(self, obj: dict[str, Any], key: str, path: str,
                    pid: int | None = None) -> tuple[float, float]:
        p = f"{path}.{key}" if path else key
        value = obj[key]
        if (not isinstance(value, list) or len(value) != 2
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
            raise self.fail(p, f"expected [min, max] in degrees, got {value!r}", pid)
        lo, hi = float(value[0]), float(value[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise self.fail(p, f"must be finite, got {value!r}", pid)
        if lo >= hi:
            raise self.fail(p, f"range is inverted or empty: [{lo:g}, {hi:g}]", pid)
        if lo < -RANGE_LIMIT_DEG or hi > RANGE_LIMIT_DEG:
            raise self.fail(p, f"[{lo:g}, {hi:g}] lies outside [-360, 360] deg", pid)
        return lo, hi

    def robot_value(self, obj: dict[str, Any], key: str, path: str,
                    pid: int | None = None) -> Any:
        if key in ROBOT_RANGE_KEYS:
            return self.joint_range(obj, key, path, pid)
        if key in ROBOT_FOLD_KEYS:
            return self.number(obj, key, path, pid)
        return self.number(obj, key, path, pid, positive=True)


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    return {bool: "a boolean", str: "a string", list: "an array", dict: "an object",
            int: "an integer", float: "a number"}.get(type(value), type(value).__name__)


def _warn_unknown(obj: dict[str, Any], known: set[str], path: str, file: str | None) -> None:
    extra = sorted(set(obj) - known)
    if extra:
        log.warning("%s: %s: ignoring unknown keys %s", file or "<scenario>", path or "top level",
                    ", ".join(extra))


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a valid JSON number")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file. Raises :class:`ScenarioError`."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read file: {exc.strerror or exc}", file=file) from exc
    return scenario_from_text(text, file=file)


def scenario_from_text(text: str, *, file: str | None = None) -> Scenario:
    """Parse and validate a scenario document's text (``file`` names it in messages).
    Raises :class:`ScenarioError`."""
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except (json.JSONDecodeError, ValueError) as exc:
        raise ScenarioError(f"malformed JSON: {exc}", file=file) from exc
    return scenario_from_json(data, file=file)


def scenario_from_json(data: Any, *, file: str | None = None) -> Scenario:
    """Validate parsed JSON (a dict) into a :class:`Scenario`."""
    r = _Reader(file)
    top = r.obj(data, "top level")
    _warn_unknown(top, _TOP_KEYS, "", file)
    if top.get("format") != FORMAT:
        raise r.fail("format", f"expected {FORMAT!r}, got {top.get('format')!r}")
    name = top.get("name", Path(file).stem if file else "scenario")
    if not isinstance(name, str) or not name:
        raise r.fail("name", f"expected a non-empty string, got {_kind(name)}")
    notes = top.get("notes", "")
    robot = _read_robot(r, top)
    positioners, start = _read_positioners(r, top, robot)
    targets = _read_targets(r, top, positioners)
    fiducials = _read_fiducials(r, top)
    parameters = _read_parameters(r, top)
    return Scenario(name=name, robot=robot, positioners=positioners, start=start,
                    targets=targets, fiducials=fiducials, parameters=parameters,
                    notes=notes if isinstance(notes, str) else "", source=file)


def _read_robot(r: _Reader, top: dict[str, Any]) -> RobotModel:
    if "robot" not in top:
        raise r.fail("robot", "missing required field")
    obj = r.obj(top["robot"], "robot")
    _warn_unknown(obj, set(ROBOT_KEYS), "robot", r.file)
    values: dict[str, Any] = {k: r.number(obj, k, "robot", positive=True)
                              for k in ROBOT_POSITIVE_KEYS}
    for k in ROBOT_RANGE_KEYS:
        values[k] = r.joint_range(obj, k, "robot") if k in obj else getattr(RobotModel, k)
    for k in ROBOT_FOLD_KEYS:
        values[k] = r.number(obj, k, "robot") if k in obj else None
    return RobotModel(**values)


def _read_positioners(r: _Reader, top: dict[str, Any],
                      robot: RobotModel) -> tuple[Positioners, np.ndarray]:
    if "positioners" not in top:
        raise r.fail("positioners", "missing required field")
    items = r.array(top["positioners"], "positioners")
    if not items:
        raise r.fail("positioners", "must list at least one positioner")
    n = len(items)
    ids = np.empty(n, dtype=np.int64)
    xy = np.empty((n, 2))
    start = np.empty((n, 2))
    offset = np.empty(n)
    disabled = np.zeros(n, dtype=bool)
    per_key = {k: [getattr(robot, k)] * n for k in ROBOT_KEYS}
    seen: dict[int, int] = {}
    for i, item in enumerate(items):
        path = f"positioners[{i}]"
        obj = r.obj(item, path)
        pid = r.integer(obj, "id", path)
        if pid in seen:
            raise r.fail(f"{path}.id", f"duplicate id (also positioners[{seen[pid]}])", pid)
        seen[pid] = i
        _warn_unknown(obj, _POSITIONER_KEYS, path, r.file)
        ids[i] = pid
        xy[i] = r.number(obj, "x", path, pid), r.number(obj, "y", path, pid)
        start[i] = r.number(obj, "alpha0", path, pid), r.number(obj, "beta0", path, pid)
        offset[i] = r.number(obj, "alpha_offset", path, pid, default=0.0)
        disabled[i] = r.boolean(obj, "disabled", path, pid)
        for k in ROBOT_KEYS:
            if k in obj:
                per_key[k][i] = r.robot_value(obj, k, path, pid)
    arr = {k: np.asarray([np.nan if x is None else x for x in v] if k in ROBOT_FOLD_KEYS
                         else v, dtype=float) for k, v in per_key.items()}
    fold_beta = np.where(np.isnan(arr["fold_beta"]), default_fold_beta(arr["beta_range"]),
                         arr["fold_beta"])
    pos = Positioners(
        ids=ids, base=xy, alpha_offset=offset, l_alpha=arr["l_alpha"], l_beta=arr["l_beta"],
        buffer=arr["collision_buffer"], alpha_range=arr["alpha_range"],
        beta_range=arr["beta_range"],
        vmax=np.stack([arr["alpha_vmax"], arr["beta_vmax"]], axis=1),
        amax=np.stack([arr["alpha_amax"], arr["beta_amax"]], axis=1),
        jmax=np.stack([arr["alpha_jmax"], arr["beta_jmax"]], axis=1),
        fold_beta=fold_beta, fold_alpha=arr["fold_alpha"], disabled=disabled,
    )
    _check_start_in_range(r, pos, start)
    _check_fold_in_range(r, pos)
    return pos, start


def _check_fold_in_range(r: _Reader, pos: Positioners) -> None:
    for j, (key, value, rng) in enumerate((("fold_alpha", pos.fold_alpha, pos.alpha_range),
                                           ("fold_beta", pos.fold_beta, pos.beta_range))):
        bad = np.flatnonzero(~np.isnan(value) & ((value < rng[:, 0] - RANGE_TOL_DEG)
                                                 | (value > rng[:, 1] + RANGE_TOL_DEG)))
        if bad.size:
            i = int(bad[0])
            joint = ("alpha_range", "beta_range")[j]
            raise r.fail(f"positioners[{i}].{key}", f"{value[i]:g} lies outside its {joint} "
                         f"[{rng[i, 0]:g}, {rng[i, 1]:g}]", int(pos.ids[i]))


def _check_start_in_range(r: _Reader, pos: Positioners, start: np.ndarray) -> None:
    for j, (joint, rng) in enumerate((("alpha0", pos.alpha_range), ("beta0", pos.beta_range))):
        bad = np.flatnonzero((start[:, j] < rng[:, 0] - RANGE_TOL_DEG)
                             | (start[:, j] > rng[:, 1] + RANGE_TOL_DEG))
        if bad.size:
            i = int(bad[0])
            name = "alpha_range" if j == 0 else "beta_range"
            raise r.fail(f"positioners[{i}].{joint}",
                         f"start {start[i, j]:g} deg is outside {name} "
                         f"[{rng[i, 0]:g}, {rng[i, 1]:g}]", int(pos.ids[i]))


def _read_targets(r: _Reader, top: dict[str, Any], pos: Positioners) -> Targets:
    items = r.array(top.get("targets", []), "targets")
    row_of = {int(pid): i for i, pid in enumerate(pos.ids)}
    m = len(items)
    index = np.empty(m, dtype=np.int64)
    xy = np.empty((m, 2))
    priority = np.empty(m)
    pose = np.full((m, 2), np.nan)
    owner: dict[int, int] = {}
    for k, item in enumerate(items):
        path = f"targets[{k}]"
        obj = r.obj(item, path)
        pid = r.integer(obj, "positioner", path)
        if pid not in row_of:
            raise r.fail(f"{path}.positioner", "no positioner has this id", pid)
        if pid in owner:
            raise r.fail(f"{path}.positioner",
                         f"positioner already has a target (targets[{owner[pid]}])", pid)
        owner[pid] = k
        _warn_unknown(obj, _TARGET_KEYS, path, r.file)
        index[k] = row_of[pid]
        xy[k] = r.number(obj, "x", path, pid), r.number(obj, "y", path, pid)
        priority[k] = r.number(obj, "priority", path, pid, default=1.0, nonnegative=True)
        if ("alpha" in obj) != ("beta" in obj):
            missing = "beta" if "alpha" in obj else "alpha"
            raise r.fail(f"{path}.{missing}", "alpha and beta must be given together", pid)
        if "alpha" in obj:
            pose[k] = r.number(obj, "alpha", path, pid), r.number(obj, "beta", path, pid)
    targets = Targets(index=index, xy=xy, priority=priority, pose=pose)
    _check_target_poses(r, pos, targets)
    return targets


def _check_target_poses(r: _Reader, pos: Positioners, targets: Targets) -> None:
    from ..model.geometry import forward_kinematics

    given = np.flatnonzero(~np.isnan(targets.pose[:, 0]))
    if not given.size:
        return
    rows = targets.index[given]
    _, tip = forward_kinematics(pos.subset(rows), targets.pose[given])
    err = np.linalg.norm(tip - targets.xy[given], axis=1)
    bad = np.flatnonzero(err > TARGET_POSE_TOL_MM)
    if bad.size:
        k = int(given[bad[0]])
        raise r.fail(f"targets[{k}].alpha", f"pose ({targets.pose[k, 0]:g}, "
                     f"{targets.pose[k, 1]:g}) deg puts the tip {err[bad[0]]:.4f} mm from "
                     f"(x, y); it must be within {TARGET_POSE_TOL_MM} mm",
                     int(pos.ids[targets.index[k]]))


def _read_fiducials(r: _Reader, top: dict[str, Any]) -> Fiducials:
    items = r.array(top.get("fiducials", []), "fiducials")
    xy = np.empty((len(items), 2))
    radius = np.empty(len(items))
    for k, item in enumerate(items):
        path = f"fiducials[{k}]"
        obj = r.obj(item, path)
        _warn_unknown(obj, _FIDUCIAL_KEYS, path, r.file)
        xy[k] = r.number(obj, "x", path), r.number(obj, "y", path)
        radius[k] = r.number(obj, "radius", path, nonnegative=True)
    return Fiducials(xy=xy, radius=radius)


def _read_parameters(r: _Reader, top: dict[str, Any]) -> FieldParameters:
    if top.get("parameters") is None:
        return FieldParameters()
    obj = r.obj(top["parameters"], "parameters")
    _warn_unknown(obj, _PARAMETER_KEYS, "parameters", r.file)
    base = FieldParameters()
    lam1 = r.number(obj, "lambda1", "parameters", default=base.lambda1, positive=True)
    lam2 = r.number(obj, "lambda2", "parameters", default=base.lambda2, nonnegative=True)
    lam3 = r.number(obj, "lambda3", "parameters", default=base.lambda3, nonnegative=True)
    radii: dict[str, float | None] = {}
    for key in ("D", "d"):
        radii[key] = (None if obj.get(key) is None
                      else r.number(obj, key, "parameters", positive=True))
    if radii["D"] is not None and radii["d"] is not None and radii["D"] <= radii["d"]:
        raise r.fail("parameters.D", f"activation radius D={radii['D']:g} must exceed "
                     f"safety radius d={radii['d']:g}")
    return FieldParameters(lambda1=lam1, lambda2=lam2, lambda3=lam3, D=radii["D"], d=radii["d"])


# --------------------------------------------------------------------------- writing


def scenario_to_json(scenario: Scenario) -> dict[str, Any]:
    """The scenario as a ``fiberpos-scenario/1`` document. Per-positioner robot
    values that differ from the default robot are written as overrides."""
    pos, robot = scenario.positioners, scenario.robot
    columns = {
        "l_alpha": pos.l_alpha, "l_beta": pos.l_beta, "collision_buffer": pos.buffer,
        "alpha_vmax": pos.vmax[:, 0], "beta_vmax": pos.vmax[:, 1],
        "alpha_amax": pos.amax[:, 0], "beta_amax": pos.amax[:, 1],
        "alpha_jmax": pos.jmax[:, 0], "beta_jmax": pos.jmax[:, 1],
        "alpha_range": pos.alpha_range, "beta_range": pos.beta_range,
    }
    # Folds are written where they differ from what the reader would take without them.
    robot_fold_beta = default_fold_beta(pos.beta_range) if robot.fold_beta is None \
        else np.full(pos.n, robot.fold_beta)
    robot_fold_alpha = np.full(pos.n, np.nan if robot.fold_alpha is None else robot.fold_alpha)
    positioners = []
    for i in range(pos.n):
        item: dict[str, Any] = {"id": int(pos.ids[i]), "x": float(pos.base[i, 0]),
                                "y": float(pos.base[i, 1]), "alpha0": float(scenario.start[i, 0]),
                                "beta0": float(scenario.start[i, 1])}
        if pos.alpha_offset[i] != 0.0:
            item["alpha_offset"] = float(pos.alpha_offset[i])
        if pos.disabled[i]:
            item["disabled"] = True
        for key, col in columns.items():
            default = np.asarray(getattr(robot, key), dtype=float)
            if not np.array_equal(col[i], default):
                item[key] = col[i].tolist()
        if not np.isclose(pos.fold_beta[i], robot_fold_beta[i]):
            item["fold_beta"] = float(pos.fold_beta[i])
        if not np.array_equal(pos.fold_alpha[i], robot_fold_alpha[i], equal_nan=True):
            item["fold_alpha"] = float(pos.fold_alpha[i])
        positioners.append(item)
    targets = []
    for k in range(scenario.targets.m):
        t = scenario.targets
        item = {"positioner": int(pos.ids[t.index[k]]), "x": float(t.xy[k, 0]),
                "y": float(t.xy[k, 1]), "priority": float(t.priority[k])}
        if not np.isnan(t.pose[k, 0]):
            item["alpha"], item["beta"] = float(t.pose[k, 0]), float(t.pose[k, 1])
        targets.append(item)
    fid = scenario.fiducials
    p = scenario.parameters
    doc: dict[str, Any] = {
        "format": FORMAT, "name": scenario.name, "robot": robot.to_json(),
        "positioners": positioners, "targets": targets,
        "fiducials": [{"x": float(fid.xy[k, 0]), "y": float(fid.xy[k, 1]),
                       "radius": float(fid.radius[k])} for k in range(fid.f)],
        "parameters": {"lambda1": p.lambda1, "lambda2": p.lambda2, "lambda3": p.lambda3,
                       "D": p.D, "d": p.d},
    }
    if scenario.notes:
        doc["notes"] = scenario.notes
    return doc


def scenario_text(scenario: Scenario) -> str:
    """``scenario`` as the compact JSON text of its file (with a final newline)."""
    return json.dumps(scenario_to_json(scenario), separators=(",", ":"), allow_nan=False) + "\n"


def write_scenario(scenario: Scenario, path: str | Path) -> None:
    """Write ``scenario`` to ``path`` atomically, as compact JSON."""
    atomic_write_text(path, scenario_text(scenario))
