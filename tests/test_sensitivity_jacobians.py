"""The split sensitivity Jacobians are the old single-function ones, number for number."""

import casadi as ca
import numpy as np
import pytest

from estimation import sensitivity
from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.plant import build


def _old_step_jacobian() -> ca.Function:
    """The construction before the split: one SX function of the whole Jacobian."""
    f = build().step
    sym = {f.name_in(i): ca.SX.sym(f.name_in(i), f.size1_in(i), f.size2_in(i)) for i in range(f.n_in())}
    out = f.call(sym)
    carried = ca.vertcat(sym["x"], sym["vcv"], sym["an_held"], sym["an_sample"])
    nxt = ca.vertcat(out["x_next"], out["vcv_next"], out["an_held_next"], out["an_sample_next"], out["y"])
    return ca.Function("old_step_jac", [sym[n] for n in sym],
                       [ca.densify(ca.jacobian(nxt, carried)), ca.densify(ca.jacobian(nxt, sym["xmv"]))])


def _base_point(gas_due: float) -> list[np.ndarray]:
    f = build().step
    x0 = np.array(k.INITIAL_STATE)
    w = np.array(tags.DISTURBANCE_SIGNALS.base_vector())
    rng = np.random.default_rng(7)
    vals = {f.name_in(i): np.zeros(f.size1_in(i)) for i in range(f.n_in())}
    vals.update(x=x0, vcv=x0[tags.VALVE_STATES], xmv=x0[tags.VALVE_STATES] + 0.3, w0=w, wh=w, w1=w,
                an_held=rng.random(vals["an_held"].size), an_sample=rng.random(vals["an_sample"].size),
                gas_due=np.array([gas_due]), product_due=np.array([1.0 - gas_due]))
    return [vals[f.name_in(i)] for i in range(f.n_in())]


@pytest.mark.parametrize("gas_due", [0.0, 1.0])
def test_split_step_jacobian_equals_the_single_function_exactly(gas_due):
    args = _base_point(gas_due)
    new = [np.array(m) for m in sensitivity._step_jacobian()(*args)]  # CasADi's interpreter
    old = [np.array(m) for m in _old_step_jacobian()(*args)]
    assert [m.shape for m in new] == [m.shape for m in old] == [(141, 100), (141, 12)]
    assert all(np.array_equal(a, b) for a, b in zip(new, old))
    assert np.count_nonzero(new[0]) > 2500  # a real Jacobian, not zeros


@pytest.mark.slow
def test_compiled_jacobians_equal_the_interpreted_ones():
    """Slow tier: compiling the Jacobians takes about a minute on a fresh cache."""
    step, _ = sensitivity._jacobian_functions()
    for gas_due in (0.0, 1.0):
        args = _base_point(gas_due)
        compiled = [m.T.copy() for m in step(*args)]
        old = [np.array(m) for m in _old_step_jacobian()(*args)]
        assert all(np.array_equal(a, b) for a, b in zip(compiled, old))
