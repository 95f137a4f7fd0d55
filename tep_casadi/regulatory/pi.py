"""The one PI law of the regulatory layer: velocity form with output clamping.

Ricker's TElib "Discrete PI" block (and eq. form in Ricker 1996):
    du_k = Kc [(e_k - e_(k-1)) + (Ts / Ti) e_k],   u_k = clamp(u_(k-1) + du_k, lo, hi).
The output is the clamped accumulated value, so the law cannot wind up. Pure: works on
CasADi symbols and floats.
"""

from __future__ import annotations

import casadi as ca


def velocity_increment(e, e_prev, kc: float, ti_h: float, ts_h: float):
    """Kc [(e - e_prev) + (Ts / Ti) e]."""
    return kc * ((e - e_prev) + (ts_h / ti_h) * e)


def velocity_pi(e, e_prev, u_prev, kc: float, ti_h: float, ts_h: float, lo: float, hi: float):
    """The new clamped output."""
    return ca.fmin(ca.fmax(u_prev + velocity_increment(e, e_prev, kc, ti_h, ts_h), lo), hi)
