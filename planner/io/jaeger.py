"""The SDSS-V controller's trajectory file (jaeger).

jaeger loads a trajectory from a ``.json`` file as ``json.load(f)["trajectory"]`` and
from any other path as YAML, and looks positioners up by integer robot id (1-2047: 0
is the CAN broadcast address). JSON can carry only string keys, so the file jaeger
loads as it stands is the YAML one: ``{robot_id: {"alpha": [[deg, t_s], ...], "beta":
[...]}}`` with int keys. It sends angles as int32 of deg / 360 * 2^30 and times as
int32 counts of 0.5 ms, truncating; so every time written here lies on that grid
(:func:`snap_times`), strictly increasing, and the whole table can be shifted by
``t0_s`` (jaeger's own paths start at 0.1 s or 1 s). Every positioner of the table is
written, so a robot that does not move holds its pose (jaeger's start check wants
every enabled robot in the trajectory).
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model.errors import PlannerError
from .atomic import atomic_open
from .export import DECIMALS, CommandTable, CommandTableError

#: jaeger's time step (s): times travel as int32 counts of it.
TIME_STEP_S = 0.0005
#: The robot ids jaeger addresses (0 is the CAN broadcast address).
ROBOT_IDS = (1, 2047)


class JaegerIdError(PlannerError):
    """A positioner whose robot id jaeger cannot address. Fields: ``positioner``
    (scenario id), ``robot`` (the id it would get), ``reason``."""

    def __init__(self, positioner: int, robot: int | None, reason: str) -> None:
        self.positioner, self.robot, self.reason = positioner, robot, reason
        super().__init__(f"positioner {positioner}: {reason}")


@dataclass(frozen=True)
class JaegerSettings:
    """t0_s: added to every time (s, snapped to the 0.5 ms grid); id_map: scenario
    id -> robot id (default: the scenario ids, which must then be 1-2047)."""

    t0_s: float = 0.0
    id_map: dict[int, int] = field(default_factory=dict)


def robot_ids(ids: np.ndarray, id_map: dict[int, int]) -> np.ndarray:
    """(N,) the robot id of each scenario id in ``ids``; raises :class:`JaegerIdError`
    for one jaeger cannot address, or two mapped to one robot."""
    out = np.array([id_map.get(int(pid), int(pid)) for pid in ids], dtype=np.int64)
    for pid, rid in zip(ids, out, strict=True):
        if not ROBOT_IDS[0] <= rid <= ROBOT_IDS[1]:
            how = "mapped by --id-map to" if int(pid) in id_map else "has"
            why = " (0 is the CAN broadcast address)" if rid == 0 else ""
            raise JaegerIdError(int(pid), int(rid), f"{how} robot id {rid}, outside jaeger's "
                                f"{ROBOT_IDS[0]}-{ROBOT_IDS[1]}{why}; map the ids with "
                                f"--id-map FILE")
    uniq, counts = np.unique(out, return_counts=True)
    if (counts > 1).any():
        rid = int(uniq[counts > 1][0])
        raise JaegerIdError(int(ids[out == rid][0]), rid,
                            f"robot id {rid} is given to more than one positioner")
    return out


def snap_times(table: CommandTable, step_s: float = TIME_STEP_S) -> CommandTable:
    """``table`` with every knot time rounded up to the ``step_s`` grid, each
    positioner's times kept strictly increasing (a knot that would land on its
    predecessor's step moves to the next). The makespan is the same step for all."""
    t = np.ceil(np.round(table.t_s / step_s, 6)) * step_s
    for k in range(table.n):
        a, b = table.offsets[k], table.offsets[k + 1]
        counts = np.round(t[a:b] / step_s).astype(np.int64)
        counts = np.maximum.accumulate(counts - np.arange(b - a)) + np.arange(b - a)
        t[a:b] = counts * step_s
    last = table.offsets[1:] - 1
    if table.n:
        t[last] = t[last].max()
    return CommandTable(table.ids, table.offsets, np.round(t, 6), table.q_deg)


def jaeger_trajectory(table: CommandTable, settings: JaegerSettings | None = None
                      ) -> dict[int, dict[str, list[list[float]]]]:
    """robot id -> ``{"alpha": [[deg, t_s], ...], "beta": [...]}`` for ``table``,
    its times on the grid (:func:`snap_times`; a verified snap is
    ``planner.verification.for_jaeger``'s), shifted by ``t0_s``."""
    st = settings or JaegerSettings()
    table = snap_times(table)
    t0 = float(np.ceil(np.round(st.t0_s / TIME_STEP_S, 6)) * TIME_STEP_S)
    rid = robot_ids(table.ids, st.id_map)
    doc: dict[int, dict[str, list[list[float]]]] = {}
    for k in np.argsort(rid, kind="stable"):
        t, q = table.knots(int(k))
        t = np.round(t + t0, DECIMALS)
        q = np.round(q, DECIMALS)
        doc[int(rid[k])] = {"alpha": np.column_stack([q[:, 0], t]).tolist(),
                            "beta": np.column_stack([q[:, 1], t]).tolist()}
    return doc


