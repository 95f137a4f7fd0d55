"""The plant equations of the revised Tennessee Eastman process, as pure functions.

A port of ``tefunc`` in ``temexd_mod.c`` (Bathelt, Ricker and Jelali, 2015, version 1.3.3):
the block from "Retrieving of Current States" to "Calculation of Heat Transfer in
Stripper" (the process algebra), "Setting of Measured Values" and "Analyzer Outputs"
(the noise-free measurements), the monitoring outputs, and "Calculation of State
Derivative". Everything stateful in the kernel (random generators, disturbance splines,
analyzer sampling, sticky valves, time) lives elsewhere; here the disturbances arrive
as the already-evaluated signal vector ``w`` (tags.DISTURBANCE_SIGNALS) and the valve
commands after stiction as ``vcv``. The functions accept CasADi symbols.

Indexing inside this module follows the kernel's own arrays (``xst``, ``ftm``, ``fcm``,
``hst``); those are internal to the equations and named after their C counterparts so
the port can be read line by line against the source.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import casadi as ca

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.constants import f32
from tep_casadi.thermo import Phase, enthalpy, liquid_density, temperature, vapor_pressure

_W = tags.DISTURBANCE_SIGNALS
_NC = k.N_COMPONENTS

# Newton starting temperatures, deg C: the Mode-1 base case of each vessel.
_GUESS_REACTOR_C = 120.4
_GUESS_SEPARATOR_C = 80.1
_GUESS_STRIPPER_C = 65.7
_GUESS_HEADER_C = 86.1


def _pos(z):
    return ca.fmax(z, 0.0)


@dataclass(frozen=True)
class PlantEquations:
    """The outputs of one evaluation: derivatives, measurements and true outputs."""

    xdot: list
    xmeas: list  # 41 noise-free values; 23-41 are the instantaneous analyzer compositions
    true_outputs: list
    internals: dict  # the kernel's named intermediates (ftm, fcm, hst, tcr, ...), for parity tests


def evaluate(x: Sequence, vcv: Sequence, w: Sequence) -> PlantEquations:
    """Evaluate the kernel's equations at state ``x`` (50), valve commands ``vcv`` (12),
    and disturbance signals ``w`` (tags.DISTURBANCE_SIGNALS)."""
    walk = [w[i] for i in range(tags.N_WALKS)]
    idv_step = [w[_W.index(f"step_{tags.IDV.tags[i].name}")] for i in range(7)]

    # --- Determination of Disturbed Values ------------------------------------------
    xst = [0.0] * 104
    tst = [0.0] * 13
    for i in range(_NC):
        xst[i] = k.D_FEED_COMPOSITION[i]
        xst[8 + i] = k.E_FEED_COMPOSITION[i]
        xst[16 + i] = k.A_FEED_COMPOSITION[i]
    xst[24] = walk[0] - idv_step[0] * 0.03 - idv_step[1] * 0.00243719
    xst[25] = walk[1] + idv_step[1] * 0.005
    xst[26] = 1.0 - xst[24] - xst[25]
    for i in range(27, 32):
        xst[i] = 0.0
    tst[0] = walk[2] + idv_step[2] * 5.0
    tst[3] = walk[3]
    tcwr = walk[4] + idv_step[3] * 5.0
    tcws = walk[5] + idv_step[4] * 5.0
    r1f = walk[6]
    r2f = walk[7]
    tst[2] = walk[12]
    tst[1] = walk[13]
    vrng = list(k.VALVE_RANGE)
    vrng[2] = walk[14]
    vrng[0] = walk[15]
    vrng[1] = walk[16]
    vrng[3] = walk[17]
    vrng[9] = walk[18]
    vrng[10] = walk[19]

    # --- Retrieving of Current States -------------------------------------------------
    ucvr = [x[i] for i in range(3)] + [0.0] * 5
    ucvs = [x[i + 9] for i in range(3)] + [0.0] * 5
    uclr = [0.0] * 3 + [x[i] for i in range(3, 8)]
    ucls = [0.0] * 3 + [x[i + 9] for i in range(3, 8)]
    uclc = [x[i + 18] for i in range(_NC)]
    ucvv = [x[i + 27] for i in range(_NC)]
    etr, ets, etc, etv = x[8], x[17], x[26], x[35]
    twr, tws = x[36], x[37]
    vpos = [x[i + 38] for i in range(12)]

    # --- Collective holdups, compositions, specific energies ------------------------------
    utlr = sum(uclr[1:], uclr[0])
    utls = sum(ucls[1:], ucls[0])
    utlc = sum(uclc[1:], uclc[0])
    utvv = sum(ucvv[1:], ucvv[0])
    # Normalizations multiply by one reciprocal (the kernel divides each time; the two
    # differ by at most an ulp, which the parity tests bound).
    inv_lr, inv_ls, inv_lc, inv_vv = 1.0 / utlr, 1.0 / utls, 1.0 / utlc, 1.0 / utvv
    xlr = [u * inv_lr for u in uclr]
    xls = [u * inv_ls for u in ucls]
    xlc = [u * inv_lc for u in uclc]
    xvv = [u * inv_vv for u in ucvv]
    esr, ess, esc, esv = etr * inv_lr, ets * inv_ls, etc * inv_lc, etv * inv_vv

    # --- Temperatures (tesub2_) -------------------------------------------------------
    tcr = temperature(xlr, esr, Phase.LIQUID, _GUESS_REACTOR_C)
    tkr = tcr + k.KELVIN_OFFSET
    tcs = temperature(xls, ess, Phase.LIQUID, _GUESS_SEPARATOR_C)
    tks = tcs + k.KELVIN_OFFSET
    tcc = temperature(xlc, esc, Phase.LIQUID, _GUESS_STRIPPER_C)
    tcv = temperature(xvv, esv, Phase.VAPOR_PV, _GUESS_HEADER_C)
    tkv = tcv + k.KELVIN_OFFSET

    # --- Densities and volumes ----------------------------------------------------------
    dlr = liquid_density(xlr, tcr)
    dls = liquid_density(xls, tcs)
    dlc = liquid_density(xlc, tcc)
    vlr = utlr / dlr
    vls = utls / dls
    vlc = utlc / dlc
    vvr = k.REACTOR_VOLUME - vlr
    vvs = k.SEPARATOR_VOLUME - vls

    # --- Pressures ---------------------------------------------------------------------
    rg = k.GAS_CONSTANT
    ppr = [0.0] * _NC
    pps = [0.0] * _NC
    ptr = 0.0
    pts = 0.0
    for i in range(3):
        ppr[i] = ucvr[i] * rg * tkr / vvr
        ptr = ptr + ppr[i]
        pps[i] = ucvs[i] * rg * tks / vvs
        pts = pts + pps[i]
    for i in range(3, _NC):
        ppr[i] = vapor_pressure(i, tcr) * xlr[i]
        ptr = ptr + ppr[i]
        pps[i] = vapor_pressure(i, tcs) * xls[i]
        pts = pts + pps[i]
    ptv = utvv * rg * tkv / k.HEADER_VOLUME
    inv_ptr, inv_pts = 1.0 / ptr, 1.0 / pts
    xvr = [p * inv_ptr for p in ppr]
    xvs = [p * inv_pts for p in pps]
    utvr = ptr * vvr / rg / tkr
    utvs = pts * vvs / rg / tks
    for i in range(3, _NC):
        ucvr[i] = utvr * xvr[i]
        ucvs[i] = utvs * xvs[i]

    # --- Reaction kinetics ------------------------------------------------------------------
    rr = [ca.exp(a - b / tkr) for a, b in k.ARRHENIUS]
    rr[0] = rr[0] * r1f
    rr[1] = rr[1] * r2f
    rr.append(rr[2] * k.RATE_4_OVER_3)
    both_positive = ca.logic_and(ppr[0] > 0.0, ppr[2] > 0.0)
    p_fac = (_pos(ppr[0]) ** k.PRESSURE_EXPONENT_A) * (_pos(ppr[2]) ** k.PRESSURE_EXPONENT_C)
    rr[0] = ca.if_else(both_positive, rr[0] * p_fac * ppr[3], 0.0)
    rr[1] = ca.if_else(both_positive, rr[1] * p_fac * ppr[4], 0.0)
    rr[2] = rr[2] * ppr[0] * ppr[4]
    rr[3] = rr[3] * ppr[0] * ppr[3]
    rr = [r * vvr for r in rr]
    crxr = [0.0] * _NC
    crxr[0] = -rr[0] - rr[1] - rr[2]
    crxr[2] = -rr[0] - rr[1]
    crxr[3] = -rr[0] - rr[3] * 1.5
    crxr[4] = -rr[1] - rr[2]
    crxr[5] = rr[2] + rr[3]
    crxr[6] = rr[0]
    crxr[7] = rr[1]
    rh = rr[0] * k.HEAT_OF_REACTION[0] + rr[1] * k.HEAT_OF_REACTION[1]

    # --- Stream compositions and molecular weights ------------------------------------------
    xmws = [0.0] * 13
    for i in range(_NC):
        xst[i + 40] = xvv[i]
        xst[i + 56] = xvr[i]
        xst[i + 64] = xvs[i]
        xst[i + 72] = xvs[i]
        xst[i + 80] = xls[i]
        xst[i + 96] = xlc[i]
    for stream, base in ((0, 0), (1, 8), (5, 40), (7, 56), (8, 64), (9, 72)):
        xmws[stream] = sum(xst[base + i] * k.MOLECULAR_WEIGHT[i] for i in range(_NC))
    tst[5] = tcv
    tst[7] = tcr
    tst[8] = tcs
    tst[9] = tcs
    tst[10] = tcs
    tst[12] = tcc
    hst = [0.0] * 13
    hst[0] = enthalpy(xst[0:8], tst[0], Phase.VAPOR)
    hst[1] = enthalpy(xst[8:16], tst[1], Phase.VAPOR)
    hst[2] = enthalpy(xst[16:24], tst[2], Phase.VAPOR)
    hst[3] = enthalpy(xst[24:32], tst[3], Phase.VAPOR)
    hst[5] = enthalpy(xst[40:48], tst[5], Phase.VAPOR)
    hst[7] = enthalpy(xst[56:64], tst[7], Phase.VAPOR)
    hst[8] = enthalpy(xst[64:72], tst[8], Phase.VAPOR)
    hst[9] = hst[8]
    hst[10] = enthalpy(xst[80:88], tst[10], Phase.LIQUID)
    hst[12] = enthalpy(xst[96:104], tst[12], Phase.LIQUID)

    # --- Flows ------------------------------------------------------------------------------
    ftm = [0.0] * 13
    ftm[0] = vpos[0] * vrng[0] / f32(100.0)
    ftm[1] = vpos[1] * vrng[1] / f32(100.0)
    ftm[2] = vpos[2] * (1.0 - idv_step[5]) * vrng[2] / f32(100.0)
    ftm[3] = vpos[3] * (1.0 - idv_step[6] * 0.2) * vrng[3] / f32(100.0) + 1e-10
    ftm[10] = vpos[6] * vrng[6] / f32(100.0)
    ftm[12] = vpos[7] * vrng[7] / f32(100.0)
    uac = vpos[8] * vrng[8] * (walk[8] + 1.0) / f32(100.0)
    fwr = vpos[9] * vrng[9] / f32(100.0)
    fws = vpos[10] * vrng[10] / f32(100.0)
    agsp = (vpos[11] + f32(150.0)) / f32(100.0)

    dlp = _pos(ptv - ptr)
    flms = ca.sqrt(dlp) * 1937.6
    ftm[5] = flms / xmws[5]
    dlp = _pos(ptr - pts)
    flms = ca.sqrt(dlp) * 4574.21 * (1.0 - walk[11] * 0.25)
    ftm[7] = flms / xmws[7]
    dlp = _pos(pts - f32(760.0))
    flms = vpos[5] * 0.151169 * ca.sqrt(dlp)
    ftm[9] = flms / xmws[9]
    pr = ca.fmin(ca.fmax(ptv / pts, f32(1.0)), k.COMPRESSOR_MAX_PRESSURE_RATIO)
    flcoef = k.COMPRESSOR_MAX_FLOW / 1.197
    flms = k.COMPRESSOR_MAX_FLOW + flcoef * (f32(1.0) - pr * (pr * pr))
    cpdh = flms * (tcs + 273.15) * 1.8e-6 * 1.9872 * (ptv - pts) / (xmws[8] * pts)
    dlp = _pos(ptv - pts)
    flms = flms - vpos[4] * 53.349 * ca.sqrt(dlp)
    flms = ca.fmax(flms, 0.001)
    ftm[8] = flms / xmws[8]
    hst[8] = hst[8] + cpdh / ftm[8]

    fcm = [0.0] * 104
    for i in range(_NC):
        for stream in (0, 1, 2, 3, 5, 7, 8, 9, 10, 12):
            fcm[stream * 8 + i] = xst[stream * 8 + i] * ftm[stream]

    # --- Stripper split ----------------------------------------------------------------------
    tmpfac = ca.if_else(
        tcc > f32(170.0),
        tcc - f32(120.262),
        ca.if_else(tcc < f32(5.292), f32(0.1), f32(363.744) / (f32(177.0) - tcc) - f32(2.22579488)),
    )
    vovrl = ftm[3] / ca.fmax(ftm[10], 1e-30) * tmpfac
    running = ftm[10] > f32(0.1)
    sfr = list(k.SPLIT_FRACTION)
    for idx, (coef, idle) in zip(
        range(3, 8),
        ((f32(8.501), f32(0.9999)), (f32(11.402), f32(0.999)), (f32(11.795), f32(0.999)),
         (f32(0.048), f32(0.99)), (f32(0.0242), f32(0.98))),
    ):
        sfr[idx] = ca.if_else(running, vovrl * coef / (vovrl * coef + f32(1.0)), idle)
    fin = [fcm[i + 24] + fcm[i + 80] for i in range(_NC)]
    for i in range(_NC):
        fcm[i + 32] = sfr[i] * fin[i]
        fcm[i + 88] = fin[i] - fcm[i + 32]
    ftm[4] = sum(fcm[32 + i] for i in range(_NC))
    ftm[11] = sum(fcm[88 + i] for i in range(_NC))
    inv_overhead, inv_bottoms = 1.0 / ftm[4], 1.0 / ftm[11]
    for i in range(_NC):
        xst[i + 32] = fcm[i + 32] * inv_overhead
        xst[i + 88] = fcm[i + 88] * inv_bottoms
    tst[4] = tcc
    tst[11] = tcc
    hst[4] = enthalpy(xst[32:40], tst[4], Phase.VAPOR)
    hst[11] = enthalpy(xst[88:96], tst[11], Phase.LIQUID)
    ftm[6] = ftm[5]
    hst[6] = hst[5]
    tst[6] = tst[5]
    for i in range(_NC):
        xst[i + 48] = xst[i + 40]
        fcm[i + 48] = fcm[i + 40]

    # --- Heat transfer ------------------------------------------------------------------------
    vlr_scaled = vlr / f32(7.8)
    uarlev = ca.if_else(
        vlr_scaled > f32(50.0), f32(1.0),
        ca.if_else(vlr_scaled < f32(10.0), f32(0.0), vlr * f32(0.025) / f32(7.8) - f32(0.25)),
    )
    uar = uarlev * (agsp * agsp * f32(-0.5) + agsp * f32(2.75) - f32(2.5)) * 0.85549
    qur = uar * (twr - tcr) * (1.0 - walk[9] * 0.35)
    ratio = ftm[7] / f32(3528.73)
    ratio = ratio * ratio
    uas = (f32(1.0) - f32(1.0) / (ratio * ratio + f32(1.0))) * f32(0.404655)
    qus = uas * (tws - tst[7]) * (1.0 - walk[10] * 0.25)
    quc = ca.if_else(tcc < f32(100.0), uac * (f32(100.0) - tcc), 0.0)

    # --- Setting of Measured Values (noise-free) ----------------------------------------------
    xmeas = [0.0] * 41
    xmeas[0] = ftm[2] * f32(0.359) / f32(35.3145)
    xmeas[1] = ftm[0] * xmws[0] * k.KG_PER_LB
    xmeas[2] = ftm[1] * xmws[1] * k.KG_PER_LB
    xmeas[3] = ftm[3] * f32(0.359) / f32(35.3145)
    xmeas[4] = ftm[8] * f32(0.359) / f32(35.3145)
    xmeas[5] = ftm[5] * f32(0.359) / f32(35.3145)
    xmeas[6] = (ptr - k.TORR_PER_ATM) / k.TORR_PER_ATM * k.KPA_PER_ATM
    xmeas[7] = (vlr - k.REACTOR_LEVEL_OFFSET_FT3) / k.REACTOR_LEVEL_SPAN_FT3 * f32(100.0)
    xmeas[8] = tcr
    xmeas[9] = ftm[9] * f32(0.359) / f32(35.3145)
    xmeas[10] = tcs
    xmeas[11] = (vls - k.SEPARATOR_LEVEL_OFFSET_FT3) / k.SEPARATOR_LEVEL_SPAN_FT3 * f32(100.0)
    xmeas[12] = (pts - k.TORR_PER_ATM) / k.TORR_PER_ATM * k.KPA_PER_ATM
    xmeas[13] = ftm[10] / dls / f32(35.3145)
    xmeas[14] = (vlc - k.STRIPPER_LEVEL_OFFSET_FT3) / k.STRIPPER_VOLUME * f32(100.0)
    xmeas[15] = (ptv - k.TORR_PER_ATM) / k.TORR_PER_ATM * k.KPA_PER_ATM
    xmeas[16] = ftm[12] / dlc / f32(35.3145)
    xmeas[17] = tcc
    xmeas[18] = quc * 1040.0 * k.KG_PER_LB
    xmeas[19] = cpdh * 293.07
    xmeas[20] = twr
    xmeas[21] = tws
    # Analyzer Outputs (xcmp): instantaneous; sampling and dead time are in analyzers.py
    analyzer_sources = list(range(48, 54)) + list(range(72, 80)) + list(range(99, 104))
    for j, src in enumerate(analyzer_sources):
        xmeas[22 + j] = xst[src] * f32(100.0)

    # --- Calculation of State Derivative --------------------------------------------------------
    xdot = [0.0] * 50
    for i in range(_NC):
        xdot[i] = fcm[i + 48] - fcm[i + 56] + crxr[i]
        xdot[i + 9] = fcm[i + 56] - fcm[i + 64] - fcm[i + 72] - fcm[i + 80]
        xdot[i + 18] = fcm[i + 88] - fcm[i + 96]
        xdot[i + 27] = fcm[i] + fcm[i + 8] + fcm[i + 16] + fcm[i + 32] + fcm[i + 64] - fcm[i + 40]
    xdot[8] = hst[6] * ftm[6] - hst[7] * ftm[7] + rh + qur
    # The kernel keeps Downs and Vogel's original separator energy balance (its comment
    # gives a "correct" version, unused there and here).
    xdot[17] = hst[7] * ftm[7] - hst[8] * ftm[8] - hst[9] * ftm[9] - hst[10] * ftm[10] + qus
    xdot[26] = hst[3] * ftm[3] + hst[10] * ftm[10] - hst[4] * ftm[4] - hst[12] * ftm[12] + quc
    xdot[35] = (hst[0] * ftm[0] + hst[1] * ftm[1] + hst[2] * ftm[2] + hst[4] * ftm[4]
                + hst[8] * ftm[8] - hst[5] * ftm[5])
    xdot[36] = (fwr * f32(500.53) * (tcwr - twr) - qur * 1e6 / f32(1.8)) / k.REACTOR_COOLANT_HOLDUP
    xdot[37] = (fws * f32(500.53) * (tcws - tws) - qus * 1e6 / f32(1.8)) / k.CONDENSER_COOLANT_HOLDUP
    for i in range(12):
        xdot[i + 38] = (vcv[i] - vpos[i]) / k.VALVE_TAU_H[i]

    # --- True outputs (monitoring, interlock variables, cost) -------------------------------------
    to = {}
    to["reactor_pressure_true"] = xmeas[6]
    to["reactor_temperature_true"] = tcr
    to["reactor_liquid_volume"] = vlr / k.FT3_PER_M3
    to["separator_liquid_volume"] = vls / k.FT3_PER_M3
    to["stripper_liquid_volume"] = vlc / k.FT3_PER_M3
    for c in "acdefgh":
        to[f"reactor_rate_{c}"] = crxr["abcdefgh".index(c)] * k.KG_PER_LB
    for i, c in enumerate("abcdefgh"):
        to[f"reactor_partial_pressure_{c}"] = ppr[i] / k.TORR_PER_ATM * k.KPA_PER_ATM
    for j, c in enumerate("abcdef"):
        to[f"reactor_feed_{c}_true"] = xmeas[22 + j]
    for j, c in enumerate("abcdefgh"):
        to[f"purge_{c}_true"] = xmeas[28 + j]
    for j, c in enumerate("defgh"):
        to[f"product_{c}_true"] = xmeas[36 + j]
    for j, c in enumerate("abc"):
        to[f"feed4_{c}_true"] = xst[24 + j] * f32(100.0)
    to["product_rate_g"] = fcm[96 + 6] * k.KG_PER_LB
    to["product_rate_h"] = fcm[96 + 7] * k.KG_PER_LB
    to["product_rate_f"] = fcm[96 + 5] * k.KG_PER_LB
    prate = k.PRODUCT_RATE_GAIN * x[45] / k.PRODUCT_RATE_VALVE_BASE + k.PRODUCT_RATE_FLOOR
    purge_cost_terms = (xmeas[28], xmeas[30], xmeas[31], xmeas[32], xmeas[33], xmeas[34], xmeas[35])
    cost = (
        k.COST_COMPRESSOR * cpdh * 293.07
        + k.COST_STEAM * quc * 1040.0 * k.KG_PER_LB
        + ftm[9] * f32(0.359) / f32(35.3145) * k.COST_PURGE_FACTOR
        * sum(c * v for c, v in zip(k.COST_PURGE_COMPONENT, purge_cost_terms))
        + prate * sum(c * v for c, v in zip(k.COST_PRODUCT_COMPONENT, (xmeas[36], xmeas[37], xmeas[38])))
    )
    to["operating_cost_per_hour"] = cost
    to["operating_cost_per_product"] = f32(100.0) * cost / prate
    to["a_feed_temperature"] = tst[2]
    to["d_feed_temperature"] = tst[0]
    to["e_feed_temperature"] = tst[1]
    to["c_feed_temperature"] = tst[3]
    to["reactor_coolant_inlet_temperature"] = tcwr
    to["reactor_coolant_flow"] = fwr * k.GPM_TO_M3_PER_H
    to["condenser_coolant_inlet_temperature"] = tcws
    to["condenser_coolant_flow"] = fws * k.GPM_TO_M3_PER_H
    true_outputs = [to[name] for name in tags.TRUE_OUTPUTS.names]
    internals = {
        "tcr": [tcr], "tcs": [tcs], "tcc": [tcc], "tcv": [tcv], "ptr": [ptr], "pts": [pts], "ptv": [ptv],
        "vlr": [vlr], "vls": [vls], "vlc": [vlc], "ftm": ftm, "fcm": fcm, "hst": hst, "xst": xst,
        "crxr": crxr, "rr": rr, "ppr": ppr, "pps": pps, "sfr": sfr, "qur": [qur], "qus": [qus], "quc": [quc],
        "cpdh": [cpdh], "xmws": xmws,
    }
    return PlantEquations(xdot=xdot, xmeas=xmeas, true_outputs=true_outputs, internals=internals)
