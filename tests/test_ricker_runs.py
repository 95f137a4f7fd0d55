"""The reference controller against Ricker's 1996 runs and his no-shutdown record.

Reads ../shared/reference/ricker1996 (Ricker's runs, published in the Tennessee
Eastman archive); skipped when that folder is absent. Tolerances are stated and
justified in tep_casadi/regulatory/ricker_runs.py.
"""

from pathlib import Path

import pytest

from tep_casadi.disturbances import IdvEvent, IdvSchedule
from tep_casadi.regulatory import ricker_runs as R
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
from tep_casadi.regulatory.controller import REFERENCE

ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "ricker1996"
needs_runs = pytest.mark.skipif(not (ROOT / "idv1" / "y.dat").exists(),
                                reason="Ricker's 1996 runs (../shared/reference/ricker1996) not present")


@needs_runs
@pytest.mark.slow
@pytest.mark.parametrize("idv", range(1, 9))
def test_hourly_means_match_rickers_runs(idv):
    if idv not in R.available(ROOT):
        pytest.skip(f"no run for IDV {idv}")
    c = R.compare(ROOT, idv)
    assert c.shutdown is None
    detail = {n: (round(c.max_difference(n), 3), round(c.tolerance[n], 3)) for n in R.COMPARED}
    assert c.passes(), detail


@needs_runs
def test_idv1_hourly_means():
    """The fast tier keeps one comparison: the reactant-composition step of scenario S1."""
    c = R.compare(ROOT, 1)
    assert c.passes(), {n: (c.max_difference(n), c.tolerance[n]) for n in R.COMPARED}


@pytest.mark.slow
@pytest.mark.parametrize("idv", range(1, 16))
def test_reference_never_shuts_down(idv):
    """Ricker reports no shutdown for IDV 1..15 switched on at 1 h (50 h runs)."""
    sim = ClosedLoopSimulator(IdvSchedule((IdvEvent(idv, 1.0, 1.0),)), horizon_h=50.0, configuration=REFERENCE)
    sim.advance(5000)
    assert sim.state.trip_step is None, sim.state.trip.reason
