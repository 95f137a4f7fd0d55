"""The plant as CasADi functions: right-hand side, outputs, RK4 step and the discrete step.

One symbolic model serves everything: the right-hand side and outputs (for Jacobians,
linearization and the EKF), a deterministic RK4 step (for exact step sensitivities),
and the discrete plant step that adds what the kernel does between evaluations
(sticky valves, measurement noise from its generator, the sampled analyzers with their
dead times, and the interlocks on the true state). Functions have named inputs and
outputs and are built once per configuration.

The discrete step advances t_k -> t_(k+1) and reports the measurement at t_(k+1), which
is when the kernel's output call sees the new state. Everything that does not depend on
the plant state - disturbance signals, measurement noise, analyzer sample instants - is
an input, generated outside (disturbances.py, noise.py, analyzers.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache

import casadi as ca

from tep_casadi import constants as k
from tep_casadi import equations, tags
from tep_casadi.disturbances import STEP_H

NX = len(tags.STATES)
NU = len(tags.XMV)
NY = len(tags.XMEAS)
NW = len(tags.DISTURBANCE_SIGNALS)
NT = len(tags.TRUE_OUTPUTS)
N_GAS = len(tags.GAS_ANALYZER)
N_PRODUCT = len(tags.PRODUCT_ANALYZER)
N_ANALYZED = N_GAS + N_PRODUCT

_CONTINUOUS_IDX = tuple(tags.XMEAS.index(n) for n in tags.CONTINUOUS)
_GAS_IDX = tuple(tags.XMEAS.index(n) for n in tags.GAS_ANALYZER)
_PRODUCT_IDX = tuple(tags.XMEAS.index(n) for n in tags.PRODUCT_ANALYZER)


class Trip(IntEnum):
    """Interlock codes of tefunc ("Checking of Shut-Down-Constraints"), in check order."""

    NONE = 0
    REACTOR_PRESSURE_HIGH = 1
    REACTOR_LEVEL_HIGH = 2
    REACTOR_LEVEL_LOW = 3
    REACTOR_TEMPERATURE_HIGH = 4
    SEPARATOR_LEVEL_HIGH = 5
    SEPARATOR_LEVEL_LOW = 6
    STRIPPER_LEVEL_HIGH = 7
    STRIPPER_LEVEL_LOW = 8

    @property
    def reason(self) -> str | None:
        """Stable snake_case reason, or None."""
        return None if self is Trip.NONE else self.name.lower()


def _true(vec, name: str):
    return vec[tags.TRUE_OUTPUTS.index(name)]


def _trip_code(true_out):
    """The kernel's interlock code: each violated check overwrites the previous one."""
    checks = (
        _true(true_out, "reactor_pressure_true") > k.TRIP_REACTOR_PRESSURE_KPA,
        _true(true_out, "reactor_liquid_volume") > k.TRIP_REACTOR_VOLUME_M3[1],
        _true(true_out, "reactor_liquid_volume") < k.TRIP_REACTOR_VOLUME_M3[0],
        _true(true_out, "reactor_temperature_true") > k.TRIP_REACTOR_TEMPERATURE_C,
        _true(true_out, "separator_liquid_volume") > k.TRIP_SEPARATOR_VOLUME_M3[1],
        _true(true_out, "separator_liquid_volume") < k.TRIP_SEPARATOR_VOLUME_M3[0],
        _true(true_out, "stripper_liquid_volume") > k.TRIP_STRIPPER_VOLUME_M3[1],
        _true(true_out, "stripper_liquid_volume") < k.TRIP_STRIPPER_VOLUME_M3[0],
    )
    code = ca.SX(0)
    for trip, cond in zip(list(Trip)[1:], checks):
        code = ca.if_else(cond, float(trip.value), code)
    return code


@dataclass(frozen=True)
class PlantFunctions:
    """The compiled-ready CasADi functions of one model configuration."""

    rhs: ca.Function  # (x, vcv, w) -> (xdot)
    outputs: ca.Function  # (x, w) -> (xmeas, true)
    rk4: ca.Function  # (x, vcv, w0, wh, w1) -> (x_next)
    step: ca.Function  # discrete plant step, see build()
    initial: ca.Function  # (x, w) -> (y, an_held, an_sample, trip, true)


def build(step_h: float = STEP_H) -> PlantFunctions:
    """Build the plant functions (memoized: they are pure and the same for every
    option flag; the flags act on the exogenous inputs). ``step_h`` is the RK4 step: the
    reference kernel's 1.8 s for the plant; a shadow may integrate its model coarser
    (docs/estimation.md, "The shadow's step")."""
    return _build(float(step_h))


