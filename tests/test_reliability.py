"""Fault injection (docs/reliability.md): bad input on every command, concurrent starts on
one directory, SIGKILL of a campaign and of a worker, stale temporaries, a full
filesystem, the umask. Each bad input gets one line, exit 2, and leaves the directory as
it was."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scenarios.campaign import BENCHMARK, load_campaign
from scenarios.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _suite(path: Path, *, ids=("A1",), horizon_h=1.0, seeds=(1,), edit=None) -> Path:
    """A copy of the benchmark cut to ``ids`` (edited as raw JSON by ``edit``)."""
    suite = json.loads(BENCHMARK.read_text())
    suite.update(name="reliability", horizon_h=horizon_h, seeds=list(seeds))
    suite["scenarios"] = [s for s in suite["scenarios"] if s["id"] in ids]
    for s in suite["scenarios"]:  # keep every event inside the short horizon
        s["disturbances"] = [{**d, "onset_h": min(d.get("onset_h", 0.0), horizon_h / 2)} for d in s["disturbances"]]
        s["setpoints"] = [{**c, "time_h": min(c.get("time_h", 0.0), horizon_h / 2)} for c in s["setpoints"]]
    if edit is not None:
        edit(suite)
    path.write_text(json.dumps(suite))
    return path


def _listing(d: Path) -> list[tuple[str, int]]:
    return sorted((str(p.relative_to(d)), p.stat().st_size if p.is_file() else -1) for p in d.rglob("*"))


def _text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _set(key, value):
    return lambda s: s.update({key: value})


def _first(key, value, where="disturbances"):
    return lambda s: s["scenarios"][0][where][0].update({key: value})


# (name, how to build the arguments in a fresh folder); each must exit 2 with one line
def _bad_cases(tmp: Path, campaign: Path) -> dict[str, list[str]]:
    out = str(tmp / "out")
    made = iter(range(1000))

    def suite(**kw) -> str:  # one file per case: the cases are built before any runs
        return str(_suite(tmp / f"suite{next(made)}.json", ids=("S1",), **kw))

    return {
        "missing suite": ["campaign", "--config", "baseline", "--out", out, "--suite", str(tmp / "none.json")],
        "malformed suite": ["campaign", "--config", "baseline", "--out", out, "--suite", str(_text(tmp / "m.json", "{"))],
        "NaN magnitude": ["campaign", "--config", "baseline", "--out", out, "--unfrozen",
                          "--suite", suite(edit=_first("magnitude", float("nan")))],
        "NaN horizon": ["campaign", "--config", "baseline", "--out", out, "--unfrozen",
                        "--suite", suite(edit=_set("horizon_h", float("nan")))],
        "horizon too long": ["campaign", "--config", "baseline", "--out", out, "--unfrozen",
                             "--suite", suite(edit=_set("horizon_h", 1e6))],
        "seed 0": ["campaign", "--config", "baseline", "--out", out, "--unfrozen", "--suite", suite(seeds=(0,))],
        "negative seed": ["campaign", "--config", "baseline", "--out", out, "--unfrozen", "--suite", suite(seeds=(-3,))],
        "no seeds": ["campaign", "--config", "baseline", "--out", out, "--unfrozen", "--suite", suite(seeds=())],
        "duplicate seeds": ["campaign", "--config", "baseline", "--out", out, "--unfrozen", "--suite", suite(seeds=(1, 1))],
        "no scenarios": ["campaign", "--config", "baseline", "--out", out, "--unfrozen",
                         "--suite", suite(edit=_set("scenarios", []))],
        "infinite onset": ["campaign", "--config", "baseline", "--out", out, "--unfrozen",
                           "--suite", suite(edit=_first("onset_h", float("inf")))],
        "onset beyond the horizon": ["campaign", "--config", "baseline", "--out", out, "--unfrozen",
                                     "--suite", suite(edit=_first("onset_h", 5.0))],
        "--out is a file": ["campaign", "--config", "baseline", "--out", str(_text(tmp / "f.txt", "x")),
                            "--unfrozen", "--suite", suite()],
        "--workers 0": ["campaign", "--config", "baseline", "--out", out, "--workers", "0", "--unfrozen",
                        "--suite", suite()],
        "--workers -1": ["campaign", "--config", "baseline", "--out", out, "--workers", "-1", "--unfrozen",
                         "--suite", suite()],
        "calibrate --workers 0": ["calibrate", "--workers", "0", "--suite", suite()],
        "compare A A": ["compare", str(campaign), str(campaign)],
        "compare --replicates 0": ["compare", str(campaign), str(campaign), "--replicates", "0"],
        "report --replicates -1": ["report", str(campaign), "--out", out, "--replicates", "-1"],
        "study --horizons inf": ["study", "validator", "--campaign", str(campaign), "--horizons", "inf"],
        "study --horizons below a scan": ["study", "validator", "--campaign", str(campaign), "--horizons", "0.0001"],
        "study --out is a file": ["study", "validator", "--campaign", str(campaign), "--out", str(tmp / "f.txt")],
        "stub-provider --port 0": ["stub-provider", "--port", "0"],
        "stub-provider --port 70000": ["stub-provider", "--port", "70000"],
        "simulate --hours 1e9": ["simulate", "--hours", "1e9"],
        "initial-state true": ["simulate", "--initial-state", str(_text(tmp / "x0.json", '{"reactor_pressure_true": true}'))],
        "whatif --horizon-h 1000": ["whatif", "--scenario", "S1", "--at", "3", "--action", '{"kind": "none"}',
                                    "--horizon-h", "1000"],
        "whatif --shadow-step-s 5": ["whatif", "--scenario", "S1", "--at", "3", "--action", '{"kind": "none"}',
                                     "--shadow-step-s", "5"],
        "bench --hours 0": ["bench", "--hours", "0"],
        "bench --repeats 0": ["bench", "--repeats", "0"],
        "bench --report of no campaign": ["bench", "--report", str(tmp), str(campaign)],
        "shadow-step of an unsupervised campaign": ["study", "shadow-step", "--campaign", str(campaign)],
        "shadow-step --horizon-h 0": ["study", "shadow-step", "--campaign", str(campaign), "--horizon-h", "0"],
        "shadow-step --limit 0": ["study", "shadow-step", "--campaign", str(campaign), "--limit", "0"],
        "detection --fdi-threshold -1": ["study", "detection", "--out", out, "--fdi-threshold", "-1"],
        "detection --fdi-false-alarm 0": ["study", "detection", "--out", out, "--fdi-false-alarm", "0"],
        "detection --fdi-odds 0.5": ["study", "detection", "--out", out, "--matrix", "--fdi-odds", "0.5"],
        "detection --fdi-quiet-pace -0.1": ["study", "detection", "--out", out, "--matrix", "--fdi-quiet-pace", "-0.1"],
        "detection --fdi-tags unknown": ["study", "detection", "--out", out, "--matrix",
                                         "--fdi-tags", "reactor_pressure,no_such_tag"],
        "detection --fdi-tags analyzer": ["study", "detection", "--out", out, "--fdi-tags", "product_g"],
        "detection --fdi-valves unknown": ["study", "detection", "--out", out, "--fault-free", "--fdi-valves", "purge"],
        "detection --workers 0": ["study", "detection", "--out", out, "--matrix", "--workers", "0"],
        "detection --matrix-idv 29": ["study", "detection", "--out", out, "--matrix", "--matrix-idv", "0,29"],
        "detection --matrix-idv x": ["study", "detection", "--out", out, "--matrix", "--matrix-idv", "x"],
        "detection --matrix-idv without --matrix": ["study", "detection", "--out", out, "--matrix-idv", "1"],
        "detection --out is a file": ["study", "detection", "--out", str(tmp / "f.txt"), "--matrix"],
    }


@pytest.fixture(scope="module")
def tiny_campaign(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tiny")
    out = root / "baseline"
    assert main(["campaign", "--config", "baseline", "--out", str(out), "--unfrozen", "--workers", "1",
                 "--suite", str(_suite(root / "s.json"))]) == 0
    return out


def test_every_bad_input_is_one_line_exit_2_and_changes_nothing(tmp_path, tiny_campaign, capsys):
    cases = _bad_cases(tmp_path, tiny_campaign)
    capsys.readouterr()
    failures = []
    for name, argv in cases.items():
        before, before_campaign = _listing(tmp_path), _listing(tiny_campaign)
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's own refusals
            code = exc.code
        err = capsys.readouterr().err.strip().splitlines()
        if code != 2 or len(err) != 1 or _listing(tmp_path) != before or _listing(tiny_campaign) != before_campaign:
            failures.append(f"{name}: exit {code}, stderr {err!r}")
    assert not failures, "\n".join(failures)


def test_a_port_in_use_is_one_line(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["stub-provider", "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--port" in err[0]


# --- the campaign lock ----------------------------------------------------------------------
def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "scenarios.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(predicate, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_a_second_campaign_on_a_locked_directory_is_refused_naming_the_holder(tmp_path):
    # 18 episodes on one worker: still running while two more campaigns start and are refused
    suite = _suite(tmp_path / "s.json", ids=("A1", "S1", "Q1", "A2", "S2", "Q2"), horizon_h=48.0, seeds=(1, 2, 3))
    out = tmp_path / "c"
    first = _start("campaign", "--config", "baseline", "--out", str(out), "--unfrozen", "--suite", str(suite),
                   "--workers", "1")
    _wait_for(lambda: (out / "manifest.json").exists())
    for argv in (["--config", "reference"], ["--config", "baseline", "--resume"]):
        assert first.poll() is None, "the first campaign ended before the second started: make it longer"
        second = subprocess.run([sys.executable, "-m", "scenarios.cli", "campaign", *argv, "--out", str(out),
                                 "--unfrozen", "--suite", str(suite)], cwd=ROOT, capture_output=True, text=True)
        assert second.returncode == 2, second.stderr
        err = second.stderr.strip().splitlines()
        assert len(err) == 1 and "locked" in err[0] and f'"pid": {first.pid}' in err[0]
    assert first.wait(timeout=600) == 0, first.stderr
    manifest, episodes = load_campaign(out)
    assert manifest.config == "baseline" and len(episodes) == 18 and {e.config for e in episodes} == {"baseline"}
    assert not (out / ".lock").exists()  # released cleanly


def test_a_stale_lock_is_taken_over_and_said(tmp_path, capsys):
    out = tmp_path / "c"
    out.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (out / ".lock").write_text(json.dumps({"pid": int(dead.stdout), "host": "here"}))
    assert main(["campaign", "--config", "baseline", "--out", str(out), "--unfrozen", "--workers", "1",
                 "--suite", str(_suite(tmp_path / "s.json"))]) == 0
    assert "taking over the lock" in capsys.readouterr().err and not (out / ".lock").exists()


def test_a_directory_that_mixes_two_campaigns_is_refused(tiny_campaign, tmp_path):
    import shutil

    mixed = tmp_path / "mixed"
    shutil.copytree(tiny_campaign, mixed)
    lines = (mixed / "episodes.jsonl").read_text().splitlines()
    lines[0] = lines[0].replace('"config":"baseline"', '"config":"reference"')
    (mixed / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(Exception, match="mixes two campaigns"):
        load_campaign(mixed)
    ep = next((mixed / "episodes").glob("*.json"))
    ep.write_text(ep.read_text().replace('"config":"baseline"', '"config":"reference"'))
    assert main(["campaign", "--config", "baseline", "--out", str(mixed), "--resume", "--unfrozen",
                 "--suite", str(_suite(tmp_path / "s.json"))]) == 2


# --- processes that die ---------------------------------------------------------------------
def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(p.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads the process table from /proc")
def test_after_sigkill_of_the_campaign_no_process_of_it_is_alive_a_second_later(tmp_path):
    out = tmp_path / "c"
    # 18 episodes: long enough that the campaign is still running when it is killed (a
    # 48-h baseline episode takes well under a second now)
    suite = _suite(tmp_path / "s.json", ids=("A1", "S1", "Q1", "A2", "S2", "Q2"), horizon_h=48.0, seeds=(1, 2, 3))
    proc = _start("campaign", "--config", "baseline", "--out", str(out), "--unfrozen", "--suite", str(suite))
    _wait_for(lambda: len(_children(proc.pid)) >= 2)  # the pool's workers are up
    _wait_for(lambda: any((out / "episodes").glob("*.json")))  # and working
    workers = _children(proc.pid)
    assert len(list((out / "episodes").glob("*.json"))) < 18, "the campaign ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(1.0)
    assert workers and not [w for w in workers if _alive(w)]
    before = _listing(out)
    time.sleep(1.0)
    assert _listing(out) == before  # nothing writes into the directory any more


def test_resume_removes_stale_temporaries_and_completes(tiny_campaign, tmp_path):
    import shutil

    c = tmp_path / "c"
    shutil.copytree(tiny_campaign, c)
    (c / "episodes" / "A1_seed1.json").unlink()
    stale = [c / ".episodes.jsonl.x1y2.tmp", c / "trajectories" / ".A1_seed1.npz.123.tmp.npz",
             c / "episodes" / ".A1_seed1.json.abc.tmp"]
    for p in stale:
        p.write_text("partial")
    assert main(["campaign", "--config", "baseline", "--out", str(c), "--resume", "--unfrozen", "--workers", "1",
                 "--suite", str(_suite(tmp_path / "s.json"))]) == 0
    assert not [p for p in stale if p.exists()]
    assert (c / "episodes.jsonl").read_bytes() == (tiny_campaign / "episodes.jsonl").read_bytes()


@pytest.mark.slow
def test_a_campaign_killed_five_times_resumes_to_the_uninterrupted_result(tmp_path):
    """The whole benchmark under the baseline, SIGKILLed at random moments (of the main
    process, or of one of its workers) and resumed each time, ends byte-identical to one
    uninterrupted run."""
    import random

    rng = random.Random(20261216)
    whole = tmp_path / "whole"
    assert subprocess.run([sys.executable, "-m", "scenarios.cli", "campaign", "--config", "baseline", "--out",
                           str(whole)], cwd=ROOT, capture_output=True).returncode == 0
    out = tmp_path / "killed"
    def done() -> int:
        return len(list((out / "episodes").glob("*.json")))

    for i in range(5):
        before = done()
        proc = _start("campaign", "--config", "baseline", "--out", str(out), "--resume")
        # killed while it works: after its next episode, at a random moment within a second
        # (a 48-h baseline episode takes well under a second, the whole campaign seconds)
        _wait_for(lambda: done() > before or proc.poll() is not None)
        time.sleep(rng.uniform(0.0, 1.0))
        assert proc.poll() is None, "the campaign ended before it was killed"
        target = proc.pid
        if i % 2 and _children(proc.pid):
            target = rng.choice(_children(proc.pid))  # a worker: the campaign stops, naming it
        os.kill(target, signal.SIGKILL)
        proc.wait(timeout=120)
    final = subprocess.run([sys.executable, "-m", "scenarios.cli", "campaign", "--config", "baseline", "--out",
                            str(out), "--resume"], cwd=ROOT, capture_output=True, text=True)
    assert final.returncode == 0, final.stderr
    assert (out / "episodes.jsonl").read_bytes() == (whole / "episodes.jsonl").read_bytes()


# --- a full disk and the umask --------------------------------------------------------------
@pytest.fixture
def small_disk(tmp_path):
    """A 96-KiB tmpfs, where this test may mount one (root on Linux)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root and mount)")
    yield mnt
    subprocess.run(["umount", str(mnt)], capture_output=True)


def test_a_full_disk_is_one_line_and_leaves_nothing_half_written(small_disk, tmp_path, capsys):
    suite = _suite(tmp_path / "s.json", horizon_h=48.0)  # its trajectory alone outgrows the disk
    out = small_disk / "c"
    code = main(["campaign", "--config", "baseline", "--out", str(out), "--unfrozen", "--workers", "1",
                 "--suite", str(suite)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no space left" in err[-1] and "bytes" in err[-1]
    assert not list(small_disk.rglob(".*.tmp*"))  # no temporary left
    for p in out.rglob("*.json"):
        json.loads(p.read_text())  # every file there is whole
    code = main(["simulate", "--hours", "1", "--out", str(small_disk / "run.csv")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "run.csv" in err[0] and not (small_disk / "run.csv").exists()


def test_atomic_files_follow_the_umask(tmp_path):
    from tep_casadi.files import atomic_write

    old = os.umask(0o027)
    try:
        atomic_write(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert oct((tmp_path / "a.txt").stat().st_mode & 0o777) == "0o640"
