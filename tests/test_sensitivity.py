"""Sensitivity tables: linearized closed-loop gains against finite closed-loop steps.

Slow tier: the Jacobian functions take about a minute to compile on a fresh cache (docs/estimation.md).
"""

import numpy as np
import pytest

from estimation.sensitivity import OUTPUTS, render_text, sensitivity_table, steady_gains, steady_outputs
from tep_casadi import tags
from tep_casadi.regulatory.controller import BASELINE, REFERENCE

pytestmark = pytest.mark.slow
SP0 = np.array(tags.SETPOINTS.base_vector())


@pytest.mark.parametrize("config", [REFERENCE, BASELINE], ids=["reference", "baseline"])
def test_gains_match_finite_closed_loop_steps(config, capsys):
    gains = steady_gains(config, SP0)
    base = steady_outputs(config, SP0, then=SP0)  # compared at the same time as the steps
    checked, worst = 0, 0.0
    for j, t in enumerate(tags.SETPOINTS):
        d = 0.005 * t.span
        sp = SP0.copy()
        sp[j] += d
        fd = (steady_outputs(config, SP0, then=sp) - base) / d
        for i, out in enumerate(OUTPUTS):
            lin = gains[t.name][out]
            # an entry is near zero below 1e-3 of the output's span per span of the set-point;
            # there the finite step must be small too: within 2 % of span per span, what is
            # left of the slowest mode (23 h) after 150 h
            if abs(lin) * t.span < 1e-3 * tags.XMEAS[out].span:
                assert abs(fd[i]) * t.span < 2e-2 * tags.XMEAS[out].span, (t.name, out, lin, fd[i])
            else:
                checked += 1
                worst = max(worst, abs(fd[i] - lin) / abs(lin))
                assert abs(fd[i] - lin) <= 0.05 * abs(lin), (t.name, out, lin, fd[i])
    with capsys.disabled():
        print(f"\n{checked} entries not near zero; worst relative difference from finite steps {worst:.2e}")
    assert checked >= 12


def test_table_is_cached_and_renders(tmp_path, monkeypatch):
    monkeypatch.setenv("TEP_ASM_CACHE", str(tmp_path / "casadi"))
    table = sensitivity_table(REFERENCE)
    # a controlled variable follows its set-point one to one (integral action)
    assert table.gains["reactor_pressure"]["reactor_pressure"] == pytest.approx(1.0, abs=1e-4)
    assert table.gains["pct_g"]["product_g"] == pytest.approx(1.0, abs=1e-4)
    assert set(table.activations) == {"trims", "overrides"}
    again = sensitivity_table(REFERENCE)
    assert again == table and list((tmp_path / "sensitivity").glob("*.json"))
    text = render_text(table)
    assert "production_rate" in text and "activate trims" in text
