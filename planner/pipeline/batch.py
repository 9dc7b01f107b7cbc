"""Batches of fields on a Dask cluster: plan a night's fields, or a survey's, in parallel.

``run_batch(paths, out_dir, settings)`` submits one task per scenario file
(:func:`plan_field`) to a ``dask.distributed`` cluster: a ``LocalCluster`` of
``settings.workers`` processes, or an existing scheduler at ``settings.scheduler``.
Each field's verified outputs go to ``out_dir/<name>/`` (``name`` = the file's
stem) exactly as ``planner plan`` writes them, the folder renamed into place
only once complete; ``out_dir/summary.csv`` and ``summary.json`` are rewritten
(atomically) every time a field finishes.

Failure isolation: a malformed scenario, a field without a verified plan, or an
exception while planning becomes that field's status and reason, and the batch
goes on. A worker lost mid-field: Dask re-runs the task (up to
``settings.retries`` times, then the field is ``crashed``); a re-run of a field
whose outputs this batch already wrote returns them instead of planning again.
``resume`` skips fields whose verified outputs already exist. Interrupted
batches leave only finished field folders (temporary folders are removed at
the next start).

Dask is an optional dependency (``pip install 'fiberpos-planner[batch]'``);
nothing else in the planner imports it. Fields run in parallel, one process
each; a field's own schedule then uses no worker processes of its own.
"""
from __future__ import annotations

import csv
import io
import json
import logging
import time
import traceback
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from ..io.atomic import (
    atomic_dir,
    atomic_write_json,
    atomic_write_text,
    claim_output,
    remove_partials,
)
from ..io.scenario_file import load_scenario
from ..model.errors import DependencyError, PlannerError, ScenarioError, SettingsError
from ..version import __version__
from .plan import plan
from .result import write_plan
from .settings import PlanSettings

log = logging.getLogger(__name__)

#: Statuses of a field whose verified outputs are written, and of one without outputs.
WRITTEN = ("complete", "incomplete")
FAILED = ("malformed", "no_plan", "crashed", "error")
#: Columns of ``summary.csv`` (and keys of each entry of ``summary.json``'s fields).
SUMMARY_COLUMNS = ("name", "file", "status", "n", "targets", "reached", "makespan_s",
                   "lower_bound_s", "wall_time_s", "resumed", "reason")
#: Seconds between progress updates while no field finishes.
POLL_S = 0.5



@dataclass(frozen=True)
class BatchSettings:
    """plan: settings every field is planned with; workers: processes of the local
    cluster (one thread each; ignored with ``scheduler``); scheduler: address of an
    existing Dask scheduler (``tcp://host:8786``); resume: skip fields whose verified
    outputs exist (else an existing non-empty output folder is refused); force: replace
    an existing output folder as a whole, once the new batch is done; retries: re-runs
    of a field whose worker was lost; connect_timeout_s: how long to wait for an
    existing scheduler, s."""

    plan: PlanSettings = field(default_factory=PlanSettings)
    workers: int = 2
    scheduler: str | None = None
    resume: bool = False
    force: bool = False
    retries: int = 2
    connect_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise SettingsError("workers", self.workers, "must be at least 1")
        if self.retries < 0:
            raise SettingsError("retries", self.retries, "must be at least 0")


