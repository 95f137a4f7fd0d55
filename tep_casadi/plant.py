"""The plant as CasADi functions: right-hand side, outputs, RK4 step and the discrete step.

One symbolic model serves everything: the right-hand side and outputs (for Jacobians,
linearization and the EKF), a deterministic RK4 step (for exact step sensitivities),
and the discrete plant step that adds what the kernel does between evaluations
(sticky valves, measurement noise from its generator, the sampled analyzers with their
dead times, and the interlocks on the true state). Functions have named inputs and
outputs and are built once per configuration.

The discrete step advances t_k -> t_(k+1) and reports the measurement at t_(k+1), which
is when the kernel's output call sees the new state.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache

import casadi as ca

from tep_casadi import constants as k
from tep_casadi import equations, rng, tags
from tep_casadi.constants import f32
from tep_casadi.disturbances import STEP_H
from tep_casadi.msflag import MSFlag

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
_N_ADD_CONTINUOUS = 8  # xmeasadd 1-8 (MSFlag bit 0)
_N_ADD_ANALYZED = 24  # xmeasadd 9-32, drawn with the gas analyzer (MSFlag bit 0)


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

    msflag: MSFlag
    rhs: ca.Function  # (x, vcv, w) -> (xdot)
    outputs: ca.Function  # (x, w) -> (xmeas, true)
    rk4: ca.Function  # (x, vcv, w0, wh, w1) -> (x_next)
    step: ca.Function  # discrete plant step, see build()
    initial: ca.Function  # (x, w) -> (y, an_held, an_sample, an_clock, trip)


def _noise_std(msflag: MSFlag) -> tuple[tuple[float, ...], tuple[float, ...]]:
    if msflag & MSFlag.NO_MEASUREMENT_NOISE:  # teinit: amplitudes 0, draws still made
        return (0.0,) * NY, (0.0,) * len(k.ADDITIONAL_NOISE_STD)
    return k.XMEAS_NOISE_STD, k.ADDITIONAL_NOISE_STD


@lru_cache(maxsize=None)
def build(msflag: MSFlag) -> PlantFunctions:
    """Build the plant functions for ``msflag`` (memoized: they are pure)."""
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
    h = STEP_H
    k1 = rhs(x, vcv, w0)
    k2 = rhs(x + (0.5 * h) * k1, vcv, wh)
    k3 = rhs(x + (0.5 * h) * k2, vcv, wh)
    k4 = rhs(x + h * k3, vcv, w1)
    x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    rk4 = ca.Function("tep_rk4", [x, vcv, w0, wh, w1], [x_next], ["x", "vcv", "w0", "wh", "w1"], ["x_next"])

    # --- Discrete plant step -------------------------------------------------------------
    vcv_prev = ca.SX.sym("vcv_prev", NU)
    g_in = ca.SX.sym("rng")
    held = ca.SX.sym("an_held", N_ANALYZED)
    sample = ca.SX.sym("an_sample", N_ANALYZED)
    clock = ca.SX.sym("an_clock", 2)  # next gas and product sample times (tgas, tprod)
    tripped = ca.SX.sym("tripped")
    xmv = ca.SX.sym("xmv", NU)
    band = ca.SX.sym("band", NU)  # stiction dead band vst * ivst, %
    first = ca.SX.sym("first")  # 1 at t = 0: the kernel then sets vcv = xmv
    t_next = ca.SX.sym("t_next")

    # Sticky valves and limits (tefunc, end of "Calculation of State Derivative")
    move = ca.logic_or(first > 0.5, ca.fabs(vcv_prev - xmv) > band)
    vcv_now = ca.fmin(ca.fmax(ca.if_else(move, xmv, vcv_prev), 0.0), 100.0)
    x_new = ca.if_else(tripped > 0.5, x, rk4(x, vcv_now, w0, wh, w1))

    y_clean, true_new = outputs(x_new, w1)
    code = _trip_code(true_new)
    std, std_add = _noise_std(msflag)
    extra = bool(msflag & MSFlag.ADDITIONAL_MEASUREMENTS)

    # "Adding of Measurement Noise": continuous values, only while no interlock is active
    g = g_in
    g_c = g
    y_cont = []
    for i in _CONTINUOUS_IDX:
        g_c, v = rng.symbolic_gaussian(g_c, std[i])
        y_cont.append(y_clean[i] + v)
    if extra:
        for i in range(_N_ADD_CONTINUOUS):
            g_c, _ = rng.symbolic_gaussian(g_c, std_add[i])
    ok = code == 0
    g = ca.if_else(ok, g_c, g)
    y_cont = [ca.if_else(ok, yc, y_clean[i]) for yc, i in zip(y_cont, _CONTINUOUS_IDX)]

    tripped_new = ca.if_else(code > 0, 1.0, tripped)
    continuous = ca.Function(
        "tep_step_continuous",
        [x, vcv_prev, g_in, tripped, xmv, band, first, w0, wh, w1],
        [x_new, vcv_now, g, tripped_new, ca.vertcat(*y_cont), y_clean, code, true_new],
    )

    # "Analyzer Outputs": at a sample, show the value sampled one period ago plus noise
    # and take a new sample. Drawn only when due (a branch in the generated code: the
    # nineteen analyzer draws cost as much as the rest of the noise).
    def analyzer(idx: tuple[int, ...], offset: int, extra_draws: int, name: str) -> ca.Function:
        gs = ca.SX.sym("g")
        samp = ca.SX.sym("sample", len(idx))
        gg, noisy = gs, []
        for j, i in enumerate(idx):
            gg, v = rng.symbolic_gaussian(gg, std[i])
            noisy.append(samp[j] + v)
        for i in range(extra_draws):
            gg, _ = rng.symbolic_gaussian(gg, std_add[offset + i])
        draw = ca.Function(f"{name}_draw", [gs, samp], [gg, ca.vertcat(*noisy)])
        skip = ca.Function(f"{name}_skip", [gs, samp], [gs, samp])
        return ca.Function.conditional(name, [skip], draw)

    gas = analyzer(_GAS_IDX, _N_ADD_CONTINUOUS, _N_ADD_ANALYZED if extra else 0, "tep_gas_analyzer")
    product = analyzer(_PRODUCT_IDX, 0, 0, "tep_product_analyzer")

    mx = {n: ca.MX.sym(n, *s.shape) for n, s in (
        ("x", x), ("vcv", vcv_prev), ("rng", g_in), ("an_held", held), ("an_sample", sample),
        ("an_clock", clock), ("tripped", tripped), ("xmv", xmv), ("band", band), ("first", first),
        ("w0", w0), ("wh", wh), ("w1", w1), ("t_next", t_next))}
    c = continuous(mx["x"], mx["vcv"], mx["rng"], mx["tripped"], mx["xmv"], mx["band"], mx["first"],
                   mx["w0"], mx["wh"], mx["w1"])
    x_m, vcv_m, g_m, tripped_m, ycont_m, yclean_m, code_m, true_m = c
    gas_due = mx["t_next"] >= mx["an_clock"][0]
    prod_due = mx["t_next"] >= mx["an_clock"][1]
    held_m, sample_m = mx["an_held"], mx["an_sample"]
    g_m, gas_shown = gas(gas_due, g_m, sample_m[:N_GAS])
    g_m, prod_shown = product(prod_due, g_m, sample_m[N_GAS:])
    gas_new = ca.vertcat(*[yclean_m[i] for i in _GAS_IDX])
    prod_new = ca.vertcat(*[yclean_m[i] for i in _PRODUCT_IDX])
    held_next = ca.vertcat(ca.if_else(gas_due, gas_shown, held_m[:N_GAS]),
                           ca.if_else(prod_due, prod_shown, held_m[N_GAS:]))
    sample_next = ca.vertcat(ca.if_else(gas_due, gas_new, sample_m[:N_GAS]),
                             ca.if_else(prod_due, prod_new, sample_m[N_GAS:]))
    clock_next = ca.vertcat(
        mx["an_clock"][0] + ca.if_else(gas_due, k.GAS_ANALYZER_PERIOD_H, 0.0),
        mx["an_clock"][1] + ca.if_else(prod_due, k.PRODUCT_ANALYZER_PERIOD_H, 0.0),
    )
    y = [None] * NY
    for j, i in enumerate(_CONTINUOUS_IDX):
        y[i] = ycont_m[j]
    for j, i in enumerate(_GAS_IDX + _PRODUCT_IDX):
        y[i] = held_next[j]
    in_names = list(mx)
    step = ca.Function(
        "tep_step",
        [mx[n] for n in in_names],
        [x_m, vcv_m, g_m, held_next, sample_next, clock_next, tripped_m, ca.vertcat(*y), code_m, true_m],
        in_names,
        ["x_next", "vcv_next", "rng_next", "an_held_next", "an_sample_next", "an_clock_next", "tripped_next",
         "y", "trip", "true"],
    )

    # --- The output call at t = 0: analyzers primed, no noise (tefunc, time == 0) -------
    y0, true0 = outputs(x, w)
    an0 = ca.vertcat(*[y0[i] for i in _GAS_IDX + _PRODUCT_IDX])
    initial = ca.Function(
        "tep_initial", [x, w],
        [y0, an0, an0, ca.vertcat(f32(0.1), f32(0.25)), _trip_code(true0), true0],
        ["x", "w"], ["y", "an_held", "an_sample", "an_clock", "trip", "true"],
    )
    return PlantFunctions(msflag=msflag, rhs=rhs, outputs=outputs, rk4=rk4, step=step, initial=initial)


N_CARRIED = 7  # x, vcv, rng, an_held, an_sample, an_clock, tripped


def chunk(functions: PlantFunctions, n_steps: int) -> ca.Function:
    """``n_steps`` discrete steps as one function (a loop in the generated C).

    Carried (in and out, final values only): x, vcv, rng, an_held, an_sample, an_clock,
    tripped. Per step (one column each): xmv, band, first, w0, wh, w1, t_next; out: y,
    trip, true.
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
