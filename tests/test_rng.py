"""The kernel's generator: compiled and Python steps agree bit for bit."""

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tep_casadi import rng
from tep_casadi.codegen import compile_function

_N = 240


def _compiled_chain():
    g = ca.SX.sym("g")
    states = []
    x = g
    for _ in range(_N):
        x = rng.symbolic_next_state(x)
        states.append(x)
    return compile_function(ca.Function("rng_chain_test", [g], [ca.vertcat(*states)]))


CHAIN = _compiled_chain()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(1, 2**32 - 1))
def test_compiled_generator_is_bit_exact(seed):
    expected, g = [], float(seed)
    for _ in range(_N):
        g = rng.next_state(g)
        expected.append(g)
    got = np.array(CHAIN(float(seed))).ravel()
    assert np.array_equal(got, np.array(expected))
    assert all(0.0 <= v < 2**32 and v == int(v) for v in expected)


def test_double_arithmetic_not_integer_lcg():
    """From the kernel's default seed the first product exceeds 2^53 and rounds: the
    port follows the double arithmetic, not the exact integer recurrence."""
    g = 1431655765.0
    exact = (int(g) * 9228907) % 2**32
    assert rng.next_state(g) != exact
    assert rng.next_state(g) == (g * 9228907.0) % 2.0**32
