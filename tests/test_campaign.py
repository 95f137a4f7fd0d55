"""Campaigns: atomic, resumable episodes; refusals that overwrite nothing; compare."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scenarios.calibrate import calibrate
from scenarios.campaign import BENCHMARK, CampaignError, load_campaign, run_campaign
from scenarios.cli import main
from scenarios.compare import compare


def mini_suite(path: Path, horizon_h: float = 6.0, name: str = "mini") -> Path:
    suite = {"name": name, "horizon_h": horizon_h, "seeds": [1, 2], "scenarios": [
        {"id": "A1", "class": "A", "description": "random feed composition", "diagnosis": ["none"],
         "disturbances": [{"channel": 8, "magnitude": 1.0, "onset_h": 0.5}]},
        {"id": "S1", "class": "S", "description": "A/C ratio step", "diagnosis": ["feed_composition_upset"],
         "disturbances": [{"channel": 1, "magnitude": 1.0, "onset_h": 0.5}]},
    ]}
    path.write_text(json.dumps(suite))
    return path


def test_campaign_compare_and_refusals(tmp_path, capsys):
    suite = mini_suite(tmp_path / "suite.json")
    with pytest.raises(CampaignError, match="frozen manifest"):
        run_campaign("baseline", tmp_path / "b", suite)
    assert not (tmp_path / "b").exists()  # nothing written
    sb = run_campaign("baseline", tmp_path / "b", suite, workers=2, unfrozen=True)
    sr = run_campaign("reference", tmp_path / "r", suite, workers=2, unfrozen=True)
    assert sb.unfrozen and sb.n == 4 and sb.in_constraint == 2 and sb.trips == 2
    assert sr.in_constraint == 4
    man, eps = load_campaign(tmp_path / "b")
    assert man.config == "baseline" and [e.scenario for e in eps] == ["A1", "A1", "S1", "S1"]
    first = json.loads((tmp_path / "b" / "episodes.jsonl").read_text().splitlines()[0])
    for key in ("scenario", "class", "seed", "config", "success", "trip", "trip_reason", "time_to_trip_h",
                "shutdown_ordered"):
        assert key in first
    assert (tmp_path / "b" / "table.md").read_text().startswith("| Configuration")
    import numpy as np

    traj = np.load(tmp_path / "b" / "trajectories" / "S1_seed1.npz")
    assert traj["xmeas"].shape[1] == 41 and traj["true"].shape[1] == len(traj["true_names"])
    assert traj["time_h"][0] == pytest.approx(0.1) and traj["time_h"][-1] == pytest.approx(eps[2].time_to_trip_h)
    result = compare(tmp_path / "r", tmp_path / "b", replicates=200)
    assert (result["n"], result["b"], result["c"]) == (4, 2, 0) and result["delta"] == 0.5
    assert result["campaign_a"]["config"] == "reference" and result["campaign_b"]["config"] == "baseline"
    assert set(result["by_class"]) == {"A", "S"} and result["by_class"]["S"]["b"] == 2

    # the same directory again without --resume, or for another config: refused, untouched
    before = (tmp_path / "b" / "episodes.jsonl").read_bytes()
    with pytest.raises(CampaignError, match="--resume"):
        run_campaign("baseline", tmp_path / "b", suite, unfrozen=True)
    with pytest.raises(CampaignError, match="config"):
        run_campaign("reference", tmp_path / "b", suite, unfrozen=True, resume=True)
    other = mini_suite(tmp_path / "other.json", horizon_h=5.0, name="other")
    with pytest.raises(CampaignError, match="suite hash"):
        run_campaign("baseline", tmp_path / "b", other, unfrozen=True, resume=True)
    assert (tmp_path / "b" / "episodes.jsonl").read_bytes() == before

    # compare refuses different suites and truncated records
    run_campaign("baseline", tmp_path / "o", other, unfrozen=True)
    with pytest.raises(CampaignError, match="different suites"):
        compare(tmp_path / "o", tmp_path / "r")
    lines = (tmp_path / "r" / "episodes.jsonl").read_text().splitlines()
    (tmp_path / "r" / "episodes.jsonl").write_text("\n".join(lines[:-1] + [lines[-1][: len(lines[-1]) // 2]]))
    capsys.readouterr()  # the campaigns' progress lines
    assert main(["compare", str(tmp_path / "r"), str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "line 4 is truncated" in err and len(err.strip().splitlines()) == 1
    assert main(["campaign", "--config", "scripted-ish", "--out", str(tmp_path / "z")]) == 2
    assert "unknown config" in capsys.readouterr().err and not (tmp_path / "z").exists()


def test_the_manifest_records_the_blas_and_a_resume_under_another_says_so(tmp_path):
    import io

    from threadpoolctl import threadpool_info

    suite = json.loads(mini_suite(tmp_path / "suite.json", horizon_h=1.0).read_text())
    suite["seeds"], suite["scenarios"] = [1], suite["scenarios"][:1]
    (tmp_path / "suite.json").write_text(json.dumps(suite))
    run_campaign("baseline", tmp_path / "b", tmp_path / "suite.json", workers=1, unfrozen=True)
    blas = json.loads((tmp_path / "b" / "manifest.json").read_text())["blas"]
    loaded = next(lib for lib in threadpool_info() if lib["user_api"] == "blas")
    assert (blas["library"], blas["architecture"]) == (loaded["internal_api"], loaded["architecture"])
    # the same kernels: resumed without a word; others (as another machine's, or another
    # OPENBLAS_CORETYPE): resumed, with one line saying the bytes will match neither run's
    quiet = io.StringIO()
    run_campaign("baseline", tmp_path / "b", tmp_path / "suite.json", resume=True, unfrozen=True,
                 progress_stream=quiet)
    assert "BLAS" not in quiet.getvalue()
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    manifest["blas"]["architecture"] = "ElsewhereLake"
    (tmp_path / "b" / "manifest.json").write_text(json.dumps(manifest))
    told = io.StringIO()
    run_campaign("baseline", tmp_path / "b", tmp_path / "suite.json", resume=True, unfrozen=True,
                 progress_stream=told)
    line = next(l for l in told.getvalue().splitlines() if "BLAS" in l)
    assert "ElsewhereLake" in line and str(loaded["architecture"]) in line and "match neither" in line


def test_sigkill_then_resume_loses_and_duplicates_nothing(tmp_path):
    # 48 h: each episode lasts long enough (under a second now) for the kill to land mid-campaign
    suite = mini_suite(tmp_path / "suite.json", horizon_h=48.0)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "scenarios.cli", "campaign", "--config", "reference", "--out", str(out),
           "--suite", str(suite), "--unfrozen", "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not list((out / "episodes").glob("*.json")):
        time.sleep(0.05)  # wait for the first episode to land, then kill mid-campaign
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = {p.name for p in (out / "episodes").glob("*.json")}
    assert 1 <= len(done_before) < 4
    subprocess.run(cmd + ["--resume"], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    man, eps = load_campaign(out)
    keys = [(e.scenario, e.seed) for e in eps]
    assert sorted(keys) == [("A1", 1), ("A1", 2), ("S1", 1), ("S1", 2)] and len(set(keys)) == 4
    assert done_before <= {p.name for p in (out / "episodes").glob("*.json")}


@pytest.mark.slow
def test_calibration_is_class_consistent_and_reproduces_the_papers_rows(tmp_path):
    verdicts = calibrate(BENCHMARK, workers=2)
    assert all(v.consistent for v in verdicts), [(v.scenario.id, v.why) for v in verdicts if not v.consistent]
    base = [r for v in verdicts for r in v.baseline]
    ref = [r for v in verdicts for r in v.reference]
    assert sum(r.success for r in base) == 24 and sum(r.trip for r in base) == 15
    assert all(r.trip_reason == "reactor_pressure_high" for r in base if r.trip)
    assert {r.scenario_class for r in base if r.trip} == {"S"}
    assert sum(r.success for r in ref) == 39


def test_scripted_campaign_through_the_cli(tmp_path, capsys):
    """`campaign --config scripted-oracle` on the mini suite: episodes carry the scoring
    fields, a log per episode, and the summary scores the diagnoses."""
    suite = mini_suite(tmp_path / "suite.json")
    assert main(["campaign", "--config", "scripted-oracle", "--out", str(tmp_path / "s"), "--suite", str(suite),
                 "--unfrozen", "--json"]) == 0
    capsys.readouterr()
    summary = json.loads((tmp_path / "s" / "summary.json").read_text())
    _, eps = load_campaign(tmp_path / "s")
    assert summary["config"] == "scripted-oracle" and summary["n"] == 4
    assert all(e.invocations >= 1 and e.any_diagnosis_correct is not None for e in eps)
    assert summary["actions_per_episode"] == pytest.approx(sum(e.accepted_actions for e in eps) / 4, abs=1e-3)
    assert sum(sum(r.values()) for r in summary["diagnosis_confusion"].values()) == 4
    logs = sorted(p.name for p in (tmp_path / "s" / "trajectories").glob("*.log.jsonl"))
    assert logs == ["A1_seed1.log.jsonl", "A1_seed2.log.jsonl", "S1_seed1.log.jsonl", "S1_seed2.log.jsonl"]
