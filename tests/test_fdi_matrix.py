"""The isolation matrix (scenarios/studies/isolation.py; docs/estimation.md, "Fault detection
and isolation"): every continuous XMEAS with a bias of each sign, a drift of each sign
(both at the isolation criterion's size: 5 noise standard deviations, reached in 1 h by a
drift) and a freeze, every XMV stuck, at the base case and under IDV 1 and IDV 4.

What is asserted is what the model says must hold, not a count read off a run: a fault
whose expected log-likelihood ratio after 0.5 h over its best rival (the part of its
signature's energy, times its size squared, that no single other transmitter's fault or
process change explains, from the filter's own Jacobians at 2 h) is at least four times
the detection threshold is clearly isolable, and those are isolated to the right tag and kind within
0.5 h in at least 95 % of cases; every freeze is isolated within 0.1 h at the reading it
froze at. The full matrix is the slow tier's (a few minutes on two workers); the fast tier
runs one case of each kind."""

from __future__ import annotations

from dataclasses import replace

import pytest

from scenarios.studies.isolation import CRITERION_H, Case, cases, detectability, matrix, run_case
from tep_casadi import tags
from tep_casadi.faults import FaultKind

CLEAR = 4.0  # expected log-likelihood ratio at 0.5 h over the detection threshold: clearly isolable


@pytest.mark.parametrize("case", [Case("reactor_level", FaultKind.SENSOR_BIAS, 1, 0),
                                  Case("stripper_steam_flow", FaultKind.SENSOR_DRIFT, -1, 4),
                                  Case("separator_pressure", FaultKind.SENSOR_FREEZE, 0, 1),
                                  Case("condenser_cooling_water_flow", FaultKind.VALVE_STUCK, 0, 0)])
def test_one_case_of_each_kind_is_isolated_in_time(case):
    row = run_case(case)
    assert row.met and row.first_tag == case.tag, row
    assert row.magnitude_error is not None and row.magnitude_error <= 0.3, row


@pytest.mark.slow
def test_the_isolation_matrix_meets_the_criterion_where_the_model_says_it_can(tmp_path):
    threshold, rows = detectability()
    clear = set()
    for r in rows:  # what it has over its best rival, which isolation needs, not its energy alone
        if r.bias_05_separable >= CLEAR * threshold:
            clear |= {(r.tag, FaultKind.SENSOR_BIAS.value)}
        if r.drift_1_separable >= CLEAR * threshold and r.drift_05 >= CLEAR * threshold:
            clear |= {(r.tag, FaultKind.SENSOR_DRIFT.value)}
    # most transmitters' biases are clearly isolable by 0.5 h; a drift that reaches the
    # criterion's size at 1 h is only halfway there at 0.5 h, below four times the threshold
    assert len({t for t, kind in clear if kind == FaultKind.SENSOR_BIAS.value}) > len(tags.CONTINUOUS) // 2
    results = matrix(tmp_path, workers=2)
    assert len(results) == len(cases()) == 3 * (22 * 5 + 12)
    judged = [r for r in results if (r.tag, r.kind) in clear]
    met = sum(r.met for r in judged)
    assert met >= 0.95 * len(judged), [r for r in judged if not r.met]
    freezes = [r for r in results if r.kind == FaultKind.SENSOR_FREEZE.value]
    assert all(r.isolated_h is not None and r.isolated_h <= 0.1 and r.magnitude_error == 0.0 for r in freezes)
    assert all(r.isolated_h is None or r.isolated_h > 0 for r in results)  # nothing before its onset
    assert (tmp_path / "isolation_matrix.md").read_text().startswith("Criterion")
    assert CRITERION_H == 0.5


def test_the_matrix_takes_any_condition_asked():
    """``cases(conditions)``: the same faults under each condition asked (``--matrix-idv``),
    in the order asked; the default is the acceptance's three."""
    assert [c for c in cases() if c.idv == 0] == [c for c in cases((0,))]
    mine = cases((8, 0))
    assert len(mine) == 2 * (22 * 5 + 12) and [c.idv for c in mine[:1] + mine[-1:]] == [8, 0]
    assert [replace(c, idv=0) for c in mine if c.idv == 8] == cases((0,))
