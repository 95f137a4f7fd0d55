"""``tep-asm report`` and ``tep-asm study validator`` through the CLI: the whole report from
campaigns in one command, and bad input refused in one line with nothing half-written."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest
from report_support import ROOT, tiny_campaigns


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=900)


def test_report_renders_tables_figures_and_viewer(tmp_path_factory, tmp_path):
    dirs = tiny_campaigns(tmp_path_factory)
    out = tmp_path / "report"
    proc = run("report", str(dirs["baseline"]), str(dirs["reference"]), str(dirs["scripted"]), "--out", str(out),
               "--replicates", "200")
    assert proc.returncode == 0, proc.stderr
    for name in ("headline", "contrasts", "target_deviation", "confusion"):
        assert (out / "tables" / f"{name}.md").stat().st_size > 0 and (out / "tables" / f"{name}.csv").exists()
    assert (out / "index.html").exists() and json.loads((out / "report.json").read_text())["campaigns"]
    assert len(list((out / "figures" / "overlay").glob("*.png"))) == 3  # S1, A1, Q1 at seed 1
    assert list((out / "figures").glob("comparison_*.png")) and list((out / "figures").glob("comparison_*.svg"))
    assert "| scripted |" in proc.stdout
    # a second report replaces the first whole
    again = run("report", str(dirs["baseline"]), str(dirs["reference"]), "--out", str(out), "--replicates", "200")
    assert again.returncode == 0, again.stderr
    assert not (out / "figures" / "scripted").exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no staging left


def _refused(proc, *words):
    assert proc.returncode == 2, proc.stdout + proc.stderr
    line = proc.stderr.strip()
    assert len(line.splitlines()) == 1, line
    for w in words:
        assert w in line, line


def test_report_refuses_bad_input(tmp_path_factory, tmp_path):
    dirs = tiny_campaigns(tmp_path_factory)
    out = tmp_path / "out"
    empty = tmp_path / "empty"
    empty.mkdir()
    _refused(run("report", str(empty), "--out", str(out)), "empty")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("not a campaign")
    _refused(run("report", str(foreign), "--out", str(out)), "manifest.json")
    other = tmp_path / "other-suite"
    shutil.copytree(dirs["baseline"], other)
    manifest = json.loads((other / "manifest.json").read_text())
    manifest.update(suite="another", suite_sha256="0" * 64, config="reference")
    (other / "manifest.json").write_text(json.dumps(manifest))
    jsonl = other / "episodes.jsonl"  # a whole campaign of another configuration, not a mixed one
    jsonl.write_text(jsonl.read_text().replace('"config":"baseline"', '"config":"reference"'))
    _refused(run("report", str(other), "--out", str(out)), "suite.json", "hashes to")  # its copy of the suite
    (other / "suite.json").unlink()  # now a campaign from before the copies: its suite is unknown
    _refused(run("report", str(dirs["baseline"]), str(other), "--out", str(out)), "different suites")
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("mine")
    _refused(run("report", str(dirs["baseline"]), "--out", str(busy)), "not empty")
    assert (busy / "keep.txt").read_text() == "mine"
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_study_command(tmp_path_factory, tmp_path):
    dirs = tiny_campaigns(tmp_path_factory)
    proc = run("study", "validator", "--campaign", str(dirs["scripted"]), "--horizons", "2,6", "--floors", "50,300",
               "--out", str(tmp_path / "study"))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "study" / "study.png").exists() and "reproduced" in proc.stdout and "INCONSISTENT" not in proc.stdout
    _refused(run("study", "validator", "--campaign", str(dirs["scripted"]), "--horizons", "2,x"), "--horizons")
    _refused(run("study", "validator", "--campaign", str(dirs["baseline"])), "baseline")


@pytest.mark.slow
def test_quickstart_runs_compares_reports_and_says_where_to_look(tmp_path):
    """The README's first command, on a three-scenario 6-h copy of the benchmark: both
    campaigns, the comparison and the report, and the last line names the viewer."""
    from report_support import tiny_suite

    suite = tiny_suite(tmp_path / "suite.json")
    out = run("quickstart", "--out", str(tmp_path / "runs"), "--suite", str(suite), "--unfrozen", "--workers", "1")
    assert out.returncode == 0, out.stderr[-2000:]
    index = tmp_path / "runs" / "report" / "index.html"
    assert index.is_file() and out.stdout.strip().splitlines()[-1].endswith(str(index))
    assert "reference vs baseline: 1 episodes held only by the reference" in out.stdout
    for c in ("baseline", "reference"):
        assert (tmp_path / "runs" / c / "summary.json").is_file()
