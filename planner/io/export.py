"""Command tables (``commands.csv``, interchange v1): write, read, build.

A :class:`CommandTable` holds every positioner's knots as flat arrays sorted by
positioner then time, with CSR-style offsets (positioners may have different
knot times). Between two knots a positioner moves linearly in (alpha, beta).
Writing streams the rows in chunks (no giant in-memory string) to a temporary
file renamed into place.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..model.errors import DependencyError, PlannerError
from ..model.kernels import format_rows
from .atomic import atomic_open

HEADER = ("positioner_id", "t_s", "alpha_deg", "beta_deg")
#: Decimals written for times and angles (the spec asks for at least 6).
DECIMALS = 6
_CHUNK_ROWS = 100_000


class CommandTableError(PlannerError):
    """A command table that cannot be read. Fields: ``file``, ``line``, ``reason``."""

    def __init__(self, file: str, line: int | None, reason: str) -> None:
        self.file, self.line, self.reason = file, line, reason
        where = f"{file}:{line}" if line is not None else file
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True)
class CommandTable:
    """ids (N,) positioner ids in table order; offsets (N + 1,): knots of
    positioner k are rows offsets[k]:offsets[k + 1]; t_s (K,) s; q_deg (K, 2) deg."""

    ids: np.ndarray
    offsets: np.ndarray
    t_s: np.ndarray
    q_deg: np.ndarray

    @property
    def n(self) -> int:
        return len(self.ids)

    def knots(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(times (m,), angles (m, 2)) of the k-th positioner of the table."""
        sl = slice(self.offsets[k], self.offsets[k + 1])
        return self.t_s[sl], self.q_deg[sl]

    @property
    def knot_counts(self) -> np.ndarray:
        return np.diff(self.offsets)

    @property
    def makespan_s(self) -> float:
        return float(self.t_s[self.offsets[1:] - 1].max()) if self.n else 0.0

    def sample(self, times: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Joint angles (T, R, 2) deg at ``times`` (T,) s of the table's positioners
        ``rows`` (R,) (default all), linear between knots, held after the last."""
        rows = np.arange(self.n) if rows is None else rows
        out = np.empty((len(times), len(rows), 2))
        for i, c in enumerate(rows):
            tk, qk = self.knots(int(c))
            for j in range(2):
                out[:, i, j] = np.interp(times, tk, qk[:, j])
        return out

    def motion_spans(self, tol_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(N,) s each, per table row: when it first leaves its first knot and when it
        last arrives (a segment moving a joint by more than ``tol_deg`` deg counts);
        NaN for a row that never moves."""
        first, last = np.full(self.n, np.nan), np.full(self.n, np.nan)
        for k in range(self.n):
            t, q = self.knots(k)
            moving = np.flatnonzero(np.abs(np.diff(q, axis=0)).max(axis=1, initial=0.0)
                                    > tol_deg) if len(t) > 1 else np.zeros(0, dtype=int)
            if moving.size:
                first[k], last[k] = t[moving[0]], t[moving[-1] + 1]
        return first, last

    def rows_of(self, ids: np.ndarray) -> np.ndarray:
        """Table rows (R,) of positioner ``ids`` (R,); raises KeyError for an unknown id."""
        where = {int(pid): k for k, pid in enumerate(self.ids)}
        return np.array([where[int(pid)] for pid in ids], dtype=np.int64)

    def end_pose(self, ids: np.ndarray) -> np.ndarray:
        """(R, 2) deg: the last knot of each positioner of ``ids`` (R,)."""
        return self.q_deg[self.offsets[self.rows_of(ids) + 1] - 1]

    def as_written(self) -> CommandTable:
        """The table as the CSV holds it: times and angles at DECIMALS (what the
        plan's strategies, the retiming and the knot budget hand on to be
        verified, so that the file read back verifies)."""
        return CommandTable(self.ids, self.offsets, np.round(self.t_s, DECIMALS),
                            np.round(self.q_deg, DECIMALS))

    def with_knot(self, k: int, m: int, q: np.ndarray) -> CommandTable:
        """A copy with knot m of positioner k moved to q (deg): for tests and repair."""
        qq = self.q_deg.copy()
        qq[self.offsets[k] + m] = q
        return CommandTable(self.ids, self.offsets, self.t_s, qq)


def table_from_grid(ids: np.ndarray, times: np.ndarray, q: np.ndarray) -> CommandTable:
    """A table where every positioner has knots at the common times (T,) s with
    angles q (T, N, 2) deg."""
    t_count, n = len(times), len(ids)
    return CommandTable(ids=np.asarray(ids, dtype=np.int64),
                        offsets=np.arange(n + 1, dtype=np.int64) * t_count,
                        t_s=np.tile(np.asarray(times, float), n),
                        q_deg=np.transpose(q, (1, 0, 2)).reshape(-1, 2).copy())


def grid_from_table(table: CommandTable) -> tuple[np.ndarray, np.ndarray] | None:
    """The inverse of :func:`table_from_grid`: the common knot times (T,) s and
    angles q (T, N, 2) deg (in the table's row order) where every positioner has
    its knots at the same times, else None."""
    counts = table.knot_counts
    if not len(counts) or not (counts == counts[0]).all():
        return None
    t = table.t_s.reshape(len(counts), -1)
    if not np.allclose(t, t[0]):
        return None
    return t[0].copy(), table.q_deg.reshape(len(counts), -1, 2).transpose(1, 0, 2)


def write_commands(table: CommandTable, path: str | Path) -> None:
    """Write ``table`` as ``commands.csv`` (sorted by positioner id, then time),
    streaming :data:`_CHUNK_ROWS` rows at a time, each formatted by the compiled
    :func:`planner.kernels.format_rows` (what ``%d,%.6f,%.6f,%.6f`` gives, about
    20x faster than ``numpy.savetxt``)."""
    pid, rows = _sorted_rows(table)
    big = max(float(np.abs(table.t_s).max(initial=0.0)),
              float(np.abs(table.q_deg).max(initial=0.0)))
    if not big < 1e12:      # (the compiled formatter's range; not a real table)
        raise ValueError(f"command table values up to {big:g}: cannot be written")
    buffer = np.empty(_CHUNK_ROWS * (22 + 3 * (20 + DECIMALS)), dtype=np.uint8)
    with atomic_open(path, "wb") as fh:
        fh.write((",".join(HEADER) + "\n").encode("ascii"))
        for k0 in range(0, len(rows), _CHUNK_ROWS):
            r = rows[k0:k0 + _CHUNK_ROWS]
            values = np.column_stack([table.t_s[r], table.q_deg[r]])
            used = format_rows(pid[k0:k0 + _CHUNK_ROWS].astype(np.int64), values, DECIMALS,
                               buffer)
            fh.write(buffer[:used].tobytes())


def _sorted_rows(table: CommandTable) -> tuple[np.ndarray, np.ndarray]:
    """(positioner id per row, table row) in file order: by id, then time."""
    order = np.argsort(table.ids, kind="stable")
    counts = table.knot_counts[order]
    first = np.repeat(table.offsets[order], counts)
    rows = first + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
    return np.repeat(table.ids[order], counts), rows


def _pyarrow() -> Any:
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError as exc:
        raise DependencyError("pyarrow", "parquet") from exc
    return pyarrow


def write_parquet(table: CommandTable, path: str | Path) -> None:
    """Write ``table`` as a Parquet file with the CSV's columns, typed (int64 id,
    float64 times and angles, full precision), rows in the CSV's order, atomically.
    Needs the ``parquet`` extra (pyarrow)."""
    pa = _pyarrow()
    pid, rows = _sorted_rows(table)
    data = pa.table({HEADER[0]: pa.array(pid, pa.int64()),
                     HEADER[1]: pa.array(table.t_s[rows], pa.float64()),
                     HEADER[2]: pa.array(table.q_deg[rows, 0], pa.float64()),
                     HEADER[3]: pa.array(table.q_deg[rows, 1], pa.float64())},
                    metadata={"format": "fiberpos-commands/1", "units": "s, deg"})
    with atomic_open(path, "wb") as fh:
        pa.parquet.write_table(data, fh, compression="zstd")


def read_parquet(path: str | Path) -> CommandTable:
    """Read a table written by :func:`write_parquet` (rows by id, then time)."""
    pa = _pyarrow()
    file = str(path)
    try:
        data = pa.parquet.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise CommandTableError(file, None, f"cannot read Parquet: {exc}") from exc
    if tuple(data.column_names) != HEADER:
        raise CommandTableError(file, None, f"expected columns {','.join(HEADER)}")
    pid = data.column(0).to_numpy().astype(np.int64)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(pid) != 0) + 1, [len(pid)]])
    q = np.column_stack([data.column(2).to_numpy(), data.column(3).to_numpy()])
    return CommandTable(ids=pid[starts[:-1]], offsets=starts.astype(np.int64),
                        t_s=data.column(1).to_numpy().astype(float), q_deg=q.astype(float))


