"""Component thermodynamics of the kernel: enthalpy, its temperature inverse, density.

Ported from ``temexd_mod.c``: ``tesub1_`` (enthalpy), ``tesub3_`` (its temperature
derivative), ``tesub2_`` (temperature from enthalpy by Newton's method) and ``tesub4_``
(liquid density). The functions are pure and work on CasADi symbols or on floats.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Sequence

import casadi as ca

from tep_casadi import constants as k


class Phase(IntEnum):
    """The ``ity`` argument of tesub1_/tesub2_/tesub3_."""

    LIQUID = 0
    VAPOR = 1
    VAPOR_PV = 2  # vapour enthalpy less R*T: the header's internal energy


# Newton iterations for the temperature inverse. The kernel iterates from the previous
# call's temperature until |dT| < 1e-12; here the iteration starts from a fixed guess
# and runs a fixed count, enough to reach the root to round-off for any composition
# from 0 to 250 degC (tests/test_thermo.py): liquids 7, vapour 5.
NEWTON_ITERATIONS = {Phase.LIQUID: 7, Phase.VAPOR: 5, Phase.VAPOR_PV: 5}


def enthalpy(z: Sequence, t_c, phase: Phase):
    """Molar enthalpy of a mixture of mole fractions ``z`` at ``t_c`` (tesub1_)."""
    h = 0.0
    for i in range(k.N_COMPONENTS):
        if phase == Phase.LIQUID:
            hi = t_c * (k.LIQUID_CP_A[i] + k.LIQUID_CP_B[i] * t_c / 2.0 + k.LIQUID_CP_C[i] * (t_c * t_c) / 3.0)
            hi = hi * 1.8
        else:
            hi = t_c * (k.VAPOR_CP_A[i] + k.VAPOR_CP_B[i] * t_c / 2.0 + k.VAPOR_CP_C[i] * (t_c * t_c) / 3.0)
            hi = hi * 1.8
            hi = hi + k.HEAT_OF_VAPORIZATION[i]
        h = h + z[i] * k.MOLECULAR_WEIGHT[i] * hi
    if phase == Phase.VAPOR_PV:
        h = h - k.GAS_CONSTANT_ENTHALPY * (t_c + k.KELVIN_OFFSET)
    return h


def enthalpy_slope(z: Sequence, t_c, phase: Phase):
    """d(enthalpy)/dT (tesub3_)."""
    dh = 0.0
    for i in range(k.N_COMPONENTS):
        if phase == Phase.LIQUID:
            dhi = k.LIQUID_CP_A[i] + k.LIQUID_CP_B[i] * t_c + k.LIQUID_CP_C[i] * (t_c * t_c)
        else:
            dhi = k.VAPOR_CP_A[i] + k.VAPOR_CP_B[i] * t_c + k.VAPOR_CP_C[i] * (t_c * t_c)
        dh = dh + z[i] * k.MOLECULAR_WEIGHT[i] * (dhi * 1.8)
    if phase == Phase.VAPOR_PV:
        dh = dh - k.GAS_CONSTANT_ENTHALPY
    return dh


def _mixture_polynomial(z: Sequence, phase: Phase) -> tuple:
    """Coefficients (c0, c1, c2, c3, r) with enthalpy(T) = c0 + T (c1 + T (c2 + T c3)) - r T.

    The same sums as tesub1_, regrouped once per call so that each Newton step costs a
    cubic instead of eight component polynomials.
    """
    if phase == Phase.LIQUID:
        a, b, c, v = k.LIQUID_CP_A, k.LIQUID_CP_B, k.LIQUID_CP_C, None
    else:
        a, b, c, v = k.VAPOR_CP_A, k.VAPOR_CP_B, k.VAPOR_CP_C, k.HEAT_OF_VAPORIZATION
    c0 = c1 = c2 = c3 = 0.0
    for i in range(k.N_COMPONENTS):
        m = z[i] * k.MOLECULAR_WEIGHT[i]
        c1 = c1 + m * (a[i] * 1.8)
        c2 = c2 + m * (b[i] * 0.9)
        c3 = c3 + m * (c[i] * 0.6)
        if v is not None:
            c0 = c0 + m * v[i]
    r = k.GAS_CONSTANT_ENTHALPY if phase == Phase.VAPOR_PV else 0.0
    return c0, c1, c2, c3, r


def temperature(z: Sequence, h, phase: Phase, guess_c: float):
    """Temperature at which the mixture's enthalpy equals ``h`` (tesub2_).

    Newton's method as in tesub2_, from a fixed guess for a fixed number of steps so
    that the result is a pure, differentiable function of the state.
    """
    c0, c1, c2, c3, r = _mixture_polynomial(z, phase)
    offset = c0 - r * k.KELVIN_OFFSET - h
    slope0 = c1 - r
    t = guess_c
    for _ in range(NEWTON_ITERATIONS[phase]):
        value = offset + t * (slope0 + t * (c2 + t * c3))
        slope = slope0 + t * (2.0 * c2 + t * (3.0 * c3))
        t = t - value / slope
    return t


def liquid_density(x: Sequence, t_c):
    """Molar density of a liquid of mole fractions ``x`` (tesub4_), lb-mol/ft3."""
    v = 0.0
    for i in range(k.N_COMPONENTS):
        v = v + x[i] * k.MOLECULAR_WEIGHT[i] / (k.DENSITY_A[i] + (k.DENSITY_B[i] + k.DENSITY_C[i] * t_c) * t_c)
    return 1.0 / v


def vapor_pressure(i: int, t_c):
    """Antoine vapour pressure of condensable component ``i`` (D..H), Torr."""
    return ca.exp(k.VAPOR_PRESSURE_A[i] + k.VAPOR_PRESSURE_B[i] / (t_c + k.VAPOR_PRESSURE_C[i]))
