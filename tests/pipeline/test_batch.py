"""Batches on a Dask cluster: failure isolation, lost workers, interruption and resume."""
from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from conftest import SCENARIOS, three_doc

from planner.cli import main
from planner.io.export import read_commands
from planner.io.scenario_file import load_scenario, write_scenario
from planner.model.errors import SettingsError
from planner.model.generate import GenerateSettings, generate
from planner.pipeline.batch import BatchSettings, existing_outcome, field_name, run_batch
from planner.verification import verify

distributed = pytest.importorskip("distributed")

#: Generated MOONS fields of 30 that plan in about 0.5-2 s each.
MOONS_SEEDS = (1, 2, 3, 5, 6)


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as c:
        yield c


def _moons(folder: Path, seeds=MOONS_SEEDS, n: int = 30) -> list[Path]:
    paths = []
    for seed in seeds:
        path = folder / f"moons{n}-s{seed}.json"
        write_scenario(generate(GenerateSettings("moons", n, seed=seed)), path)
        paths.append(path)
    return paths


def _bad_fields(folder: Path) -> tuple[Path, Path]:
    malformed = folder / "malformed.json"
    malformed.write_text('{"format": "fiberpos-scenario/1", "robot": {}}')
    doc = three_doc()
    doc["targets"][2].update(x=80.0, y=0.0)  # 30 mm from its base: unreachable
    infeasible = folder / "infeasible.json"
    infeasible.write_text(json.dumps(doc))
    return malformed, infeasible


def _assert_verified(out: Path, path: Path) -> None:
    folder = out / field_name(path)
    assert sorted(p.name for p in folder.iterdir()) == ["commands.csv", "manifest.json",
                                                        "report.json"]
    result = verify(load_scenario(path), read_commands(folder / "commands.csv"))
    assert result.ok, result.violations[:3]


def _no_partials(out: Path) -> None:
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_batch_plans_good_fields_and_records_bad_ones(cluster, tmp_path, capsys):
    good = [SCENARIOS / "headon-2.json", SCENARIOS / "swap-2.json",
            SCENARIOS / "contention-7.json"] + _moons(tmp_path, seeds=(3, 6))
    malformed, infeasible = _bad_fields(tmp_path)
    out = tmp_path / "out"
    code = main(["batch", *map(str, good), str(malformed), str(infeasible), "--out", str(out),
                 "--scheduler", cluster.scheduler_address, "-q"])
    assert code == 1  # some fields failed
    summary = json.loads((out / "summary.json").read_text())
    status = {f["name"]: f for f in summary["fields"]}
    assert len(status) == 7 and summary["complete"] is False
    for path in good:
        assert status[field_name(path)]["status"] == "complete"
        _assert_verified(out, path)
    assert status["malformed"]["status"] == "malformed"
    assert "malformed.json" in status["malformed"]["reason"]
    assert not (out / "malformed").exists()
    # verified but incomplete: outputs written, the reason names the unreached kind
    assert status["infeasible"]["status"] == "incomplete"
    assert "1 of 3 targets unreached (unreachable x1)" == status["infeasible"]["reason"]
    _assert_verified(out, infeasible)
    rows = (out / "summary.csv").read_text().splitlines()
    assert rows[0].startswith("name,file,status,n,") and len(rows) == 8
    _no_partials(out)


def test_a_lost_worker_loses_no_finished_field(cluster, tmp_path):
    paths = _moons(tmp_path)
    out = tmp_path / "out"
    client = distributed.Client(cluster, set_as_default=False)
    pids = list(client.run(os.getpid).values())
    box: dict = {}
    runner = threading.Thread(target=lambda: box.update(result=run_batch(
        paths, out, BatchSettings(scheduler=cluster.scheduler_address))))
    runner.start()
    deadline = time.monotonic() + 60
    while not any((out / field_name(p) / "report.json").exists() for p in paths):
        assert time.monotonic() < deadline, "no field finished"
        time.sleep(0.05)
    finished = {p: (out / field_name(p) / "report.json").stat().st_mtime_ns
                for p in paths if (out / field_name(p) / "report.json").exists()}
    os.kill(pids[0], signal.SIGKILL)  # a worker dies, probably mid-field
    runner.join(180)
    client.close()
    result = box["result"]
    assert result.ok, [(f.name, f.status, f.reason) for f in result.fields]
    for p, mtime in finished.items():  # not lost, not redone
        assert (out / field_name(p) / "report.json").stat().st_mtime_ns == mtime
    for p in paths:
        _assert_verified(out, p)
    _no_partials(out)