def _parse_rows(file: str, body: str) -> np.ndarray:
    """The (K, 4) numbers of a table's rows after its header; a malformed row raises
    :class:`CommandTableError` naming its line (the header is line 1)."""
    import io
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")      # an empty body is reported below
            data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2)
        if data.size == 0:
            return np.empty((0, 4))
        if data.shape[1] == 4:
            return data
    except ValueError:
        pass
    for line, text in enumerate(body.splitlines(), start=2):
        cells = text.split(",")
        if not text.strip():
            raise CommandTableError(file, line, "empty line")
        if len(cells) != 4:
            raise CommandTableError(file, line, f"expected 4 columns, got {len(cells)}")
        for name, cell in zip(HEADER, cells):
            try:
                float(cell)
            except ValueError:
                raise CommandTableError(file, line, f"{name}: not a number: "
                                        f"{cell.strip()[:40]!r}") from None
    raise CommandTableError(file, None, "malformed rows")


def read_commands(path: str | Path) -> CommandTable:
    """Read a ``commands.csv``; raises :class:`CommandTableError` naming the line."""
    file = str(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            header = next(csv.reader([fh.readline()]), [])
            if tuple(h.strip() for h in header) != HEADER:
                raise CommandTableError(file, 1, f"expected header {','.join(HEADER)}")
            body = fh.read()
    except OSError as exc:
        raise CommandTableError(file, None, f"cannot read file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise CommandTableError(file, None, "not a text file (UTF-8)") from exc
    data = _parse_rows(file, body)
    if data.size == 0:
        raise CommandTableError(file, None, "no knots")
    if data.shape[1] != 4:
        raise CommandTableError(file, 2, f"expected 4 columns, got {data.shape[1]}")
    bad = np.flatnonzero(~np.isfinite(data).all(axis=1))
    if bad.size:
        raise CommandTableError(file, int(bad[0]) + 2, "non-finite value")
    pid = data[:, 0]
    if np.any(pid != np.round(pid)):
        raise CommandTableError(file, int(np.flatnonzero(pid != np.round(pid))[0]) + 2,
                                "positioner_id must be an integer")
    pid = pid.astype(np.int64)
    step = np.flatnonzero(np.diff(pid) != 0) + 1
    starts = np.concatenate([[0], step, [len(pid)]])
    ids = pid[starts[:-1]]
    if len(np.unique(ids)) != len(ids) or np.any(np.diff(ids) < 0):
        k = int(np.flatnonzero(np.diff(ids) <= 0)[0]) + 1
        raise CommandTableError(file, int(starts[k]) + 2,
                                f"rows of positioner {ids[k]} are not sorted by positioner id")
    t = data[:, 1]
    same = np.diff(pid) == 0
    back = np.flatnonzero(same & (np.diff(t) <= 0))
    if back.size:
        raise CommandTableError(file, int(back[0]) + 3,
                                f"times of positioner {pid[back[0]]} do not increase")
    return CommandTable(ids=ids, offsets=starts.astype(np.int64), t_s=t, q_deg=data[:, 2:4].copy())


#: File a plan folder holds for each export format.
FORMAT_FILES = {"csv": "commands.csv", "jaeger": "trajectory.yaml",
                "parquet": "commands.parquet"}
#: Export formats.
FORMATS = tuple(FORMAT_FILES)
