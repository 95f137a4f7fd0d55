"""A faulted signal in the report, on a real campaign run by the project's CLI: a
two-scenario suite (a reactor-pressure transmitter biased -100 kPa from 1 h to 3 h, a
stuck reactor cooling-water valve), baseline, 4 h, then ``tep-asm report`` over it.

What is checked: the faulted episode's figure gains a panel per faulted signal and a
fault-free one keeps the six panels; the lines plotted are the trajectory's own arrays
(read from the .npz here, not through the loader); onset and clearing are marked where
the suite puts them; no fault kind is printed in a figure; the viewer lists the faults;
the figure cache key covers them.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.text import Text

from report_support import cli
from scenarios.report import faults as report_faults
from scenarios.report.draw import FigureJob, figure_key
from scenarios.report.figures import EPISODE_PANELS, build_episode, draw_episode
from scenarios.report.load import load
from tep_casadi import constants, tags
from tep_casadi.faults import FaultKind

BIAS = {"kind": "sensor_bias", "tag": "reactor_pressure", "onset_h": 1.0, "clear_h": 3.0, "magnitude": -100.0}
STUCK = {"kind": "valve_stuck", "tag": "reactor_cooling_water_flow", "onset_h": 1.0, "clear_h": 2.0}
SUITE = {"name": "report-faults", "horizon_h": 4.0, "seeds": [1], "scenarios": [
    {"id": "M1", "class": "M", "description": "reactor pressure transmitter biased low", "diagnosis": ["sensor_fault"],
     "endpoint": "in_constraint", "faults": [BIAS]},
    {"id": "V1", "class": "V", "description": "reactor cooling water valve stuck", "endpoint": "in_constraint",
     "diagnosis": ["valve_stiction_or_stuck"], "faults": [STUCK]},
]}


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, Path]:
    """(campaign dir, report dir), each made by the CLI."""
    root = tmp_path_factory.mktemp("report-faults")
    suite = root / "suite.json"
    suite.write_text(json.dumps(SUITE))
    campaign, report = root / "baseline", root / "report"
    cli("campaign", "--config", "baseline", "--suite", str(suite), "--unfrozen", "--out", str(campaign),
        "--workers", "1", "--json")
    cli("report", str(campaign), "--out", str(report), "--workers", "1", "--no-cache", "--replicates", "50")
    return campaign, report


@pytest.fixture(scope="module")
def runs(built):
    return {r.result.scenario: r for r in load(built[0]).episodes}


def _npz(campaign: Path, key: str) -> dict[str, np.ndarray]:
    with np.load(campaign / "trajectories" / f"{key}.npz") as z:
        return {k: z[k] for k in z.files}


def _col(z: dict, group: str, name: str) -> np.ndarray:
    return z[group][:, [str(n) for n in z[f"{group}_names"]].index(name)]


def _gids(fig) -> dict[str, object]:
    return {a.get_gid(): a for ax in fig.axes for a in ax.get_lines() if a.get_gid()}


def test_the_campaign_carries_its_suite_and_each_episode_its_faults(built, runs):
    assert [f.model_dump(mode="json") for f in runs["M1"].faults] == [BIAS]
    assert [(f.kind, f.tag, f.onset_h, f.clear_h) for f in runs["V1"].faults] == [
        (FaultKind.VALVE_STUCK, STUCK["tag"], STUCK["onset_h"], STUCK["clear_h"])]
    assert load(built[0]).suite.sha256() == load(built[0]).manifest.suite_sha256


def test_a_faulted_episode_gains_a_panel_and_the_report_draws_that_figure(built, runs):
    run = runs["M1"]
    fig = build_episode(run)
    assert len(fig.axes) == len(EPISODE_PANELS) + 1
    assert [ax.get_title() for ax in fig.axes[:len(EPISODE_PANELS)]] == [""] * len(EPISODE_PANELS)
    assert fig.axes[-1].get_title() == "Reactor pressure: measured and true"
    plain = build_episode(dataclasses.replace(run, faults=()))
    assert len(plain.axes) == len(EPISODE_PANELS) and not set(_gids(plain)) - {"trip"}
    assert fig.get_figheight() > plain.get_figheight()
    png = built[1] / "figures" / "baseline" / "M1_seed1.png"
    assert png.read_bytes() == draw_episode(run)["png"]  # the report's figure is this figure
    assert png.read_bytes() != draw_episode(dataclasses.replace(run, faults=()))["png"]


def test_measured_and_true_are_the_trajectorys_own_arrays(built, runs):
    z = _npz(built[0], "M1_seed1")
    lines = _gids(build_episode(runs["M1"]))
    measured, true = lines["measured-reactor_pressure"], lines["true-reactor_pressure"]
    for line in (measured, true):
        assert np.array_equal(line.get_xdata(), z["time_h"])
    assert np.array_equal(measured.get_ydata(), _col(z, "xmeas", "reactor_pressure"))
    assert np.array_equal(true.get_ydata(), _col(z, "true", "reactor_pressure_true"))
    assert measured.get_linestyle() != true.get_linestyle()
    # and they are what the fault says: the bias between the samples inside it, none outside
    t, gap = z["time_h"], measured.get_ydata() - true.get_ydata()
    inside = (t > BIAS["onset_h"] + 0.05) & (t < BIAS["clear_h"] - 0.05)
    outside = (t < BIAS["onset_h"] - 0.05) | (t > BIAS["clear_h"] + 0.15)
    assert abs(np.median(gap[inside]) - BIAS["magnitude"]) < 0.05 * abs(BIAS["magnitude"])
    assert np.max(np.abs(gap[outside])) < 0.05 * abs(BIAS["magnitude"])


def test_every_true_twin_is_in_the_readings_unit(built):
    """The mapping covers the pressure, temperature, levels and every analyzer; a level's
    volume, turned into % by the kernel's formula, tracks the (unfaulted) reading."""
    assert {"reactor_pressure", "reactor_temperature", "reactor_level", "separator_level", "stripper_level",
            *tags.ANALYZED} <= set(report_faults.TRUE_TWIN)
    for tag, (true_name, convert) in report_faults.TRUE_TWIN.items():
        if convert is None:
            assert tags.TRUE_OUTPUTS[true_name].unit == tags.XMEAS[tag].unit, tag
    traj = load(built[0]).episode("M1", 1).trajectory
    for tag, pct in (("reactor_level", constants.reactor_level_pct), ("separator_level", constants.separator_level_pct),
                     ("stripper_level", constants.stripper_level_pct)):
        true = report_faults.true_value(traj, tag)
        np.testing.assert_array_equal(true, pct(traj.true_output(report_faults.TRUE_TWIN[tag][0])))
        assert np.median(np.abs(true - traj.measured(tag))) < 2.0, tag  # % points: the reading's noise
    assert report_faults.true_value(traj, "a_feed") is None  # a flow has no recorded true value