@pytest.mark.slow
def test_interrupted_batch_resumes_without_redoing_fields(tmp_path):
    # Fields of 80 (about 1 s each): of 30 (0.2 s) the batch could finish them all
    # before the interrupt arrives.
    paths = _moons(tmp_path, n=80)
    # Compile (and cache) the kernels first: on a clean checkout the batch's first
    # field would compile them, and the others then finish before the interrupt.
    assert main(["plan", str(paths[0]), "--out", str(tmp_path / "warm"), "-q"]) == 0
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "planner.cli", "batch", *map(str, paths), "--out", str(out),
           "--workers", "1", "-q"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 90
    # Interrupt once the first field (in whatever order they run) is written.
    while not any((out / field_name(p) / "report.json").exists() for p in paths):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == 130
    _no_partials(out)
    before = {}
    for p in paths:  # every field folder is whole; the others do not exist
        done = existing_outcome(p, out)
        folder = out / field_name(p)
        assert (done is not None) == folder.exists()
        if done is not None:
            before[p] = (folder / "report.json").stat().st_mtime_ns
    assert 1 <= len(before) < len(paths)
    summary = json.loads((out / "summary.json").read_text())
    assert sum(f["status"] == "complete" for f in summary["fields"]) == len(before)
    code = main(["batch", *map(str, paths), "--out", str(out), "--workers", "1", "--resume",
                 "-q"])
    assert code == 0
    fields = {f["name"]: f for f in json.loads((out / "summary.json").read_text())["fields"]}
    for p in paths:
        _assert_verified(out, p)
        assert fields[field_name(p)]["resumed"] is (p in before)
    for p, mtime in before.items():
        assert (out / field_name(p) / "report.json").stat().st_mtime_ns == mtime
    _no_partials(out)


def test_a_batch_of_fewer_fields_than_workers_plans_the_same_table(tmp_path, caplog):
    """One field on two local workers plans on both cores (one Dask worker, two
    processes) and writes the same bytes as the field planned alone; the start-up
    (cluster and warm-up) is a part of the batch's time, and recorded. The local
    workers run without Dask's MALLOC_TRIM_THRESHOLD_ (no warning of it)."""
    path = _moons(tmp_path, seeds=(5,))[0]
    out = tmp_path / "out"
    with caplog.at_level(logging.WARNING):
        result = run_batch([path], out, BatchSettings(workers=2))
    assert result.ok and 0 < result.startup_s < result.wall_time_s
    assert "MALLOC_TRIM_THRESHOLD_" not in caplog.text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["startup_s"] == round(result.startup_s, 3)
    alone = tmp_path / "alone"
    assert main(["plan", str(path), "--out", str(alone), "--workers", "1", "-q"]) == 0
    assert (alone / "commands.csv").read_bytes() == \
        (out / field_name(path) / "commands.csv").read_bytes()