@lru_cache(maxsize=None)
def _build(step_h: float) -> PlantFunctions:
    x = ca.SX.sym("x", NX)
    vcv = ca.SX.sym("vcv", NU)
    w = ca.SX.sym("w", NW)
    eq = equations.evaluate(ca.vertsplit(x), ca.vertsplit(vcv), ca.vertsplit(w))
    rhs = ca.Function("tep_rhs", [x, vcv, w], [ca.vertcat(*eq.xdot)], ["x", "vcv", "w"], ["xdot"])
    outputs = ca.Function(
        "tep_outputs", [x, w], [ca.vertcat(*eq.xmeas), ca.vertcat(*eq.true_outputs)],
        ["x", "w"], ["xmeas", "true"],
    )

    # --- RK4 over one fixed step (the reference kernel's default integrator) -------------
    w0, wh, w1 = (ca.SX.sym(n, NW) for n in ("w0", "wh", "w1"))
    h = float(step_h)
    k1 = rhs(x, vcv, w0)
    k2 = rhs(x + (0.5 * h) * k1, vcv, wh)
    k3 = rhs(x + (0.5 * h) * k2, vcv, wh)
    k4 = rhs(x + h * k3, vcv, w1)
    x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    rk4 = ca.Function("tep_rk4", [x, vcv, w0, wh, w1], [x_next], ["x", "vcv", "w0", "wh", "w1"], ["x_next"])

    # --- Discrete plant step -------------------------------------------------------------
    vcv_prev = ca.SX.sym("vcv", NU)
    held = ca.SX.sym("an_held", N_ANALYZED)
    sample = ca.SX.sym("an_sample", N_ANALYZED)
    tripped = ca.SX.sym("tripped")
    xmv = ca.SX.sym("xmv", NU)
    band = ca.SX.sym("band", NU)  # stiction dead band vst * ivst, %
    first = ca.SX.sym("first")  # 1 at t = 0: the kernel then sets vcv = xmv
    gas_due = ca.SX.sym("gas_due")
    prod_due = ca.SX.sym("product_due")
    v_cont = ca.SX.sym("v_continuous", len(_CONTINUOUS_IDX))
    v_gas = ca.SX.sym("v_gas", N_GAS)
    v_gas_trip = ca.SX.sym("v_gas_if_tripped", N_GAS)
    v_prod = ca.SX.sym("v_product", N_PRODUCT)
    v_prod_trip = ca.SX.sym("v_product_if_tripped", N_PRODUCT)

    # Sticky valves and limits (tefunc, end of "Calculation of State Derivative")
    move = ca.logic_or(first > 0.5, ca.fabs(vcv_prev - xmv) > band)
    vcv_now = ca.fmin(ca.fmax(ca.if_else(move, xmv, vcv_prev), 0.0), 100.0)
    x_new = ca.if_else(tripped > 0.5, x, rk4(x, vcv_now, w0, wh, w1))

    y_clean, true_new = outputs(x_new, w1)
    code = _trip_code(true_new)
    ok = code == 0
    # "Adding of Measurement Noise": continuous values, only while no interlock is active
    y = [None] * NY
    for j, i in enumerate(_CONTINUOUS_IDX):
        y[i] = y_clean[i] + ca.if_else(ok, v_cont[j], 0.0)
    # "Analyzer Outputs": at a sample, show the value sampled one period ago plus noise,
    # and take a new sample; otherwise hold
    gas_noise = ca.if_else(ok, v_gas, v_gas_trip)
    prod_noise = ca.if_else(ok, v_prod, v_prod_trip)
    held_next, sample_next = [], []
    for j, i in enumerate(_GAS_IDX + _PRODUCT_IDX):
        due, noise = (gas_due, gas_noise[j]) if j < N_GAS else (prod_due, prod_noise[j - N_GAS])
        held_next.append(ca.if_else(due > 0.5, sample[j] + noise, held[j]))
        sample_next.append(ca.if_else(due > 0.5, y_clean[i], sample[j]))
        y[i] = held_next[-1]
    tripped_next = ca.if_else(code > 0, 1.0, tripped)
    step = ca.Function(
        "tep_step",
        [x, vcv_prev, held, sample, tripped, xmv, band, first, w0, wh, w1,
         gas_due, prod_due, v_cont, v_gas, v_gas_trip, v_prod, v_prod_trip],
        [x_new, vcv_now, ca.vertcat(*held_next), ca.vertcat(*sample_next), tripped_next,
         ca.vertcat(*y), code, true_new],
        ["x", "vcv", "an_held", "an_sample", "tripped", "xmv", "band", "first", "w0", "wh", "w1",
         "gas_due", "product_due", "v_continuous", "v_gas", "v_gas_if_tripped", "v_product", "v_product_if_tripped"],
        ["x_next", "vcv_next", "an_held_next", "an_sample_next", "tripped_next", "y", "trip", "true"],
    )

    # --- The output call at t = 0: analyzers primed with the current values, no noise
    # (tefunc, time == 0)
    y0, true0 = outputs(x, w)
    an0 = ca.vertcat(*[y0[i] for i in _GAS_IDX + _PRODUCT_IDX])
    initial = ca.Function(
        "tep_initial", [x, w], [y0, an0, an0, _trip_code(true0), true0],
        ["x", "w"], ["y", "an_held", "an_sample", "trip", "true"],
    )
    return PlantFunctions(rhs=rhs, outputs=outputs, rk4=rk4, step=step, initial=initial)


N_CARRIED = 5  # x, vcv, an_held, an_sample, tripped


def chunk(functions: PlantFunctions, n_steps: int) -> ca.Function:
    """``n_steps`` discrete steps as one function (a loop in the generated C).

    Carried (in and out, final values only): x, vcv, an_held, an_sample, tripped. Per
    step (one column each): the XMVs, stiction bands, first-call flag, disturbance
    signals at the three stage times, analyzer sample flags and the noise; out: y, trip,
    true.
    """
    step = functions.step
    loop = step.mapaccum(f"tep_loop{n_steps}", n_steps, N_CARRIED)
    ins = [ca.MX.sym(step.name_in(i), step.size1_in(i), step.size2_in(i) * (1 if i < N_CARRIED else n_steps))
           for i in range(step.n_in())]
    outs = loop(*ins)
    final = [o[:, -1] for o in outs[:N_CARRIED]]
    return ca.Function(f"tep_chunk{n_steps}", ins, final + list(outs[N_CARRIED:]),
                       [step.name_in(i) for i in range(step.n_in())],
                       [step.name_out(i) for i in range(step.n_out())])
