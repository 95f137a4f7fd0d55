"""Campaigns on a dask.distributed cluster (``--scheduler``): the same bytes as the process
pool, a killed worker that loses and duplicates nothing, one line for a bad scheduler."""

import io
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import dask
import numpy as np
import pytest
from distributed import Client, LocalCluster
from test_campaign import mini_suite

from scenarios import campaign
from scenarios.campaign import CampaignError, load_campaign, run_campaign
from scenarios.cli import main

KEYS = [("A1", 1), ("A1", 2), ("S1", 1), ("S1", 2)]


def _episodes(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "episodes").glob("*.json"))}


def _same_trajectories(a: Path, b: Path) -> None:
    """Logs byte for byte; the .npz by their arrays (a zip member carries its write time)."""
    names = sorted(p.name for p in (a / "trajectories").iterdir())
    assert names == sorted(p.name for p in (b / "trajectories").iterdir()) and names
    for name in names:
        pa, pb = a / "trajectories" / name, b / "trajectories" / name
        if name.endswith(".npz"):
            with np.load(pa) as x, np.load(pb) as y:
                assert sorted(x.files) == sorted(y.files)
                for k in x.files:
                    np.testing.assert_array_equal(x[k], y[k])
        else:
            assert pa.read_bytes() == pb.read_bytes(), name


def test_local_cluster_campaign_is_byte_identical_to_the_process_pool(tmp_path, capsys):
    suite = mini_suite(tmp_path / "suite.json")
    pool, dask_out = tmp_path / "pool", tmp_path / "dask"
    run_campaign("reference", pool, suite, workers=2, unfrozen=True, progress_stream=io.StringIO())
    assert main(["campaign", "--config", "reference", "--out", str(dask_out), "--suite", str(suite), "--unfrozen",
                 "--scheduler", "local:2"]) == 0
    capsys.readouterr()
    assert (dask_out / "episodes.jsonl").read_bytes() == (pool / "episodes.jsonl").read_bytes()
    assert _episodes(dask_out) == _episodes(pool) and len(_episodes(pool)) == 4
    _same_trajectories(pool, dask_out)
    for name in ("summary.json", "table.md", "suite.json"):
        assert (dask_out / name).read_bytes() == (pool / name).read_bytes(), name


@pytest.fixture(scope="module")
def pool_48h(tmp_path_factory) -> Path:
    """The 48-h mini suite's campaign on the process pool, run once for both kill cases."""
    tmp = tmp_path_factory.mktemp("pool48")
    suite = mini_suite(tmp / "suite.json", horizon_h=48.0)
    run_campaign("reference", tmp / "pool", suite, workers=2, unfrozen=True, progress_stream=io.StringIO())
    return tmp / "pool"


@pytest.mark.parametrize("allowed_failures", [3, 0], ids=["rescheduled", "killed-worker"])
def test_a_worker_killed_mid_campaign_loses_and_duplicates_nothing(tmp_path, allowed_failures, pool_48h):
    """One worker SIGKILLed while it runs an episode. With dask's default retries the
    episode is rescheduled and the campaign finishes; with none it stops on KilledWorker
    with one line. Either way --resume ends where an uninterrupted process-pool run does."""
    # 48 h: an episode takes seconds, so the kill lands mid-campaign
    suite = mini_suite(tmp_path / "suite.json", horizon_h=48.0)
    out = tmp_path / "dask"
    with dask.config.set({"distributed.scheduler.allowed-failures": allowed_failures}):
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.CRITICAL)
    with cluster, Client(cluster) as client:
        pids = client.run(os.getpid)
        failure: list[BaseException] = []

        def run() -> None:
            try:
                run_campaign("reference", out, suite, unfrozen=True, scheduler=cluster.scheduler_address,
                             progress_stream=io.StringIO())
            except Exception as exc:  # noqa: BLE001 - any failure is handed to the test thread
                failure.append(exc)

        thread = threading.Thread(target=run)
        thread.start()
        deadline = time.time() + 120
        while time.time() < deadline and not list((out / "episodes").glob("*.json")):
            time.sleep(0.05)  # wait for the first episode to land, then kill a busy worker

        def running_for(dask_worker) -> float:  # nested: pickled by value, not imported by the worker
            """How long the worker's running episode has run, s (inf: none)."""
            tasks = dask_worker.state.tasks
            return min((time.time() - tasks[k].start_time for k in list(dask_worker.active_threads.values())
                        if k in tasks and tasks[k].start_time), default=float("inf"))

        ages = {w: age for w, age in client.run(running_for).items() if age != float("inf")}
        assert ages, "no worker was running an episode"
        youngest = min(ages, key=ages.get)  # the one furthest from its episode's end: the kill lands mid-episode
        os.kill(pids[youngest], signal.SIGKILL)
        before = _episodes(out)
        thread.join(timeout=180)
        assert not thread.is_alive()
    assert 1 <= len(before) < 4
    if allowed_failures == 0:
        assert len(failure) == 1 and isinstance(failure[0], CampaignError), failure
        message = str(failure[0])
        assert "--resume continues" in message and "died" in message and "\n" not in message
    else:
        assert not failure, failure
    run_campaign("reference", out, suite, unfrozen=True, resume=True, scheduler="local:2",
                 progress_stream=io.StringIO())
    _, eps = load_campaign(out)
    assert sorted((e.scenario, e.seed) for e in eps) == KEYS  # each exactly once
    after = _episodes(out)
    assert {k: after[k] for k in before} == before  # the episodes done before the kill, unchanged
    assert (out / "episodes.jsonl").read_bytes() == (pool_48h / "episodes.jsonl").read_bytes()
    assert after == _episodes(pool_48h)


