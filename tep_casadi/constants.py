"""Physical constants of the revised Tennessee Eastman kernel, as facts.

Every number below is ported from ``temexd_mod.c`` (version 1.3.3, Bathelt, Ricker and
Jelali, 2015), function ``teinit`` unless a block says otherwise. The C code writes
most constants through a ``(float)`` cast and stores them as ``double``; ``f32`` applies
the same rounding so that the model reproduces the kernel to the last bit. Literals that
the C code leaves uncast are written as plain floats. Units are the kernel's imperial
ones (lb-mol, ft3, Torr, deg C, MM Btu) unless a name says otherwise.
"""

from __future__ import annotations

import struct


def f32(value: float) -> float:
    """The C expression ``(double)(float)value``: round to single precision."""
    return struct.unpack("f", struct.pack("f", value))[0]


def _f32s(values: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(f32(v) for v in values)


N_COMPONENTS = 8  # components A..H

# --- teinit: "Component Data" (const_ struct) -------------------------------------
MOLECULAR_WEIGHT = _f32s((2.0, 25.4, 28.0, 32.0, 46.0, 48.0, 62.0, 76.0))  # xmw, kg/kmol
VAPOR_PRESSURE_A = _f32s((0.0, 0.0, 0.0, 15.92, 16.35, 16.35, 16.43, 17.21))  # avp, ln(Torr)
VAPOR_PRESSURE_B = _f32s((0.0, 0.0, 0.0, -1444.0, -2114.0, -2114.0, -2748.0, -3318.0))  # bvp
VAPOR_PRESSURE_C = _f32s((0.0, 0.0, 0.0, 259.0, 265.5, 265.5, 232.9, 249.6))  # cvp, deg C
DENSITY_A = _f32s((1.0, 1.0, 1.0, 23.3, 33.9, 32.8, 49.9, 50.5))  # ad
DENSITY_B = _f32s((0.0, 0.0, 0.0, -0.07, -0.0957, -0.0995, -0.0191, -0.0541))  # bd
DENSITY_C = _f32s((0.0, 0.0, 0.0, -2e-4, -1.52e-4, -2.33e-4, -4.25e-4, -1.5e-4))  # cd
# liquid heat capacity coefficients (ah uncast; bh, ch cast only where zero)
LIQUID_CP_A = (1e-6, 1e-6, 1e-6, 9.6e-7, 5.73e-7, 6.52e-7, 5.15e-7, 4.71e-7)  # ah
LIQUID_CP_B = (0.0, 0.0, 0.0, 8.7e-9, 2.41e-9, 2.18e-9, 5.65e-10, 8.7e-10)  # bh
LIQUID_CP_C = (0.0, 0.0, 0.0, 4.81e-11, 1.82e-11, 1.94e-11, 3.82e-12, 2.62e-12)  # ch
HEAT_OF_VAPORIZATION = (1e-6, 1e-6, 1e-6, 8.67e-5, 1.6e-4, 1.6e-4, 2.25e-4, 2.09e-4)  # av
VAPOR_CP_A = (3.411e-6, 3.799e-7, 2.491e-7, 3.567e-7, 3.463e-7, 3.93e-7, 1.7e-7, 1.5e-7)  # ag
VAPOR_CP_B = (7.18e-10, 1.08e-9, 1.36e-11, 8.51e-10, 8.96e-10, 1.02e-9, 0.0, 0.0)  # bg
VAPOR_CP_C = (6e-13, -3.98e-13, -3.93e-14, -3.12e-13, -3.27e-13, -3.12e-13, 0.0, 0.0)  # cg
GAS_CONSTANT_ENTHALPY = 3.57696e-6  # tesub1_/tesub3_: r__ for ity == 2

# --- teinit: "Initial State of Process (Mode 1)" ----------------------------------
# yy[20], yy[22] and yy[24] are the only literals the kernel does not cast to float.
_INITIAL_STATE_LITERALS = (
    10.40491389, 4.363996017, 7.570059737, 0.4230042431, 24.15513437, 2.942597645,
    154.3770655, 159.186596, 2.808522723, 63.75581199, 26.74026066, 46.38532432,
    0.2464521543, 15.20484404, 1.852266172, 52.44639459, 41.20394008, 0.569931776,
    0.4306056376, 0.0079906200783, 0.9056036089, 0.016054258216, 0.7509759687,
    0.088582855955, 48.27726193, 39.38459028, 0.3755297257, 107.7562698, 29.77250546,
    88.32481135, 23.03929507, 62.85848794, 5.546318688, 11.92244772, 5.555448243,
    0.9218489762, 94.59927549, 77.29698353, 63.05263039, 53.97970677, 24.64355755,
    61.30192144, 22.21, 40.06374673, 38.1003437, 46.53415582, 47.44573456, 41.10581288,
    18.11349055, 50.0,
)
_UNCAST_STATE_POSITIONS = (19, 21, 23)  # zero-based positions of yy[20], yy[22], yy[24]
INITIAL_STATE_LITERALS = _INITIAL_STATE_LITERALS
INITIAL_STATE = tuple(
    v if i in _UNCAST_STATE_POSITIONS else f32(v) for i, v in enumerate(_INITIAL_STATE_LITERALS)
)

# --- teinit: valves -----------------------------------------------------------------
# Nominal flow through each valve at 100 % (vrng); entries 1-4 and 10-11 are overwritten
# each call by the random feed-pressure and cooling-water-pressure processes (IDV 23-28),
# entries 5 and 6 are never used (compressor and purge are computed from pressures).
VALVE_RANGE = (
    f32(400.0), f32(400.0), f32(100.0), f32(1500.0), 0.0, 0.0,
    f32(1500.0), f32(1e3), f32(0.03), f32(1e3), f32(1200.0), 0.0,
)
# Valve time constants (vtau), seconds in the source, divided by (float)3600 there.
_VALVE_TAU_S = (8.0, 8.0, 6.0, 9.0, 7.0, 5.0, 5.0, 5.0, 120.0, 5.0, 5.0, 5.0)
VALVE_TAU_H = tuple(f32(t) / f32(3600.0) for t in _VALVE_TAU_S)
VALVE_STICTION_BAND = 2.0  # vst, % (uncast literal 2.)
# The valves that can stick, by XMV name, and the IDV channel that sets their dead band
# (tefunc, "Assignment of Disturbance Activations": ivst(10), ivst(11) from IDV 14, 15;
# ivst(5), ivst(7), ivst(8), ivst(9) from IDV 19). A sticking valve moves to its command only
# when the command is more than VALVE_STICTION_BAND * IDV away from where it stands.
STICKY_VALVES = {
    "reactor_cooling_water_flow": "reactor_coolant_valve_sticking",
    "condenser_cooling_water_flow": "condenser_coolant_valve_sticking",
    "compressor_recycle_valve": "recycle_underflow_steam_valves_sticking",
    "separator_underflow": "recycle_underflow_steam_valves_sticking",
    "stripper_product_flow": "recycle_underflow_steam_valves_sticking",
    "stripper_steam_valve": "recycle_underflow_steam_valves_sticking",
}

# --- teinit: vessels ----------------------------------------------------------------
REACTOR_VOLUME = f32(1300.0)  # vtr, ft3
SEPARATOR_VOLUME = f32(3500.0)  # vts, ft3
STRIPPER_VOLUME = f32(156.5)  # vtc, ft3
HEADER_VOLUME = f32(5e3)  # vtv, ft3
HEAT_OF_REACTION = (0.06899381054, 0.05)  # htr[0..1] (uncast)
REACTOR_COOLANT_HOLDUP = f32(7060.0)  # hwr
CONDENSER_COOLANT_HOLDUP = f32(11138.0)  # hws
# Stripper split fractions (sfr); entries 4-8 are recomputed every call.
SPLIT_FRACTION = (f32(0.995), f32(0.991), f32(0.99), f32(0.916), f32(0.936), f32(0.938), 0.058, 0.0301)

# Stream compositions (xst) of streams 2, 3, 1 (fixed); stream 4's A, B, C come from the
# random-walk process IDV(8) and the steps IDV(1), IDV(2).
D_FEED_COMPOSITION = _f32s((0.0, 1e-4, 0.0, 0.9999, 0.0, 0.0, 0.0, 0.0))  # stream 2
E_FEED_COMPOSITION = _f32s((0.0, 0.0, 0.0, 0.0, 0.9999, 1e-4, 0.0, 0.0))  # stream 3
A_FEED_COMPOSITION = _f32s((0.9999, 1e-4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))  # stream 1
COMPRESSOR_MAX_FLOW = f32(280275.0)  # cpflmx
COMPRESSOR_MAX_PRESSURE_RATIO = f32(1.3)  # cpprmx

# --- teinit: measurement noise standard deviations (xns, xnsadd) --------------------
XMEAS_NOISE_STD = (
    0.0012, 18.0, 22.0, 0.05, 0.2, 0.21, 0.3, 0.5, 0.01, 0.0017, 0.01, 1.0, 0.3, 0.125,
    1.0, 0.3, 0.115, 0.01, 1.15, 0.2, 0.01, 0.01, 0.25, 0.1, 0.25, 0.1, 0.25, 0.025, 0.25,
    0.1, 0.25, 0.1, 0.25, 0.025, 0.05, 0.05, 0.01, 0.01, 0.01, 0.5, 0.5,
)
ADDITIONAL_NOISE_STD = (
    0.01, 0.01, 0.01, 0.01, 0.01, 0.125, 0.01, 0.125, 0.01, 0.01, 0.25, 0.1, 0.25, 0.1,
    0.25, 0.025, 0.25, 0.1, 0.25, 0.1, 0.25, 0.025, 0.25, 0.1, 0.25, 0.1, 0.25, 0.025,
    0.25, 0.1, 0.25, 0.1, 0.25, 0.025,
)

# --- teinit: random generator ---------------------------------------------------------
DEFAULT_SEED = 1431655765.0  # randsd_.g, .measnoise, .procdist when no seed is given
RNG_MULTIPLIER = 9228907.0  # tesub7_
RNG_MODULUS = 4294967296.0  # tesub7_: c_b78 = 2^32

# --- tefunc: reaction kinetics, pressure, flows ---------------------------------------
GAS_CONSTANT = f32(998.9)  # rg, Torr ft3 / (lb-mol K)
KELVIN_OFFSET = f32(273.15)
ARRHENIUS = (  # rr[0..2] = exp(a - b / T_K); the fourth rate is rr[2] * 0.767488334
    (f32(31.5859536), f32(20130.85052843482)),
    (f32(3.00094014), f32(10065.42526421741)),
    (f32(53.4060443), f32(30196.27579265224)),
)
RATE_4_OVER_3 = 0.767488334
PRESSURE_EXPONENT_A = 1.1544  # c_b73
PRESSURE_EXPONENT_C = 0.3735  # c_b74

# --- tefunc: measured-value conversions (XMEAS) ---------------------------------------
KSCMH_PER_LBMOL_H = f32(0.359) / f32(35.3145)  # ftm * .359 / 35.3145
KG_PER_LB = f32(0.454)
TORR_PER_ATM = f32(760.0)
KPA_PER_ATM = f32(101.325)
FT3_PER_M3 = f32(35.3145)
REACTOR_LEVEL_OFFSET_FT3 = f32(84.6)
REACTOR_LEVEL_SPAN_FT3 = f32(666.7)
SEPARATOR_LEVEL_OFFSET_FT3 = f32(27.5)
SEPARATOR_LEVEL_SPAN_FT3 = f32(290.0)
STRIPPER_LEVEL_OFFSET_FT3 = f32(78.25)
GPM_TO_M3_PER_H = f32(0.003785411784) * f32(60.0)

# --- tefunc: interlock limits ("Checking of Shut-Down-Constraints") -------------------
TRIP_REACTOR_PRESSURE_KPA = f32(3e3)
TRIP_REACTOR_TEMPERATURE_C = f32(175.0)
TRIP_REACTOR_VOLUME_M3 = (f32(2.0), f32(24.0))
TRIP_SEPARATOR_VOLUME_M3 = (f32(1.0), f32(12.0))
TRIP_STRIPPER_VOLUME_M3 = (f32(1.0), f32(8.0))

# --- tefunc: analyzers -----------------------------------------------------------------
GAS_ANALYZER_PERIOD_H = f32(0.1)  # tgas increment; also its dead time
PRODUCT_ANALYZER_PERIOD_H = f32(0.25)  # tprod increment; also its dead time

# --- tefunc: operating cost (xmeasmonitor[58..61], Downs and Vogel eq. for cost) --------
COST_COMPRESSOR = f32(0.0536)  # $/kWh
COST_STEAM = f32(0.0318)  # $/kg
COST_PURGE_FACTOR = f32(0.44791)
COST_PURGE_COMPONENT = _f32s((2.209, 6.177, 22.06, 14.56, 17.89, 30.44, 22.94))  # A, C..H
COST_PRODUCT_COMPONENT = _f32s((0.2206, 0.1456, 0.1789))  # D, E, F
# prate = (float)211.3 * yy[46] / (float)46.534 + (float)1.0e-6: product rate from the
# stripper product valve, in the cost's denominator.
PRODUCT_RATE_GAIN = f32(211.3)
PRODUCT_RATE_VALVE_BASE = f32(46.534)
PRODUCT_RATE_FLOOR = f32(1.0e-6)


def reactor_level_pct(volume_m3: float) -> float:
    """Indicated reactor level (XMEAS 8) at a liquid volume, by the kernel's formula."""
    return (volume_m3 * FT3_PER_M3 - REACTOR_LEVEL_OFFSET_FT3) / REACTOR_LEVEL_SPAN_FT3 * 100.0


def separator_level_pct(volume_m3: float) -> float:
    """Indicated separator level (XMEAS 12) at a liquid volume."""
    return (volume_m3 * FT3_PER_M3 - SEPARATOR_LEVEL_OFFSET_FT3) / SEPARATOR_LEVEL_SPAN_FT3 * 100.0


def stripper_level_pct(volume_m3: float) -> float:
    """Indicated stripper level (XMEAS 15) at a liquid volume."""
    return (volume_m3 * FT3_PER_M3 - STRIPPER_LEVEL_OFFSET_FT3) / STRIPPER_VOLUME * 100.0
