"""The ported equations against the reference C kernel at the base case.

The base state is a near-steady state: its derivatives are 1e-8..1e-3 while the flows
that cancel in them are 1e2..1e3. The model's intermediates (temperatures, pressures,
flows, enthalpies, rates) must agree with the kernel's to round-off; derivatives are
compared absolutely and relative to their own size, and at perturbed states where they
are large.
"""

import numpy as np
import pytest

import casadi as ca

pytest.importorskip("tep_studio.simulation.native", reason="tep-studio (test extra) not installed")

from kernel_harness import ReferenceKernel  # noqa: E402

from tep_casadi import constants as k  # noqa: E402
from tep_casadi import equations, tags  # noqa: E402
from tep_casadi.linearize import base_point  # noqa: E402
from tep_casadi.msflag import DEFAULT_MSFLAG  # noqa: E402
from tep_casadi.plant import build  # noqa: E402

# Offsets of the kernel's Process struct (temexd_mod.c "struct Process"), in doubles,
# after ProcessValues (264), DistVector (29), RandState (3) and ComponentData (112).
_PROCESS_FIELDS = [
    ("uclr", 8), ("ucvr", 8), ("utlr", 1), ("utvr", 1), ("xlr", 8), ("xvr", 8), ("etr", 1), ("esr", 1),
    ("tcr", 1), ("tkr", 1), ("dlr", 1), ("vlr", 1), ("vvr", 1), ("vtr", 1), ("ptr", 1), ("ppr", 8),
    ("crxr", 8), ("rr", 4), ("rh", 1), ("fwr", 1), ("twr", 1), ("qur", 1), ("hwr", 1), ("uar", 1),
    ("ucls", 8), ("ucvs", 8), ("utls", 1), ("utvs", 1), ("xls", 8), ("xvs", 8), ("ets", 1), ("ess", 1),
    ("tcs", 1), ("tks", 1), ("dls", 1), ("vls", 1), ("vvs", 1), ("vts", 1), ("pts", 1), ("pps", 8),
    ("fws", 1), ("tws", 1), ("qus", 1), ("hws", 1), ("uclc", 8), ("utlc", 1), ("xlc", 8), ("etc", 1),
    ("esc", 1), ("tcc", 1), ("dlc", 1), ("vlc", 1), ("vtc", 1), ("quc", 1), ("ucvv", 8), ("utvv", 1),
    ("xvv", 8), ("etv", 1), ("esv", 1), ("tcv", 1), ("tkv", 1), ("vtv", 1), ("ptv", 1), ("vcv", 12),
    ("vrng", 12), ("vtau", 12), ("ftm", 13), ("fcm", 104), ("xst", 104), ("xmws", 13), ("hst", 13),
    ("tst", 13), ("sfr", 8), ("cpflmx", 1), ("cpprmx", 1), ("cpdh", 1),
]


def kernel_internals(ref: ReferenceKernel) -> dict[str, np.ndarray]:
    raw = np.frombuffer(ref.kernel.snapshot().model_bytes, dtype=np.float64)
    out, offset = {}, 264 + 29 + 3 + 112
    for name, n in _PROCESS_FIELDS:
        out[name] = raw[offset:offset + n]
        offset += n
    return out


@pytest.fixture(scope="module")
def base():
    x, u, w = base_point()
    ref = ReferenceKernel(x, k.DEFAULT_SEED, int(DEFAULT_MSFLAG))
    ref.kernel.set_inputs(u, np.zeros(len(tags.IDV)))
    xdot_c = ref.derivative(0.0, x)
    return x, u, w, ref, xdot_c


def test_intermediates_match_kernel_to_round_off(base):
    x, u, w, ref, _ = base
    c = kernel_internals(ref)
    xs, us, ws = ca.SX.sym("x", 50), ca.SX.sym("u", 12), ca.SX.sym("w", len(tags.DISTURBANCE_SIGNALS))
    eq = equations.evaluate(ca.vertsplit(xs), ca.vertsplit(us), ca.vertsplit(ws))
    worst = {}
    for name, vals in eq.internals.items():
        f = ca.Function("f", [xs, us, ws], [ca.vertcat(*[ca.SX(v) for v in vals])])
        mine = np.array(f(x, u, w)).ravel()
        ref_vals = c[name][: mine.size]
        nz = np.abs(ref_vals) > 0
        rel = np.abs(mine - ref_vals)[nz] / np.abs(ref_vals[nz])
        worst[name] = rel.max() if rel.size else 0.0
        assert np.array_equal(mine[~nz], ref_vals[~nz]), name
    assert max(worst.values()) < 1e-13, worst


def test_base_case_derivatives(base, capsys):
    x, u, w, _, xdot_c = base
    xdot = np.array(build().rhs(x, u, w)).ravel()
    abs_err = np.abs(xdot - xdot_c)
    normwise = np.linalg.norm(xdot - xdot_c) / np.linalg.norm(xdot_c)
    with capsys.disabled():
        print(f"\nbase-case |xdot| = {np.linalg.norm(xdot_c):.3e} (largest {np.abs(xdot_c).max():.3e}, "
              f"smallest nonzero {np.abs(xdot_c[xdot_c != 0]).min():.3e}); max abs diff {abs_err.max():.2e}; "
              f"normwise rel diff {normwise:.2e}")
    assert abs_err.max() < 1e-10
    assert normwise < 1e-8
    # exact zeros (valve derivatives at their commanded positions) stay exact
    assert np.array_equal(xdot[xdot_c == 0], xdot_c[xdot_c == 0])


@pytest.mark.parametrize("trial", range(6))
def test_derivatives_off_steady_state(trial):
    rng = np.random.default_rng(trial)
    x, u, w = base_point()
    x = x * rng.uniform(0.97, 1.03, x.size)
    u = np.clip(u + rng.uniform(-10, 10, u.size), 0, 100)
    ref = ReferenceKernel(x, k.DEFAULT_SEED, int(DEFAULT_MSFLAG))
    ref.kernel.set_inputs(u, np.zeros(len(tags.IDV)))
    xdot_c = ref.derivative(0.01, x)  # t < 0.1 h: no disturbance renewal yet
    xdot = np.array(build().rhs(x, u, w)).ravel()
    rel = np.abs(xdot - xdot_c) / np.abs(xdot_c)
    assert rel.max() < 1e-9, (tags.STATES.tags[int(rel.argmax())].name, rel.max())