def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(campaign, "CONNECT_TIMEOUT_S", 2)  # refused on every retry: only the timeout ends it
    suite = mini_suite(tmp_path / "suite.json")
    out = tmp_path / "run"
    address = "tcp://127.0.0.1:1"
    assert main(["campaign", "--config", "reference", "--out", str(out), "--suite", str(suite), "--unfrozen",
                 "--scheduler", address]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and address in err and "no dask scheduler answered" in err
    assert not out.exists()


@pytest.mark.parametrize("bad", ["local:0", "local:x", "local:", "local:-2", "foo"])
def test_a_malformed_scheduler_is_one_line(tmp_path, capsys, bad):
    suite = mini_suite(tmp_path / "suite.json")
    out = tmp_path / "run"
    assert main(["campaign", "--config", "reference", "--out", str(out), "--suite", str(suite), "--unfrozen",
                 "--scheduler", bad]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and f"--scheduler {bad}:" in err
    assert not out.exists()


def test_workers_and_scheduler_together_are_refused(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["campaign", "--config", "reference", "--out", str(out), "--unfrozen", "--scheduler", "local:2",
                 "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--workers" in err and "--scheduler" in err
    assert not out.exists()


def test_a_campaign_without_a_scheduler_never_imports_distributed(tmp_path):
    """The pool's campaign runs where the distributed extra is not installed."""
    suite = mini_suite(tmp_path / "suite.json")
    code = ("import sys; from scenarios.cli import main; "
            f"code = main(['campaign', '--config', 'reference', '--out', {str(tmp_path / 'run')!r}, '--suite', "
            f"{str(suite)!r}, '--unfrozen', '--workers', '1']); "
            "print(code, 'distributed' in sys.modules, 'dask' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-3:] == ["0", "False", "False"], out.stdout


def test_a_lost_scheduler_is_one_line_and_resume_completes(tmp_path):
    """A real `dask scheduler` and `dask worker` (dask's own commands, as in the cluster
    recipe); the scheduler is SIGKILLed mid-campaign: the campaign stops with one line,
    keeps what it finished, and --resume on a local cluster completes it."""
    suite = mini_suite(tmp_path / "suite.json", horizon_h=48.0)
    out, sched_file = tmp_path / "dask", tmp_path / "scheduler.json"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "start_new_session": True}
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--port", "0",
                                  "--no-dashboard", "--scheduler-file", str(sched_file)], **quiet)
    worker = None
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not sched_file.exists():
            time.sleep(0.1)
        time.sleep(0.5)  # the file is written whole by the scheduler, but give it its moment
        address = json.loads(sched_file.read_text())["address"]
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                                   "--nthreads", "1", "--no-dashboard"], **quiet)
        proc = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "campaign", "--config", "reference", "--out",
                                 str(out), "--suite", str(suite), "--unfrozen", "--scheduler", address],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 180
        while time.time() < deadline and not list((out / "episodes").glob("*.json")):
            time.sleep(0.05)
        before = _episodes(out)
        os.killpg(scheduler.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=180)
    finally:
        for p in (scheduler, worker):
            if p is not None and p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
    assert proc.returncode == 2, err
    lines = [line for line in err.strip().splitlines() if not line.startswith("[")]  # less the progress lines
    assert len(lines) == 1 and "scheduler was lost" in lines[0] and "--resume continues" in lines[0], err
    assert 1 <= len(before) < 4
    run_campaign("reference", out, suite, unfrozen=True, resume=True, scheduler="local:2",
                 progress_stream=io.StringIO())
    _, eps = load_campaign(out)
    assert sorted((e.scenario, e.seed) for e in eps) == KEYS
    assert {k: v for k, v in _episodes(out).items() if k in before} == before
