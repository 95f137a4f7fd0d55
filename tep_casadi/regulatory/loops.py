"""Ricker's loops 1-19 as data: what each measures, moves, its tuning and its source.

Sources: N. L. Ricker, "Decentralized control of the Tennessee Eastman Challenge
Process", J. Proc. Control 6(4) 205-221 (1996), Table 2 (gains in engineering units,
reset times printed in minutes, here in hours) and pp. 210-214; the Mode-1 Simulink
model ``MultiLoop_mode1.mdl`` (TElib "Discrete PI" blocks) where it agrees with the
paper; limits seen in Ricker's base-case runs where neither source states them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from tep_casadi import tags

MIN_H = 1.0 / 60.0
SCAN_H = 0.01  # regulatory scan: 36 s, 20 plant steps


class Component(Enum):
    """Which configurable component a loop belongs to (paper, "Control layers")."""

    BASE = "base"  # always on: the baseline
    TRIMS = "trims"  # reactant-composition trims (loops 14-15)
    OVERRIDES = "overrides"  # constraint overrides (loops 18-19, feed saturation)


@dataclass(frozen=True)
class LoopSpec:
    """One PI loop. ``measured`` and ``moves`` name tags (XMEAS, XMV) or internal
    signals of the strategy (ratios r1..r7, the production index, set-points)."""

    number: int
    measured: str
    moves: str
    kc: float
    ti_h: float
    ts_h: float
    lo: float
    hi: float
    component: Component
    source: str


_FAST = SCAN_H
_INTEGRAL_ONLY_TI_H = 0.001 * MIN_H  # Ti = 0.001 min: the flow loops are integral-only

LOOPS: tuple[LoopSpec, ...] = (
    LoopSpec(1, "a_feed", "a_feed_flow", 0.01, _INTEGRAL_ONLY_TI_H, _FAST, 0, 100, Component.BASE, "Table 2 loop 1"),
    LoopSpec(2, "d_feed", "d_feed_flow", 1.6e-6, _INTEGRAL_ONLY_TI_H, _FAST, 0, 100, Component.BASE, "Table 2 loop 2"),
    LoopSpec(3, "e_feed", "e_feed_flow", 1.8e-6, _INTEGRAL_ONLY_TI_H, _FAST, 0, 100, Component.BASE, "Table 2 loop 3"),
    LoopSpec(4, "a_c_feed", "a_c_feed_flow", 0.003, _INTEGRAL_ONLY_TI_H, _FAST, 0, 100, Component.BASE, "Table 2 loop 4"),
    LoopSpec(5, "purge_rate", "purge_valve", 0.01, _INTEGRAL_ONLY_TI_H, _FAST, 0, 100, Component.BASE, "Table 2 loop 5"),
    LoopSpec(6, "separator_underflow", "separator_underflow", 4e-4, _INTEGRAL_ONLY_TI_H, _FAST, 0, 100,
             Component.BASE, "Table 2 loop 6"),
    LoopSpec(7, "stripper_underflow", "stripper_product_flow", 4e-4, _INTEGRAL_ONLY_TI_H, _FAST, 0, 100,
             Component.BASE, "Table 2 loop 7"),
    LoopSpec(8, "stripper_underflow", "production_index_trim", 2.0, 400 * MIN_H, _FAST, -10, 10, Component.BASE,
             "Table 2 loop 8; limit +-10 p. 210; set-point 0.23 (Fp ramp + override), from the base-case runs"),
    LoopSpec(9, "stripper_level", "r7", -2e-4, 200 * MIN_H, _FAST, 0, 100, Component.BASE, "Table 2 loop 9"),
    LoopSpec(10, "separator_level", "r6", -1e-3, 200 * MIN_H, _FAST, 0, 100, Component.BASE, "Table 2 loop 10"),
    LoopSpec(11, "reactor_level", "separator_temperature_sp", 0.8, 60 * MIN_H, _FAST, 0, 120, Component.BASE,
             "Table 2 loop 11; output range 0-120 degC from MultiLoop_mode1.mdl"),
    LoopSpec(12, "reactor_pressure", "r5", -1e-4, 20 * MIN_H, _FAST, 0, 0.02, Component.BASE,
             "Table 2 loop 12; r5 within 0-0.02 as in the base-case runs"),
    LoopSpec(13, "product_g", "eadj", -0.4, 100 * MIN_H, 0.25, -1e9, 1e9, Component.TRIMS,
             "Table 2 loop 13; Ts 0.25 h with the product analyzer (p. 212); in the trims component "
             "with the %G feed-forward (docs/regulatory.md)"),
    LoopSpec(14, "ya", "r1", 2e-4, 60 * MIN_H, 0.1, 0, 1e9, Component.TRIMS,
             "Table 2 loop 14; Ts 0.1 h with the feed analyzer (p. 213); r1 >= 0 as in the runs"),
    LoopSpec(15, "yac", "r4", 3e-4, 120 * MIN_H, 0.1, 0.084, 1e9, Component.TRIMS,
             "Table 2 loop 15; r4 += dr15 - dr14 (eq. 10); r4 >= 0.084 (p. 213)"),
    LoopSpec(16, "reactor_temperature", "reactor_cooling_water_flow", -8.0, 7.5 * MIN_H, _FAST, 0, 100,
             Component.BASE, "Table 2 loop 16"),
    LoopSpec(17, "separator_temperature", "condenser_cooling_water_flow", -4.0, 15 * MIN_H, _FAST, 0, 100,
             Component.BASE, "Table 2 loop 17; set-point from loop 11"),
    LoopSpec(18, "reactor_pressure", "pressure_override", 2e-6, _INTEGRAL_ONLY_TI_H, _FAST, -100, 0,
             Component.OVERRIDES, "Table 2 loop 18; eq. 11; limit 2950 kPa (p. 214)"),
    LoopSpec(19, "condenser_cooling_water_flow", "recycle_override", 1e-6, 1e-5 * MIN_H, _FAST, -100, 100,
             Component.OVERRIDES, "Table 2 loop 19 (Ti read as 1e-5 min); eq. 12; valve limits 5 % / 95 % (p. 214)"),
)

LOOP = {spec.number: spec for spec in LOOPS}

# The transmitters a loop measures directly (XMEAS, in the tag table's order): the ones a
# supervisor may take out of service for the controller (ClosedLoopSimulator.substitute).
# Loop 19 measures a valve command and loops 14-15 the analyzers' ratios, not a transmitter.
SUBSTITUTABLE: tuple[str, ...] = tuple(n for n in tags.XMEAS.names if n in {spec.measured for spec in LOOPS})

# Constants of the strategy, with sources.
PRODUCTION_INDEX_PER_M3H = 100.0 / 23.0  # Fp = 100 at 23.0 m3/h (p. 209)
PRODUCTION_RAMP_PER_H = 0.30 * 100.0 / 24.0  # +-30 % in 24 h (p. 210), in Fp units per hour
PCT_G_RAMP_PER_H = 50.0 / 24.0  # +-50 %G in 24 h (p. 212)
PRESSURE_OVERRIDE_LIMIT_KPA = 2950.0  # loop 18 set-point (p. 214)
CONDENSER_VALVE_HIGH = 95.0  # loop 19 set-points (p. 214)
CONDENSER_VALVE_LOW = 5.0
FEED_SATURATION_VALVE = 50.0  # eq. 2: a feed's capacity is re-estimated above 50 % open
# A-feed loss (Ricker's base-case run with IDV 6 and his Fig. 11b: r1 -> 0, r4 steps up,
# trims frozen; the trigger is not published). Here: the A flow below 10 % of a set-point
# that is itself at least 10 % of the base-case A feed (Downs and Vogel Table 4, 0.25052
# kscmh; so a trim that merely drives r1 towards 0 cannot trigger it) declares the loss at
# once, before loop 1 opens the valve into the capacity estimate of eq. 2; the A demand
# moves to stream 4 at its nominal A fraction (teinit/tefunc: szero of process 1, 0.485).
A_FEED_LOSS_FRACTION = 0.1
A_FEED_BASE_KSCMH = 0.25052
STREAM4_A_FRACTION = 0.485
D_MOLAR_MASS, E_MOLAR_MASS = 32.0, 46.0  # eqs. 5-6
# %G feed-forward (MultiLoop_mode1.mdl "Feedforward", through Table 3), shifted to pass
# through the base-case D and E flows / 100 (36.64, 45.09) at 53.7 %G as in the runs.
FF_D = (1.5192e-3, 5.9446e-1, 2.7690e-1)
FF_E = (-1.1377e-3, -8.0893e-1, 9.1060e1)
FF_BASE_PCT_G = 53.7
FF_BASE_D, FF_BASE_E = 36.64, 45.09
# Valves the strategy does not move (the base case of Ricker's runs)
RECYCLE_VALVE_BASE = 22.21
STEAM_VALVE_BASE = 47.45
AGITATOR_BASE = 50.0