def test_batch_misuse_is_refused_before_any_work(tmp_path, capsys):
    a = tmp_path / "a" / "f.json"
    b = tmp_path / "b" / "f.json"
    with pytest.raises(SettingsError, match="share these names"):
        run_batch([a, b], tmp_path / "out")
    with pytest.raises(SettingsError, match="workers"):
        BatchSettings(workers=0)
    with pytest.raises(SettingsError, match="cores_per_field"):
        BatchSettings(cores_per_field=0)
    assert main(["batch", str(a), "--out", str(tmp_path / "o"), "--workers", "3",
                 "--scheduler", "tcp://x:1"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err
    a.parent.mkdir()
    a.write_text("{}")
    with pytest.raises(SettingsError, match="scheduler 'tcp://127.0.0.1:9': cannot connect"):
        run_batch([a], tmp_path / "o", BatchSettings(scheduler="tcp://127.0.0.1:9",
                                                     connect_timeout_s=0.5))


def test_planning_does_not_need_dask():
    code = ("import sys, planner; from planner.cli import main; "
            "main(['plan', sys.argv[1], '--out', sys.argv[2], '-q']); "
            "assert 'distributed' not in sys.modules and 'dask' not in sys.modules")
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-c", code, str(SCENARIOS / "headon-2.json"), tmp],
                       check=True)


@pytest.fixture()
def external_cluster(tmp_path):
    """A real ``dask scheduler`` and two ``dask worker`` processes (nannies), started
    in a working directory of their own that shares nothing with the client's."""
    where = Path(tempfile.mkdtemp(prefix="dask-elsewhere-"))
    address_file = where / "scheduler.json"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    scheduler = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--port", "0",
         "--dashboard-address", ":0", "--scheduler-file", str(address_file)],
        cwd=where, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while not address_file.exists():
        assert time.monotonic() < deadline and scheduler.poll() is None, "no scheduler"
        time.sleep(0.1)
    time.sleep(0.2)
    address = json.loads(address_file.read_text())["address"]
    workers = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "2",
         "--nthreads", "1", "--dashboard-address", ":0", "--local-directory", str(where)],
        cwd=where, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = distributed.Client(address, set_as_default=False, timeout=30)
    client.wait_for_workers(2, timeout=60)
    try:
        yield address, client, where
    finally:
        client.close()
        for proc in (workers, scheduler):
            proc.terminate()
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_an_external_cluster_returns_plans_that_the_client_writes(external_cluster, tmp_path,
                                                                 caplog):
    """Workers started elsewhere plan and hand back; the client writes complete,
    verified folders (nothing appears in the workers' directory); a worker killed
    mid-field loses nothing; a resumed batch keeps what was done; a field's table is
    byte-identical to the same field planned alone. The workers' nannies set
    MALLOC_TRIM_THRESHOLD_, which the batch warns of, naming the setting to change."""
    address, client, where = external_cluster
    paths = _moons(tmp_path, n=80)
    out = tmp_path / "out"
    pids = list(client.run(os.getpid).values())
    box: dict = {}
    runner = threading.Thread(target=lambda: box.update(result=run_batch(
        paths, out, BatchSettings(scheduler=address))))
    caplog.set_level(logging.WARNING)
    runner.start()
    time.sleep(1.0)
    os.kill(pids[0], signal.SIGKILL)        # a worker dies, probably mid-field
    runner.join(240)
    result = box["result"]
    assert "pre-spawn-environ.MALLOC_TRIM_THRESHOLD_ to null" in caplog.text
    assert result.ok, [(f.name, f.status, f.reason) for f in result.fields]
    for p in paths:
        _assert_verified(out, p)
    assert not list(where.rglob("commands.csv")) and not list(where.rglob("report.json"))
    alone = tmp_path / "alone"
    assert main(["plan", str(paths[0]), "--out", str(alone), "--workers", "2", "-q"]) == 0
    assert (alone / "commands.csv").read_bytes() == \
        (out / field_name(paths[0]) / "commands.csv").read_bytes()
    # resumed: nothing planned again, every field reported as resumed
    mtimes = {p: (out / field_name(p) / "report.json").stat().st_mtime_ns for p in paths}
    again = run_batch(paths, out, BatchSettings(scheduler=address, resume=True))
    assert again.ok and all(f.resumed for f in again.fields)
    assert mtimes == {p: (out / field_name(p) / "report.json").stat().st_mtime_ns
                      for p in paths}