def test_onset_and_clearing_are_marked_and_no_kind_is_printed(built, runs):
    for scenario, spec in (("M1", BIAS), ("V1", STUCK)):
        run = runs[scenario]
        fig = build_episode(run)
        lines = _gids(fig)
        end_h = max(float(run.trajectory.time_h[-1]), run.result.hours_simulated)
        marks = {"fault-on": spec["onset_h"], "cleared": spec["clear_h"]}
        for what, t_h in marks.items():
            gid = f"{what}-{spec['tag']}-1"
            if t_h <= end_h:
                assert list(lines[gid].get_xdata()) == [t_h, t_h], gid
            else:
                assert gid not in lines
        legend = [t.get_text() for t in fig.axes[-1].get_legend().get_texts()]
        shown = "command" if scenario == "V1" else "measured"
        assert legend[0] == shown and "fault on" in legend
        texts = " ".join(t.get_text() for t in fig.findobj(Text))
        svg = (built[1] / "figures" / "baseline" / f"{scenario}_seed1.svg").read_text()
        for kind in FaultKind:
            assert kind.value not in texts and kind.value not in svg, (scenario, kind)
    assert runs["M1"].result.hours_simulated >= BIAS["clear_h"]  # so the bias panel shows both marks
    z = _npz(built[0], "V1_seed1")
    command = _gids(build_episode(runs["V1"]))[f"command-{STUCK['tag']}"]
    assert np.array_equal(command.get_ydata(), _col(z, "xmv", STUCK["tag"]))
    assert f"true-{STUCK['tag']}" not in _gids(build_episode(runs["V1"]))  # a valve's position is not recorded


def _section(page: str, key: str) -> str:
    m = re.search(rf'<section class="episode" id="episode-baseline-{key}">(.*?)</section>', page, re.S)
    assert m, key
    return m.group(1)


def test_the_viewer_lists_the_faults_beside_the_figure(built):
    page = (built[1] / "index.html").read_text()
    m1, v1 = _section(page, "M1_seed1"), _section(page, "V1_seed1")
    rows = re.findall(r'<table class="faults">(.*?)</table>', m1, re.S)
    assert len(rows) == 1
    cells = re.findall(r"<td>(.*?)</td>", rows[0])
    assert cells[0] == "sensor_bias" and "<code>reactor_pressure</code>" in cells[1]
    assert cells[2:] == ["1", "3", "-100 kPa gauge"]
    assert "figures/baseline/M1_seed1.png" in m1 and "true (dashed)" in m1
    cells = re.findall(r"<td>(.*?)</td>", re.findall(r'<table class="faults">(.*?)</table>', v1, re.S)[0])
    assert cells[0] == "valve_stuck" and f"<code>{STUCK['tag']}</code>" in cells[1] and cells[2:4] == ["1", "2"]
    caption = re.search(r"<figcaption>(.*?)</figcaption>", v1, re.S).group(1)
    assert "held its position at onset" in caption and "command" in caption


def test_the_figure_cache_key_covers_the_faults(runs):
    run = runs["M1"]
    key = lambda r: figure_key(FigureJob("episode", (r,), None, "figures/x"))  # noqa: E731
    moved = run.faults[0].model_copy(update={"clear_h": 2.5})
    assert len({key(run), key(dataclasses.replace(run, faults=())), key(dataclasses.replace(run, faults=(moved,)))}) == 3
