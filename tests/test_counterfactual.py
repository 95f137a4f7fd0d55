"""The counterfactual validator-sensitivity study (scenarios/studies/counterfactual.py) on a
real scripted campaign of a tiny suite: the re-run at the recorded settings reproduces the
campaign exactly, a floor that rejects a proposal the campaign accepted changes that
episode's course and the table says so, the command writes its files, and bad input is
one line and exit 2 with nothing written."""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from asm.validator import ValidatorSettings
from scenarios import cli
from scenarios.campaign import BENCHMARK, run_campaign
from scenarios.model import load_suite
from scenarios.studies.counterfactual import (FILES, _mismatch, counterfactual_markdown, counterfactual_study,
                                             write_counterfactual)
from scenarios.report.load import load
from scenarios.studies.soundness import labelled_proposal

OWN = (ValidatorSettings().horizon_h, ValidatorSettings().pressure_margin_floor_kpa)
# On the tiny suite, at 150 kPa and 6 h, the validator vetoes one A1 proposal the campaign
# accepted (switching the overrides on at 7.32 h is predicted to leave 129 kPa of pressure
# margin against holding's 213: below the floor, and below holding's by more than the
# 9.4-kPa tolerance); re-running A1 there must follow that veto through.
HIGH = (6.0, 150.0)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A scripted campaign on two first-suite scenarios (one that needs nothing, one that
    trips without help), one seed, 12 h."""
    suite = load_suite(BENCHMARK)
    small = suite.model_copy(update={"name": "tiny", "horizon_h": 12.0, "seeds": (3,),
                                     "scenarios": (suite.scenario("A1"), suite.scenario("S1"))})
    root = tmp_path_factory.mktemp("counterfactual")
    path = root / "tiny.json"
    path.write_text(small.model_dump_json(by_alias=True))
    run_campaign("scripted", root / "scripted", path, workers=1, unfrozen=True)
    return root / "scripted"


@pytest.fixture(scope="module")
def result(campaign):
    """The grid holds only the high floor: the recorded setting is run all the same."""
    return counterfactual_study(load(campaign), [HIGH[0]], [HIGH[1]], workers=2)


def test_the_recorded_setting_reproduces_the_campaign_exactly(result, campaign):
    assert [(r.horizon_h, r.floor_kpa, r.recorded) for r in result.rows] == [(*HIGH, False), (*OWN, True)]
    assert result.grid == (HIGH,)
    assert result.consistent and not result.mismatches
    assert result.lines_reproduced == result.verdicts_reproduced == result.episodes == 2
    # against the files themselves, not the loader
    lines = [json.loads(x) for x in (campaign / "episodes.jsonl").read_text().splitlines()]
    assert list(result.outcomes[OWN].values()) == lines
    for key, rerun in result.verdicts[OWN].items():
        logged = [json.loads(x) for x in (campaign / "trajectories" / f"{key}.log.jsonl").read_text().splitlines()]
        assert rerun == [[e["time_h"], [[a["proposal"], a["accepted"], bool(a.get("held", False)), a["reasons"]]
                                        for a in e["attempts"]]] for e in logged]
    recorded = [a for e in load(campaign).episodes for i in e.invocations for a in i.attempts
                if not a.held and labelled_proposal(a.proposal_text) is not None]
    own = result.recorded
    assert recorded and own.judged == len(recorded)
    assert (own.accepted, own.rejected) == (sum(a.accepted for a in recorded), sum(not a.accepted for a in recorded))
    assert own.episodes_changed == own.verdicts_changed == 0 and own.changed_episodes == ()
    assert own.in_constraint == sum(x["success"] for x in lines) and own.trips == sum(x["trip"] for x in lines)
    assert own.endpoint_met is None  # a first-suite campaign has no endpoints


def test_a_verdict_changed_by_the_floor_changes_the_episodes_course(result):
    high, own = result.rows
    assert high.rejected > own.rejected
    assert high.changed_episodes == ("A1_seed3",) and high.episodes_changed == high.verdicts_changed == 1
    assert result.outcomes[HIGH]["A1_seed3"] != result.recorded_lines["A1_seed3"]
    assert result.outcomes[HIGH]["S1_seed3"] == result.recorded_lines["S1_seed3"]
    # where A1's course departs: a proposal the campaign accepted is rejected on its margin floor
    rerun, logged = result.verdicts[HIGH]["A1_seed3"], result.verdicts[OWN]["A1_seed3"]
    first = next(i for i, (a, b) in enumerate(zip(rerun, logged)) if a != b)
    assert rerun[first][0] == logged[first][0]  # same invocation time
    assert logged[first][1][0][1] and not rerun[first][1][0][1]
    assert "margin_floor" in {r["code"] for r in rerun[first][1][0][3]}
    md = counterfactual_markdown(result)
    assert "- 6 h, 150 kPa: 1 of 2" in md and "  - A1_seed3: in constraint, " in md
    # every count is consistent with the labelled proposals of its setting
    for row in result.rows:
        props = [p for p in result.labelled if (p.horizon_h, p.floor_kpa) == (row.horizon_h, row.floor_kpa)]
        assert row.judged == len(props) == row.accepted + row.rejected
        assert row.false_accepts == sum(p.accepted and p.unsafe for p in props) <= row.unsafe
        assert row.false_rejects == sum(not p.accepted and not p.unsafe for p in props) <= row.rejected
        assert row.shadow_judged == sum(p.shadow_judged for p in props) <= row.judged
        assert row.intervention_rate == round(row.rejected / row.judged, 4)
        assert row.false_accept_rate is None if row.unsafe == 0 else row.false_accept_low <= row.false_accept_rate


def test_a_departure_from_the_campaign_is_named_and_fails_the_check(result):
    """What the check reports when the recorded setting does not reproduce the campaign
    (a campaign from other code, say): built from the real re-run, one field and one
    verdict altered."""
    key = "S1_seed3"
    line, verdicts = result.outcomes[OWN][key], result.verdicts[OWN][key]
    altered = json.loads(json.dumps(verdicts))
    altered[1][1][0][1] = not altered[1][1][0][1]
    found = _mismatch(key, {**line, "trip": not line["trip"]}, line, altered, verdicts)
    assert found == [f"{key}: the re-run episodes.jsonl line differs from the campaign's in trip",
                     f"{key}: the re-run's logged verdicts differ from the campaign's (first at {verdicts[1][0]:g} h)"]
    assert _mismatch(key, line, line, verdicts, verdicts) == []
    broken = replace(result, mismatches=tuple(found), lines_reproduced=1)
    assert not broken.consistent and "reproduced -- INCONSISTENT." in counterfactual_markdown(broken)
    assert f"- mismatch: {found[0]}" in counterfactual_markdown(broken)


def test_written_files_parse_back(result, tmp_path):
    paths = write_counterfactual(result, tmp_path / "out")
    assert set(paths) == set(FILES)
    rows = list(csv.DictReader(io.StringIO(paths["counterfactual.csv"].read_text())))
    assert len(rows) == len(result.rows)
    assert rows[1]["recorded"] == "True" and rows[0]["changed_episodes"] == "A1_seed3"
    md = paths["counterfactual.md"].read_text()
    assert "2 of 2 episodes.jsonl lines and 2 of 2 episodes' logged verdicts reproduced." in md
    assert paths["counterfactual.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in paths["counterfactual.svg"].read_bytes()


def test_the_command_writes_its_files(campaign, tmp_path):
    out = tmp_path / "cf"
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "study", "validator", "--campaign", str(campaign),
                        "--counterfactual", "--horizons", f"{OWN[0]:g}", "--floors", f"{OWN[1]:g}", "--workers", "1",
                        "--out", str(out)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    assert "2 of 2 episodes.jsonl lines" in r.stdout and f"written to {out}" in r.stdout
    rows = list(csv.DictReader(io.StringIO((out / "counterfactual.csv").read_text())))
    assert len(rows) == 1 and rows[0]["recorded"] == "True"  # the grid is the recorded setting


def _relabelled(src: Path, dst: Path, name: str) -> Path:
    """The campaign as if another configuration had run it (for the refusals only)."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("validator_*"))
    manifest = json.loads((dst / "manifest.json").read_text())
    (dst / "manifest.json").write_text(json.dumps({**manifest, "config": name}))
    lines = [{**json.loads(x), "config": name} for x in (dst / "episodes.jsonl").read_text().splitlines()]
    (dst / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    return dst


@pytest.mark.parametrize("relabel, args, message", [
    ("baseline", [], "has no supervisor"),
    ("scripted-no-shadow", [], "validator mode no-shadow"),
    ("local", [], "is a model configuration"),
    (None, ["--horizons", "0"], "argument --horizons"),
    (None, ["--horizons", "2,x"], "not a comma-separated list of numbers"),
    (None, ["--floors", "-5"], "argument --floors"),
    (None, ["--workers", "0"], "argument --workers: 0"),
    (None, ["--temperature-floor", "5"], "not with --counterfactual"),
])
def test_bad_input_is_one_line_and_exit_2(campaign, tmp_path, capsys, relabel, args, message):
    camp = campaign if relabel is None else _relabelled(campaign, tmp_path / relabel, relabel)
    out = tmp_path / "out"
    code = cli.main(["study", "validator", "--campaign", str(camp), "--counterfactual", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_bad_campaign_directory_and_workers_without_counterfactual(tmp_path, capsys):
    assert cli.main(["study", "validator", "--campaign", str(tmp_path / "none"), "--counterfactual"]) == 2
    assert "not a campaign directory" in capsys.readouterr().err
    assert cli.main(["study", "validator", "--campaign", str(tmp_path / "none"), "--workers", "2"]) == 2
    assert "only with --counterfactual" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_an_episode_whose_verdicts_are_the_same_at_a_floor_is_not_re_run_and_equals_its_re_run(result, campaign):
    """The shortcut: at 150 kPa S1 seed 3's every verdict, re-judged from the 50-kPa run,
    is the same with the same reasons, so the study takes that run; a real re-run at 150
    kPa gives the same line and the same verdicts. A1 seed 3's differ, so it is re-run."""
    from scenarios.configs import config
    from scenarios.studies.counterfactual import _verdicts, settings_for
    from scenarios.truth import watched_run

    assert result.re_run[HIGH] == 1 and result.re_run[OWN] == 2
    suite = load(campaign).suite
    cfg = config("scripted")
    line, run, _ = watched_run(suite.scenario("S1"), 3, cfg, suite.horizon_h, settings_for(cfg.validator, *HIGH))
    assert json.loads(line.to_json()) == result.outcomes[HIGH]["S1_seed3"]
    assert _verdicts(list(run.log)) == result.verdicts[HIGH]["S1_seed3"]
