"""Exact Jacobians against central finite differences."""

import numpy as np
import pytest

from tep_casadi import tags
from tep_casadi.linearize import base_point, linearize, step_jacobian
from tep_casadi.plant import build

F = build()


def _fd(fun, x0, scale):
    """Central differences with steps of 1e-5 of each variable's scale (smaller steps
    lose digits to round-off on the tiny stripper holdups)."""
    cols = []
    for i in range(x0.size):
        h = 1e-5 * scale[i]
        e = np.zeros_like(x0)
        e[i] = h
        cols.append((fun(x0 + e) - fun(x0 - e)) / (2 * h))
    return np.column_stack(cols)


def _close(exact, approx, rtol=2e-5):
    scale = np.maximum(np.abs(exact).max(axis=1, keepdims=True), 1e-12)
    return np.abs(exact - approx) / scale


@pytest.mark.parametrize("perturb", [0.0, 0.02])
def test_rhs_and_output_jacobians(perturb):
    x, u, w = base_point()
    x = x * (1 + perturb * np.sin(np.arange(x.size)))
    lin = linearize(x, u, w)
    scale = np.maximum(np.abs(x), 1e-3)
    a_fd = _fd(lambda z: np.array(F.rhs(z, u, w)).ravel(), x, scale)
    c_fd = _fd(lambda z: np.array(F.outputs(z, w)[0]).ravel(), x, scale)
    b_fd = _fd(lambda v: np.array(F.rhs(x, v, w)).ravel(), u, np.ones(u.size) * 100)
    assert _close(lin.A, a_fd).max() < 2e-5
    assert _close(lin.C, c_fd).max() < 2e-5
    assert _close(lin.B, b_fd).max() < 2e-5


def test_step_jacobian():
    x, u, w = base_point()
    _, ax, au = step_jacobian(x, u, w, w, w)
    scale = np.maximum(np.abs(x), 1e-3)
    ax_fd = _fd(lambda z: np.array(F.rk4(z, u, w, w, w)).ravel(), x, scale)
    au_fd = _fd(lambda v: np.array(F.rk4(x, v, w, w, w)).ravel(), u, np.ones(u.size) * 100)
    assert _close(ax, ax_fd).max() < 2e-5
    assert _close(au, au_fd).max() < 2e-5


def test_statespace_has_named_signals():
    sys = linearize().to_statespace()
    assert sys.input_labels == list(tags.XMV.names)
    assert sys.output_labels == list(tags.XMEAS.names)
    assert sys.nstates == len(tags.STATES)
    # the open-loop TEP is unstable at the base case
    assert np.max(np.real(np.linalg.eigvals(sys.A))) > 0