def write_jaeger(table: CommandTable, path: str | Path,
                 settings: JaegerSettings | None = None) -> None:
    """Write ``table`` (on the time grid) for jaeger, atomically: YAML with int keys,
    or ``{"trajectory": {...}}`` where ``path`` ends in ``.json`` (string keys there:
    jaeger needs them turned into ints before it can look robots up)."""
    doc = jaeger_trajectory(table, settings)
    with atomic_open(path) as fh:
        if str(path).lower().endswith(".json"):
            json.dump({"trajectory": {str(k): v for k, v in doc.items()}}, fh,
                      separators=(",", ":"))
            fh.write("\n")
            return
        fh.write("# jaeger trajectory: robot id -> [[angle deg, time s], ...] per joint\n")
        for rid, joints in doc.items():
            fh.write(f"{rid}:\n")
            for name in ("alpha", "beta"):
                pts = ", ".join(f"[{a!r}, {t!r}]" for a, t in joints[name])
                fh.write(f"  {name}: [{pts}]\n")


def read_id_map(path: str | Path) -> dict[int, int]:
    """Scenario id -> robot id from a CSV (``positioner_id,robot_id`` rows, a header
    line allowed) or a JSON object; :class:`CommandTableError` names a bad line."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise CommandTableError(file, None, f"cannot read file: {exc.strerror or exc}") from exc
    if file.lower().endswith(".json"):
        try:
            data = json.loads(text)
            return {int(k): int(v) for k, v in data.items()}
        except (ValueError, AttributeError, TypeError) as exc:
            raise CommandTableError(file, None, "expected a JSON object of "
                                    "\"positioner id\": robot id") from exc
    out: dict[int, int] = {}
    for line, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or (line == 1 and not row[0].strip().lstrip("-").isdigit()):
            continue
        try:
            pid, rid = (int(v) for v in row)
        except ValueError as exc:
            raise CommandTableError(file, line, f"expected positioner_id,robot_id, got "
                                    f"{','.join(row)!r}") from exc
        out[pid] = rid
    return out


def read_jaeger(path: str | Path) -> CommandTable:
    """Read a jaeger trajectory (the YAML this module writes, or JSON with or without
    the ``"trajectory"`` wrapper) into a table keyed by robot id. Where a positioner's
    alpha and beta lists have different times, each joint is interpolated linearly at
    the union of its times (as the motors move between points)."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise CommandTableError(file, None, f"cannot read file: {exc.strerror or exc}") from exc
    doc = _parse(file, text)
    if isinstance(doc, dict) and set(doc) == {"trajectory"}:
        doc = doc["trajectory"]
    if not isinstance(doc, dict) or not doc:
        raise CommandTableError(file, None, "expected an object of positioner ids")
    for key in doc:
        if not str(key).lstrip("-").isdigit():
            raise CommandTableError(file, None, f"positioner id {key!r} is not an integer")
    ids, offsets, times, angles = [], [0], [], []
    for key in sorted(doc, key=int):
        joints = [_joint(file, key, doc[key], name) for name in ("alpha", "beta")]
        t = np.union1d(joints[0][:, 1], joints[1][:, 1])
        ids.append(int(key))
        times.append(t)
        angles.append(np.column_stack([np.interp(t, p[:, 1], p[:, 0]) for p in joints]))
        offsets.append(offsets[-1] + len(t))
    return CommandTable(ids=np.array(ids, dtype=np.int64),
                        offsets=np.array(offsets, dtype=np.int64),
                        t_s=np.concatenate(times), q_deg=np.concatenate(angles))


def _parse(file: str, text: str) -> Any:
    if file.lower().endswith(".json"):
        try:
            return json.loads(text)
        except ValueError as exc:
            raise CommandTableError(file, None, f"not JSON: {exc}") from exc
    try:
        import yaml
    except ImportError as exc:  # pragma: no cover - PyYAML comes with the batch extra
        raise CommandTableError(file, None, "reading YAML needs PyYAML "
                                "(pip install pyyaml)") from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CommandTableError(file, None, f"not YAML: {exc}") from exc


def _joint(file: str, key: Any, entry: Any, name: str) -> np.ndarray:
    try:
        pts = np.asarray(entry[name], dtype=float).reshape(-1, 2)
    except (KeyError, TypeError, ValueError) as exc:
        raise CommandTableError(file, None, f"positioner {key}: {name}: expected "
                                "[[deg, t_s], ...]") from exc
    if len(pts) == 0 or np.any(np.diff(pts[:, 1]) <= 0) or not np.isfinite(pts).all():
        raise CommandTableError(file, None, f"positioner {key}: {name}: times must "
                                "be finite and increase")
    return pts
