"""The shadow's step as a setting: a coarser step runs on the same scan grid and, where
the regulatory layer acts smoothly, predicts what the 1.8-s step does; the study that
measures it is exact against itself."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from report_support import tiny_campaigns

from estimation.whatif import shadow_stride
from scenarios.report.load import load
from scenarios.studies.shadow_step import shadow_step_markdown, shadow_step_study, write_shadow_step


@pytest.fixture(scope="module")
def scripted(tmp_path_factory):
    return load(tiny_campaigns(tmp_path_factory)["scripted"])


def test_the_study_of_the_kernel_step_against_itself_finds_no_error(scripted):
    study = shadow_step_study(scripted, strides=(1,), horizon_h=1.0, limit=4)
    (same,) = study.steps
    assert study.starts == 4 and same.step_s == 1.8
    assert all(v == 0.0 for v in same.rms.values()) and all(v == 0.0 for v in same.worst.values())
    assert same.trip_disagreements == 0 and same.meets_pressure_rule


def test_a_coarser_step_follows_the_kernel_step_where_the_loop_is_smooth(scripted, tmp_path):
    """A1 (a feed-ratio step, no switching in the regulatory layer): 3.6 s stays within
    0.01 kPa of 1.8 s over 2 h; 7.2 s is past RK4's stability limit on the plant's fastest
    mode (|lambda| h above 2.79, docs/estimation.md) and is far off."""
    a1 = replace(scripted, episodes=tuple(e for e in scripted.episodes if e.key.startswith("A1")))
    study = shadow_step_study(a1, strides=(2, 4), horizon_h=2.0, limit=2)
    fine, coarse = study.steps
    assert fine.worst["reactor_pressure"] < 0.01 and fine.trip_disagreements == 0
    assert coarse.rms["reactor_pressure"] > 100 * max(fine.rms["reactor_pressure"], 1e-9)
    write_shadow_step(study, tmp_path)
    assert (tmp_path / "shadow_step.md").read_text() == shadow_step_markdown(study)


@pytest.mark.parametrize("step_s, stride", [(1.8, 1), (3.6, 2), (7.2, 4)])
def test_shadow_steps_divide_the_scan(step_s, stride):
    assert shadow_stride(step_s) == stride


@pytest.mark.parametrize("step_s", [0.9, 5.0, 36.0, float("nan")])
def test_other_steps_are_refused(step_s):
    with pytest.raises(ValueError, match="one of 1.8, 3.6, 7.2 s"):
        shadow_stride(step_s)


def test_only_a_shadow_integrates_coarser():
    from tep_casadi.simulator import PlantSimulator

    with pytest.raises(ValueError, match="only a shadow"):
        PlantSimulator(horizon_h=1.0, stride=2)
    assert np.isfinite(PlantSimulator(horizon_h=1.0).state.x).all()