@dataclass(frozen=True)
class FieldOutcome:
    """One field of a batch. status: ``pending``, one of :data:`WRITTEN` (outputs in
    ``out_dir/name/``) or :data:`FAILED` (nothing written; ``reason`` says why).
    Times in s; ``resumed``: outputs found from an earlier run, not planned again."""

    name: str
    file: str
    status: str = "pending"
    n: int | None = None
    targets: int | None = None
    reached: int | None = None
    makespan_s: float | None = None
    lower_bound_s: float | None = None
    wall_time_s: float | None = None
    resumed: bool = False
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "complete"

    @property
    def failed(self) -> bool:
        return self.status in FAILED

    def to_json(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class BatchProgress:
    """Counts of fields while a batch runs (``resumed`` ones count as done)."""

    total: int
    done: int
    running: int
    failed: int


@dataclass(frozen=True)
class BatchResult:
    fields: tuple[FieldOutcome, ...]
    wall_time_s: float

    @property
    def ok(self) -> bool:
        """Every field complete and verified."""
        return all(f.ok for f in self.fields)

    @property
    def counts(self) -> dict[str, int]:
        return dict(Counter(f.status for f in self.fields))


def field_name(path: str | Path) -> str:
    """The folder a field's outputs go to: the scenario file's stem."""
    return Path(path).stem


def _unreached_reason(report: dict) -> str:
    if report["status"] == "complete":
        return ""
    kinds = Counter(u["reason"] for u in report["unreached"])
    listed = ", ".join(f"{k} x{v}" for k, v in sorted(kinds.items()))
    return (f"{report['unreached_count']} of {report['targets']} targets unreached "
            f"({listed})")


def _from_report(path: str | Path, report: dict, resumed: bool) -> FieldOutcome:
    return FieldOutcome(
        field_name(path), str(path), report["status"], n=report.get("positioners"),
        targets=report["targets"], reached=report["reached"],
        makespan_s=report["makespan_s"], lower_bound_s=report["lower_bound_s"],
        wall_time_s=report["timings_s"].get("total"), resumed=resumed,
        reason=_unreached_reason(report))


def existing_outcome(path: str | Path, out_dir: str | Path,
                     since: float | None = None) -> FieldOutcome | None:
    """The outcome recorded in ``out_dir/<name>/`` if verified outputs are there
    (both files, a readable ``fiberpos-report/1``), written after ``since`` (epoch
    s) if given; else ``None``."""
    folder = Path(out_dir) / field_name(path)
    report_path, commands = folder / "report.json", folder / "commands.csv"
    if not (report_path.is_file() and commands.is_file()):
        return None
    if since is not None and report_path.stat().st_mtime < since:
        return None
    try:
        report = json.loads(report_path.read_text())
        if report.get("format") != "fiberpos-report/1" or report.get("status") not in WRITTEN:
            return None
        return _from_report(path, report, resumed=since is None)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def plan_field(path: str, out_dir: str, settings: PlanSettings,
               since: float | None = None) -> FieldOutcome:
    """Plan one field and write its verified outputs to ``out_dir/<name>/`` (runs on
    a worker). A field's own problems become the outcome's status, never an
    exception. ``since``: outputs written after this time (epoch s) are this batch's
    own (a re-run after a lost worker) and are returned, not planned again."""
    if since is not None and (done := existing_outcome(path, out_dir, since)) is not None:
        return done
    t0 = time.perf_counter()
    name = field_name(path)
    try:
        scenario = load_scenario(path)
        result = plan(scenario, settings)
        if result.table is None:
            tried = "; ".join(f"{a.strategy}: {a.detail}" for a in result.attempts)
            return FieldOutcome(name, path, "no_plan", n=scenario.n, targets=result.targets,
                                reached=0, lower_bound_s=round(result.lower_bound_s, 6),
                                wall_time_s=round(time.perf_counter() - t0, 3),
                                reason=f"no verified plan ({tried})")
        report = write_plan(result, scenario, Path(out_dir) / name, scenario_file=path,
                            force=True)
        return _from_report(path, report, resumed=False)
    except ScenarioError as exc:
        return FieldOutcome(name, path, "malformed", reason=str(exc),
                            wall_time_s=round(time.perf_counter() - t0, 3))
    except Exception as exc:  # noqa: BLE001 - one field's failure must not stop the batch
        log.error("%s: %s", path, traceback.format_exc())
        kind = "" if isinstance(exc, PlannerError) else f"{type(exc).__name__}: "
        return FieldOutcome(name, path, "error", reason=f"{kind}{exc}",
                            wall_time_s=round(time.perf_counter() - t0, 3))


def write_summary(out_dir: str | Path, result: BatchResult) -> None:
    """``summary.json`` (``fiberpos-batch/1``) and ``summary.csv``, each atomically."""
    out = Path(out_dir)
    atomic_write_json(out / "summary.json", {
        "format": "fiberpos-batch/1", "planner_version": __version__,
        "complete": result.ok, "counts": result.counts,
        "wall_time_s": round(result.wall_time_s, 3),
        "fields": [f.to_json() for f in result.fields]})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for f in result.fields:
        writer.writerow({k: "" if v is None else v for k, v in f.to_json().items()})
    atomic_write_text(out / "summary.csv", buf.getvalue())


def _distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise DependencyError("distributed", "batch") from exc
    return distributed


def _check_paths(paths: Sequence[str | Path]) -> None:
    if not paths:
        raise SettingsError("scenarios", [], "give at least one scenario file")
    names = Counter(field_name(p) for p in paths)
    clash = sorted(n for n, c in names.items() if c > 1)
    if clash:
        raise SettingsError("scenarios", clash, "several files share these names; each "
                            "field's outputs go to DIR/<file stem>/")


def run_batch(paths: Sequence[str | Path], out_dir: str | Path,
              settings: BatchSettings | None = None,
              on_progress: Callable[[BatchProgress], None] | None = None) -> BatchResult:
    """Plan every field in ``paths`` on a Dask cluster; see the module docstring.
    The summary is written after every finished field and on interruption."""
    settings = settings or BatchSettings()
    _check_paths(paths)
    out = Path(out_dir)
    if not settings.resume:
        claim_output(out, settings.force)
        if settings.force and out.exists():
            with atomic_dir(out) as tmp:     # the old folder goes only once this one is done
                return _run_batch_in(paths, tmp, settings, on_progress)
    return _run_batch_in(paths, out, settings, on_progress)


def _run_batch_in(paths: Sequence[str | Path], out: Path, settings: BatchSettings,
                  on_progress: Callable[[BatchProgress], None] | None) -> BatchResult:
    out.mkdir(parents=True, exist_ok=True)
    for partial in remove_partials(out):
        log.info("removed an interrupted field's temporary folder %s", partial)
    t0 = time.perf_counter()
    outcomes = {field_name(p): FieldOutcome(field_name(p), str(p)) for p in paths}
    if settings.resume:
        for p in paths:
            if (done := existing_outcome(p, out)) is not None:
                outcomes[done.name] = done
    todo = [p for p in paths if outcomes[field_name(p)].status == "pending"]

    def result() -> BatchResult:
        return BatchResult(tuple(outcomes.values()), time.perf_counter() - t0)

    write_summary(out, result())
    if todo:
        since = time.time()
        try:
            _run_on_cluster(todo, out, settings, since, outcomes, result, on_progress)
        finally:  # fields written but not yet collected (interrupted) count as done
            for p in todo:
                if (outcomes[field_name(p)].status == "pending"
                        and (done := existing_outcome(p, out, since)) is not None):
                    outcomes[done.name] = done
            write_summary(out, result())
            remove_partials(out)
    elif on_progress is not None:
        on_progress(_progress(outcomes, 0))
    return result()


def _progress(outcomes: dict[str, FieldOutcome], running: int) -> BatchProgress:
    done = sum(f.status != "pending" for f in outcomes.values())
    failed = sum(f.failed for f in outcomes.values())
    return BatchProgress(len(outcomes), done, running, failed)


def _run_on_cluster(todo: list[str | Path], out: Path, settings: BatchSettings, since: float,
                    outcomes: dict[str, FieldOutcome], result: Callable[[], BatchResult],
                    on_progress: Callable[[BatchProgress], None] | None) -> None:
    dd = _distributed()
    # Dask logs its cluster's life at INFO; show it only when the planner logs debug.
    quiet = max(logging.getLogger().getEffectiveLevel(), logging.WARNING)
    logging.getLogger("distributed").setLevel(quiet)
    cluster = None
    if settings.scheduler is None:
        cluster = dd.LocalCluster(n_workers=settings.workers, threads_per_worker=1,
                                  processes=True, dashboard_address=":0",
                                  silence_logs=logging.ERROR)
    try:
        client = dd.Client(settings.scheduler or cluster, set_as_default=False,
                           timeout=settings.connect_timeout_s)
    except OSError as exc:
        if cluster is not None:
            cluster.close()
        raise SettingsError("scheduler", settings.scheduler, f"cannot connect: {exc}") from exc
    token = uuid.uuid4().hex[:8]
    futures: dict = {}
    try:
        one = replace(settings.plan, schedule=replace(settings.plan.schedule, workers=1))
        futures = {client.submit(plan_field, str(p), str(out), one, since,
                                 key=f"plan-{field_name(p)}-{token}",
                                 retries=settings.retries, pure=False): field_name(p)
                   for p in todo}
        ready = dd.as_completed(list(futures), loop=client.loop)
        while not ready.is_empty():
            for fut in ready.next_batch(block=False):
                name = futures[fut]
                try:
                    outcomes[name] = fut.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker, beyond retries
                    outcomes[name] = replace(outcomes[name], status="crashed",
                                             reason=f"{type(exc).__name__}: {exc}")
                fut.release()
                write_summary(out, result())
            if on_progress is not None:
                running = sum(len(v) for v in client.processing().values())
                on_progress(_progress(outcomes, running))
            if not ready.is_empty() and not ready.has_ready():
                time.sleep(POLL_S)
    except BaseException:
        client.cancel(list(futures), force=True)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
