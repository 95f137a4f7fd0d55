"""IDV schedules and the random-variation processes."""

import numpy as np
import pytest

from tep_casadi.disturbances import STEP_H, DisturbanceRealization, IdvEvent, IdvSchedule, stage_times_h
from tep_casadi.msflag import DEFAULT_MSFLAG, MSFlag


def test_schedule_onsets_and_overrides():
    s = IdvSchedule((IdvEvent(6, 1.0, 1.0), IdvEvent(6, 0.25, 2.0), IdvEvent(8, 0.5, 0.0)))
    m = s.at_steps(np.array([0, 1999, 2000, 3999, 4000]))
    assert list(m[:, 5]) == [0, 0, 1.0, 1.0, 0.25]
    assert list(m[:, 7]) == [0.5] * 5


def test_unscaled_flag_thresholds_magnitudes():
    s = IdvSchedule((IdvEvent(1, 0.4), IdvEvent(2, 0.6)), MSFlag.SEPARATE_GENERATORS)
    assert list(s.at_step(0)[:2]) == [0.0, 1.0]


@pytest.mark.parametrize("bad", [(0, 1.0, 0.0), (29, 1.0, 0.0), (3, 1.5, 0.0), (3, -0.1, 0.0), (3, 1.0, -1.0)])
def test_invalid_events_are_refused(bad):
    with pytest.raises(ValueError):
        IdvEvent(*bad)


def test_stage_times_are_on_the_step_grid():
    t = stage_times_h(np.array([0, 1, 2000]))
    assert t[0].tolist() == [0.0, 0.5 * STEP_H, STEP_H]
    assert t[2, 0] == 2000 * STEP_H and t[1, 2] == 2 * STEP_H


def test_realization_is_continuous_and_depends_on_seed_and_magnitude():
    on = IdvSchedule((IdvEvent(8, 1.0),), DEFAULT_MSFLAG)
    a = DisturbanceRealization(on, 6.0, seed=7.0)
    b = DisturbanceRealization(on, 6.0, seed=8.0)
    off = DisturbanceRealization(IdvSchedule((), DEFAULT_MSFLAG), 6.0, seed=7.0)
    t = np.linspace(0, 6, 4001)
    wa, wb, w0 = a.walk_values(t), b.walk_values(t), off.walk_values(t)
    assert not np.allclose(wa[:, 0], wb[:, 0])  # seed changes the realization
    assert np.allclose(w0[:, 0], 0.485)  # magnitude 0: the process stays at its mean
    # cubic splines through their knots: value and slope continuous
    for knot in a.renewal_times_h(1)[1:-1]:
        left, right = a.walk_values(np.array([knot - 1e-9, knot + 1e-9]))[:, 0]
        assert abs(left - right) < 1e-9
    assert np.abs(np.diff(wa[:, 0])).max() < 1e-3


def test_same_seed_same_realization_regardless_of_horizon():
    s = IdvSchedule((IdvEvent(8, 1.0), IdvEvent(13, 1.0)), DEFAULT_MSFLAG)
    short, long = DisturbanceRealization(s, 4.0, seed=5.0), DisturbanceRealization(s, 12.0, seed=5.0)
    t = np.linspace(0, 4, 801)
    assert np.array_equal(short.walk_values(t), long.walk_values(t))
