"""The temperature inverse converges to the root of the kernel's enthalpy everywhere."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tep_casadi.thermo import Phase, enthalpy, temperature


def _composition(draw_weights, liquid):
    z = np.asarray(draw_weights, float)
    if liquid:  # liquids hold D..H and traces of A..C
        z[:3] *= 0.05
    return z / z.sum()


@settings(max_examples=300, deadline=None)
@given(
    weights=st.lists(st.floats(0.01, 1.0), min_size=8, max_size=8),
    t_c=st.floats(0.0, 250.0),
    phase=st.sampled_from([Phase.LIQUID, Phase.VAPOR_PV]),
)
def test_newton_recovers_temperature(weights, t_c, phase):
    z = _composition(weights, phase == Phase.LIQUID)
    guess = 120.4 if phase == Phase.LIQUID else 86.1
    t = float(temperature(z, enthalpy(z, t_c, phase), phase, guess))
    assert abs(t - t_c) <= 1e-11 * max(1.0, abs(t_c))
