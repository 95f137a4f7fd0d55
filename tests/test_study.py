"""The validator-sensitivity study on a real scripted campaign: it reproduces the
recorded verdicts at the recorded settings, and a higher floor never vetoes less."""

from __future__ import annotations

import csv
import io
from itertools import pairwise

import pytest
from report_support import tiny_campaigns

from scenarios.report.load import load
from scenarios.studies.validator import validator_study, write_study
from scenarios.model import CampaignError

HORIZONS = [2.0, 6.0, 8.0]
FLOORS = [0.0, 50.0, 150.0, 300.0]


@pytest.fixture(scope="module")
def scripted(tmp_path_factory):
    return load(tiny_campaigns(tmp_path_factory)["scripted"])


@pytest.fixture(scope="module")
def result(scripted):
    return validator_study(scripted, HORIZONS, FLOORS)


def _shadow_judged(campaign) -> list[bool]:
    """Recorded verdicts of the proposals the shadow judged, counted from the log directly."""
    return [a.accepted for e in campaign.episodes for inv in e.invocations if inv.shadow is not None
            for a in inv.attempts
            if not a.held and a.proposal is not None and a.proposal.action.kind in ("setpoint", "activate")]


def test_the_recheck_reproduces_the_recorded_verdicts(result, scripted):
    recorded = _shadow_judged(scripted)
    assert recorded, "the scripted rules propose set-point changes and activations in S1 and A1"
    assert result.recorded.checked == len(recorded)
    assert result.consistent and result.agreement == len(recorded) and not result.disagreements
    assert result.recorded.vetoed == recorded.count(False)
    assert result.recorded.episodes_changed == 0
    same = [c for c in result.cells if (c.horizon_h, c.floor_kpa) == (6.0, 50.0)]
    assert len(same) == 1 and (same[0].vetoed, same[0].changed_episodes) == (result.recorded.vetoed, ())


def test_a_higher_floor_never_vetoes_less(result, scripted):
    assert [(c.horizon_h, c.floor_kpa) for c in result.cells] == [(h, f) for h in HORIZONS for f in FLOORS]
    for h in HORIZONS:
        row = [c for c in result.cells if c.horizon_h == h]
        vetoes = [c.vetoed for c in row]
        assert vetoes == sorted(vetoes), (h, vetoes)
        for lower, higher in pairwise(row):  # every veto at a lower floor stays one
            assert set(lower.changed_episodes) <= set(higher.changed_episodes)
    # the floors bind where the margin rule compares exactly (tolerance 0); the measured
    # tolerance lets pass the differences of a few kPa the shadow cannot resolve (here the
    # stripper-level moves, about 2 kPa below holding's margin), never vetoing more
    exact = validator_study(scripted, HORIZONS, FLOORS, pressure_tolerance_kpa=0.0)
    assert max(c.vetoed for c in exact.cells) > 0
    assert all(t.vetoed <= e.vetoed for t, e in zip(result.cells, exact.cells))
    for c in result.cells:
        assert c.checked == result.recorded.checked
        assert c.veto_rate == c.vetoed / c.checked and c.episodes_changed == len(c.changed_episodes)


def test_written_study_parses_back(result, tmp_path):
    paths = write_study(result, tmp_path)
    assert set(paths) == {"study.md", "study.csv", "study.png", "study.svg"}
    rows = list(csv.DictReader(io.StringIO(paths["study.csv"].read_text())))
    assert list(rows[0]) == ["horizon_h", "floor_kpa", "checked", "vetoed", "veto_rate", "episodes_changed",
                             "changed_episodes"]
    assert len(rows) == len(result.cells)
    for row, cell in zip(rows, result.cells):
        assert float(row["horizon_h"]) == cell.horizon_h and int(row["vetoed"]) == cell.vetoed
        assert row["changed_episodes"] == ";".join(cell.changed_episodes)
    md = paths["study.md"].read_text()
    assert f"{result.agreement} of {result.recorded.checked} recorded verdicts reproduced" in md
    assert sum(ln.startswith("|") for ln in md.splitlines()) == 2 + len(result.cells)
    assert paths["study.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and b"<svg" in paths["study.svg"].read_bytes()


def test_a_campaign_without_a_supervisor_is_refused(tmp_path_factory):
    with pytest.raises(CampaignError, match="no supervisor"):
        validator_study(load(tiny_campaigns(tmp_path_factory)["baseline"]), [6.0], [50.0])
