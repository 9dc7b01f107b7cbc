"""Batches of fields on a Dask cluster: plan a night's fields, or a survey's, in parallel.

``run_batch(paths, out_dir, settings)`` reads every scenario file on the client and
submits one task per field (:func:`plan_text`: the document's text in, the verified
``PlanResult`` out) to a ``dask.distributed`` cluster: a ``LocalCluster`` of
``settings.workers`` processes, or an existing scheduler at ``settings.scheduler``.
Workers read and write no file, so a cluster needs no shared disk: the client
writes each field's outputs to ``out_dir/<name>/`` (``name`` = the file's stem)
exactly as ``planner plan`` writes them, the folder renamed into place only once
complete, and rewrites ``out_dir/summary.csv`` and ``summary.json`` (atomically)
every time a field finishes.

Worker model: each Dask worker process plans one field at a time in one thread; a
plan is the same on any number of processes, so a field planned in a batch is
byte-identical to the same field planned alone.
Start workers with ``dask worker ADDRESS --nthreads 1`` (one per core). Before the
first field, every connected worker plans a small generated field (:func:`warm_up`)
to load the planner's compiled kernels; ``BatchResult.startup_s`` is the time until
then. Fields go out larger documents first (a document grows with its robots), so
that the longest fields do not start last. On a local cluster the machine's cores
are shared through a job server (:class:`~planner.workers.JobServer`, named to the
workers in ``FIBERPOS_JOBSERVER``): while every worker has a field, each field's plan
runs in its own process; once fewer fields are left than cores, the client gives the
idle workers' cores to the job server, and the plans still running start worker
processes on them (up to ``settings.cores_per_field``, by default all the cores), so
no core stands idle at the end of a batch. The local workers are also spawned without
Dask's ``MALLOC_TRIM_THRESHOLD_``, under which every large array is mapped and unmapped
anew (a plan then spends about an eighth of its time in the kernel). A cluster's
workers, possibly on other machines, keep one process per field unless
``settings.cores_per_field`` (``--cores-per-field N``) gives them more.

Failure isolation: a malformed scenario, a field without a verified plan, or an
exception while planning becomes that field's status and reason, and the batch
goes on. A worker lost mid-field: Dask re-runs the task (up to
``settings.retries`` times, then the field is ``crashed``). ``resume`` skips fields
whose verified outputs already exist. Interrupted batches leave only finished
field folders (temporary folders are removed at the next start).

Dask is an optional dependency (``pip install 'fiberpos-planner[batch]'``);
nothing else in the planner imports it.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import os
import tempfile
import time
import traceback
import uuid
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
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
from ..io.scenario_file import scenario_from_text
from ..model.errors import DependencyError, PlannerError, ScenarioError, SettingsError
from ..version import __version__
from ..workers import JOBSERVER_ENV, JobServer, available_cores
from .plan import plan
from .result import PlanResult, write_plan
from .settings import PlanSettings

log = logging.getLogger(__name__)

#: Statuses of a field whose verified outputs are written, and of one without outputs.
WRITTEN = ("complete", "incomplete")
FAILED = ("malformed", "no_plan", "crashed", "error")
#: Columns of ``summary.csv`` (and keys of each entry of ``summary.json``'s fields).
SUMMARY_COLUMNS = ("name", "file", "status", "n", "targets", "reached", "makespan_s",
                   "lower_bound_s", "wall_time_s", "resumed", "reason")
#: Seconds between progress updates while no field finishes.
POLL_S = 0.1
#: Robots of the small generated field each worker plans before the batch's fields,
#: to load the compiled kernels (see :func:`warm_up`).
WARM_UP_ROBOTS = 20



@dataclass(frozen=True)
class BatchSettings:
    """plan: settings every field is planned with; workers: processes of the local
    cluster (one thread each; ignored with ``scheduler``); scheduler: address of an
    existing Dask scheduler (``tcp://host:8786``); resume: skip fields whose verified
    outputs exist (else an existing non-empty output folder is refused); force: replace
    an existing output folder as a whole, once the new batch is done; retries: re-runs
    of a field whose worker was lost; connect_timeout_s: how long to wait for an
    existing scheduler, s; cores_per_field: worker processes each field's plan may
    use (None: on a local cluster all the machine's cores, as the other fields free
    them; one with ``scheduler``). The plans
    are the same bytes with any value; only the batch's speed changes."""

    plan: PlanSettings = field(default_factory=PlanSettings)
    workers: int = 2
    scheduler: str | None = None
    resume: bool = False
    force: bool = False
    retries: int = 2
    connect_timeout_s: float = 10.0
    cores_per_field: int | None = None

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise SettingsError("workers", self.workers, "must be at least 1")
        if self.cores_per_field is not None and self.cores_per_field < 1:
            raise SettingsError("cores_per_field", self.cores_per_field, "must be at least 1")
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
    """fields: one outcome per scenario, in the order given; wall_time_s: the whole
    batch, s; startup_s: the part of it spent starting the cluster and loading the
    planner in its workers, before the first field was handed out, s."""

    fields: tuple[FieldOutcome, ...]
    wall_time_s: float
    startup_s: float = 0.0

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


@dataclass(frozen=True)
class FieldPlan:
    """What a worker hands back for one field: the verified plan (None where the field
    has none), or the outcome that says why not."""

    result: PlanResult | None
    outcome: FieldOutcome | None = None


def plan_text(path: str, text: str, settings: PlanSettings) -> FieldPlan:
    """Plan one field from its scenario document's ``text`` (``path`` names it); runs
    on a worker, which reads and writes no file: the client writes the outputs. A
    field's own problems become the outcome's status, never an exception."""
    t0 = time.perf_counter()
    name = field_name(path)
    try:
        scenario = scenario_from_text(text, file=path)
        result = plan(scenario, settings)
        if result.table is None:
            tried = "; ".join(f"{a.strategy}: {a.detail}" for a in result.attempts)
            return FieldPlan(None, FieldOutcome(
                name, path, "no_plan", n=scenario.n, targets=result.targets, reached=0,
                lower_bound_s=round(result.lower_bound_s, 6),
                wall_time_s=round(time.perf_counter() - t0, 3),
                reason=f"no verified plan ({tried})"))
        return FieldPlan(result)
    except ScenarioError as exc:
        return FieldPlan(None, FieldOutcome(name, path, "malformed", reason=str(exc),
                                            wall_time_s=round(time.perf_counter() - t0, 3)))
    except Exception as exc:  # noqa: BLE001 - one field's failure must not stop the batch
        log.error("%s: %s", path, traceback.format_exc())
        kind = "" if isinstance(exc, PlannerError) else f"{type(exc).__name__}: "
        return FieldPlan(None, FieldOutcome(name, path, "error", reason=f"{kind}{exc}",
                                            wall_time_s=round(time.perf_counter() - t0, 3)))


def write_field(planned: FieldPlan, path: str, text: str, out_dir: str | Path) -> FieldOutcome:
    """The client's side of a field: its verified outputs written to
    ``out_dir/<name>/`` (whole, as ``planner plan`` writes them), and its outcome."""
    if planned.result is None:
        if planned.outcome is None:
            raise ValueError("write_field: a field plan with neither a plan nor an outcome")
        return planned.outcome
    scenario = scenario_from_text(text, file=path)
    report = write_plan(planned.result, scenario, Path(out_dir) / field_name(path),
                        scenario_file=path, force=True)
    return _from_report(path, report, resumed=False)


def write_summary(out_dir: str | Path, result: BatchResult) -> None:
    """``summary.json`` (``fiberpos-batch/1``) and ``summary.csv``, each atomically."""
    out = Path(out_dir)
    atomic_write_json(out / "summary.json", {
        "format": "fiberpos-batch/1", "planner_version": __version__,
        "complete": result.ok, "counts": result.counts,
        "wall_time_s": round(result.wall_time_s, 3),
        "startup_s": round(result.startup_s, 3),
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
    clock = _Clock(time.perf_counter())
    outcomes = {field_name(p): FieldOutcome(field_name(p), str(p)) for p in paths}
    if settings.resume:
        for p in paths:
            if (done := existing_outcome(p, out)) is not None:
                outcomes[done.name] = done
    todo = [p for p in paths if outcomes[field_name(p)].status == "pending"]

    def result() -> BatchResult:
        return BatchResult(tuple(outcomes.values()), time.perf_counter() - clock.t0,
                           clock.startup_s)

    write_summary(out, result())
    if todo:
        since = time.time()
        try:
            _run_on_cluster(todo, out, settings, outcomes, result, on_progress, clock)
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


@dataclass
class _Clock:
    """When the batch began (``time.perf_counter``, s) and how long its start-up took."""

    t0: float
    startup_s: float = 0.0


def _progress(outcomes: dict[str, FieldOutcome], running: int) -> BatchProgress:
    done = sum(f.status != "pending" for f in outcomes.values())
    failed = sum(f.failed for f in outcomes.values())
    return BatchProgress(len(outcomes), done, running, failed)


#: The glibc setting Dask's nanny gives the workers it spawns, under which every large
#: array is mapped and unmapped anew: a plan then takes about 15 % longer.
TRIM_ENV = "MALLOC_TRIM_THRESHOLD_"


def warm_up() -> str | None:
    """Load the planner and its compiled kernels in this process, by planning a small
    generated field: what a worker's first field would otherwise pay. Returns this
    process's ``MALLOC_TRIM_THRESHOLD_``, if set (see :data:`TRIM_ENV`)."""
    from ..model.generate import GenerateSettings, generate

    settings = PlanSettings()
    plan(generate(GenerateSettings("moons", WARM_UP_ROBOTS, seed=1)),
         replace(settings, schedule=replace(settings.schedule, workers=1)))
    return os.environ.get(TRIM_ENV)


@dataclass
class _Cores:
    """A local cluster's job server and the cores given to it so far: the machine's
    cores less one for each field running (see :class:`~planner.workers.JobServer`)."""

    server: JobServer | None
    cores: int
    workers: int
    given: int = 0

    def fields_left(self, left: int) -> None:
        """``left`` fields are not done: the cores of the workers idle from now on
        go to the fields still running."""
        free = max(0, self.cores - min(self.workers, left))
        if self.server is not None and free > self.given:
            self.server.give(free - self.given)
            self.given = free


def _start_cluster(dd: Any, settings: BatchSettings, fields: int,
                   folder: Path) -> tuple[Any, int, _Cores]:
    """The local cluster (``None`` with a scheduler), the worker processes each
    field's plan may use, and the cores they share. With a scheduler: one process
    per field unless ``settings.cores_per_field``. On a local cluster: one Dask worker
    per field up to ``settings.workers``, and a job server in ``folder`` holding the
    machine's cores less one per running field, from which every field's plan may
    take up to ``settings.cores_per_field`` (default: all the cores) less one; the
    Dask workers are then not daemonic, so that they may start processes. So while
    there are more fields than workers each field's plan runs in its own process,
    and the last ones left running take the cores the others have freed."""
    if settings.scheduler is not None:
        return None, settings.cores_per_field or 1, _Cores(None, 0, 0)
    workers = min(settings.workers, fields)
    cores = max(available_cores(), workers)
    per_field = settings.cores_per_field or cores
    server = JobServer.create(folder, tokens=0)
    config: dict[str, object] = {"distributed.worker.profile.enabled": False,
                                 f"distributed.nanny.pre-spawn-environ.{TRIM_ENV}": None}
    if per_field > 1:
        config["distributed.worker.daemon"] = False
    import dask

    with dask.config.set(config), _unset_env(TRIM_ENV):
        cluster = dd.LocalCluster(n_workers=workers, threads_per_worker=1,
                                  processes=True, dashboard_address=":0",
                                  silence_logs=logging.ERROR,
                                  env={JOBSERVER_ENV: server.path})
    return cluster, per_field, _Cores(server, cores, workers)


@contextlib.contextmanager
def _unset_env(name: str) -> Iterator[None]:
    """``name`` out of this process's environment meanwhile (and so out of the
    processes it spawns): Dask's nanny puts its pre-spawn settings into the client's
    environment, where the next cluster's workers would inherit them."""
    before = os.environ.pop(name, None)
    try:
        yield
    finally:
        if before is not None:
            os.environ[name] = before


def _warm_workers(client: Any, token: str) -> None:
    """:func:`warm_up` on every worker connected now, side by side. A worker lost
    meanwhile hands its warm-up to another; a failed warm-up only costs its first
    field the time, so it is logged and the batch goes on. Workers spawned with
    Dask's ``MALLOC_TRIM_THRESHOLD_`` are named in a warning."""
    addresses = list(client.scheduler_info()["workers"])
    try:
        trims = client.gather([client.submit(warm_up, key=f"warm-{i}-{token}", workers=[a],
                                             allow_other_workers=True, pure=False)
                               for i, a in enumerate(addresses)])
    except Exception as exc:  # noqa: BLE001 - the fields themselves will tell
        log.warning("warming the workers up failed: %s: %s", type(exc).__name__, exc)
        return
    slowed = [f"{a} ({TRIM_ENV}={t})" for a, t in zip(addresses, trims) if t is not None]
    if slowed:
        log.warning("%d of %d workers run with glibc's %s set (Dask's nanny sets it), "
                    "under which plans take about 15 %% longer: %s; start them with "
                    "--no-nanny, or set distributed.nanny.pre-spawn-environ.%s to null "
                    "in their Dask configuration", len(slowed), len(addresses), TRIM_ENV,
                    ", ".join(slowed[:3]) + (", ..." if len(slowed) > 3 else ""), TRIM_ENV)


def _read_texts(todo: list[str | Path],
                outcomes: dict[str, FieldOutcome]) -> dict[str, tuple[str, str]]:
    """name -> (file, its text); a file that cannot be read becomes a malformed field."""
    texts = {}
    for p in todo:
        try:
            texts[field_name(p)] = (str(p), Path(p).read_text(encoding="utf-8"))
        except OSError as exc:
            outcomes[field_name(p)] = FieldOutcome(
                field_name(p), str(p), "malformed",
                reason=f"{p}: cannot read file: {exc.strerror or exc}")
    return texts


def _run_on_cluster(todo: list[str | Path], out: Path, settings: BatchSettings,
                    outcomes: dict[str, FieldOutcome], result: Callable[[], BatchResult],
                    on_progress: Callable[[BatchProgress], None] | None,
                    clock: _Clock) -> None:
    dd = _distributed()
    # Dask logs its cluster's life at INFO; show it only when the planner logs debug.
    quiet = max(logging.getLogger().getEffectiveLevel(), logging.WARNING)
    logging.getLogger("distributed").setLevel(quiet)
    with tempfile.TemporaryDirectory(prefix="fiberpos-batch-") as folder:
        cluster, per_field, cores = _start_cluster(dd, settings, len(todo), Path(folder))
        try:
            try:
                client = dd.Client(settings.scheduler or cluster, set_as_default=False,
                                   timeout=settings.connect_timeout_s)
            except OSError as exc:
                if cluster is not None:
                    cluster.close()
                raise SettingsError("scheduler", settings.scheduler,
                                    f"cannot connect: {exc}") from exc
            _plan_on(dd, client, cluster, todo, out, settings, per_field, cores, outcomes,
                     result, on_progress, clock)
        finally:
            if cores.server is not None:
                cores.server.close()


def _plan_on(dd: Any, client: Any, cluster: Any, todo: list[str | Path], out: Path,
             settings: BatchSettings, per_field: int, cores: _Cores,
             outcomes: dict[str, FieldOutcome], result: Callable[[], BatchResult],
             on_progress: Callable[[BatchProgress], None] | None, clock: _Clock) -> None:
    """Warm the workers up, submit the fields, collect them; then close the client
    (and the local cluster)."""
    token = uuid.uuid4().hex[:8]
    futures: dict = {}
    texts = _read_texts(todo, outcomes)
    try:
        _warm_workers(client, token)
        clock.startup_s = time.perf_counter() - clock.t0
        cores.fields_left(len(texts))
        each = replace(settings.plan,
                       schedule=replace(settings.plan.schedule, workers=per_field))
        # The larger documents (more robots) first, so that no long field starts last.
        futures = {client.submit(plan_text, file, text, each, key=f"plan-{name}-{token}",
                                 retries=settings.retries, pure=False,
                                 priority=len(text)): name
                   for name, (file, text) in texts.items()}
        _collect(dd, client, futures, texts, out, outcomes, result, on_progress, cores)
    except BaseException:
        client.cancel(list(futures), force=True)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _collect(dd: Any, client: Any, futures: dict, texts: dict[str, tuple[str, str]],
             out: Path, outcomes: dict[str, FieldOutcome],
             result: Callable[[], BatchResult],
             on_progress: Callable[[BatchProgress], None] | None, cores: _Cores) -> None:
    """Write each field as its plan comes back, and the summary after each; the
    cores of workers left without a field go to the fields still running."""
    ready = dd.as_completed(list(futures), loop=client.loop)
    left = len(futures)
    while not ready.is_empty():
        for fut in ready.next_batch(block=False):
            left -= 1
            cores.fields_left(left)
            name = futures[fut]
            try:
                planned = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker, beyond retries
                outcomes[name] = replace(outcomes[name], status="crashed",
                                         reason=f"{type(exc).__name__}: {exc}")
            else:
                outcomes[name] = write_field(planned, *texts[name], out)
            fut.release()
            write_summary(out, result())
        if on_progress is not None:
            running = sum(len(v) for v in client.processing().values())
            on_progress(_progress(outcomes, running))
        if not ready.is_empty() and not ready.has_ready():
            time.sleep(POLL_S)
