"""The plant's tag table: the only index authority for every vector in the project.

Every state, manipulated variable (XMV), measurement (XMEAS), disturbance channel (IDV)
and derived output carries its legacy symbol, a snake_case name, a unit, its base-case
value, an instrument range and, where the plant has one, hard limits. Other modules ask
this table for positions (``XMEAS.index("reactor_pressure")``) instead of writing numbers.

Sources: state, input and output lists of ``temexd_mod.c`` (header comment, version
1.3.3, Bathelt, Ricker and Jelali 2015); base-case values from Downs and Vogel (1993),
Tables 2-4, and the kernel's initial state (``teinit``); XMV ranges from Downs and Vogel
Table 3.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator


@dataclass(frozen=True)
class Tag:
    """One signal of the plant schema."""

    symbol: str
    name: str
    unit: str
    description: str
    base_value: float
    range_low: float | None = None
    range_high: float | None = None
    hard_low: float | None = None
    hard_high: float | None = None

    @property
    def span(self) -> float:
        """Instrument span, used to scale tolerances and margins."""
        if self.range_low is None or self.range_high is None:
            raise ValueError(f"{self.symbol} has no instrument range")
        return self.range_high - self.range_low


@dataclass(frozen=True)
class TagGroup:
    """An ordered, immutable group of tags addressed by name."""

    kind: str
    tags: tuple[Tag, ...]

    def __post_init__(self) -> None:
        names = [t.name for t in self.tags]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate tag names in {self.kind}")

    def __len__(self) -> int:
        return len(self.tags)

    def __iter__(self) -> Iterator[Tag]:
        return iter(self.tags)

    def __getitem__(self, name: str) -> Tag:
        for tag in self.tags:
            if tag.name == name:
                return tag
        raise KeyError(f"{self.kind} has no tag named {name!r}")

    def index(self, name: str) -> int:
        for i, tag in enumerate(self.tags):
            if tag.name == name:
                return i
        raise KeyError(f"{self.kind} has no tag named {name!r}")

    def by_symbol(self, symbol: str) -> Tag:
        for tag in self.tags:
            if tag.symbol == symbol:
                return tag
        raise KeyError(f"{self.kind} has no tag with symbol {symbol!r}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.tags)

    @property
    def symbols(self) -> tuple[str, ...]:
        return tuple(t.symbol for t in self.tags)

    def base_vector(self) -> list[float]:
        return [t.base_value for t in self.tags]


def _group(kind: str, rows: list[tuple]) -> TagGroup:
    return TagGroup(kind, tuple(Tag(*row) for row in rows))


_COMPONENTS = "abcdefgh"

# --- States: temexd_mod.c header "States (50)"; base values from teinit ---------------
def _state_rows() -> list[tuple]:
    from tep_casadi.constants import INITIAL_STATE_LITERALS as x0

    rows: list[tuple] = []
    units = [("reactor", "reactor (A-C vapour, D-H liquid)"), ("separator", "separator (A-C vapour, D-H liquid)"),
             ("stripper", "stripper sump liquid"), ("header", "reactor feed header vapour (stream 6)")]
    i = 0
    for vessel, where in units:
        for c in _COMPONENTS:
            rows.append((f"X({i + 1})", f"{vessel}_holdup_{c}", "lbmol", f"Holdup of {c.upper()} in the {where}", x0[i]))
            i += 1
        rows.append((f"X({i + 1})", f"{vessel}_internal_energy", "MMBtu", f"Internal energy of the {where}", x0[i]))
        i += 1
    rows.append(("X(37)", "reactor_coolant_outlet_temperature", "degC", "Reactor cooling-water outlet temperature", x0[36]))
    rows.append(("X(38)", "condenser_coolant_outlet_temperature", "degC", "Condenser cooling-water outlet temperature", x0[37]))
    for j, (name, _unit, desc, *_rest) in enumerate(_XMV_ROWS):
        rows.append((f"X({39 + j})", f"valve_{name}", "%", f"Actual position: {desc}", x0[38 + j], 0.0, 100.0))
    return rows


# --- XMV: Downs and Vogel (1993) Table 3 (base value %, full-scale flow in description) ---
_XMV_ROWS: list[tuple] = [
    ("d_feed_flow", "%", "D feed flow (stream 2), 0-5811 kg/h", 63.053),
    ("e_feed_flow", "%", "E feed flow (stream 3), 0-8354 kg/h", 53.980),
    ("a_feed_flow", "%", "A feed flow (stream 1), 0-1.017 kscmh", 24.644),
    ("a_c_feed_flow", "%", "A and C feed flow (stream 4), 0-15.25 kscmh", 61.302),
    ("compressor_recycle_valve", "%", "Compressor recycle valve", 22.210),
    ("purge_valve", "%", "Purge valve (stream 9)", 40.064),
    ("separator_underflow", "%", "Separator pot liquid flow (stream 10), 0-65.71 m3/h", 38.100),
    ("stripper_product_flow", "%", "Stripper liquid product flow (stream 11), 0-49.10 m3/h", 46.534),
    ("stripper_steam_valve", "%", "Stripper steam valve", 47.446),
    ("reactor_cooling_water_flow", "%", "Reactor cooling water flow, 0-227.1 m3/h", 41.106),
    ("condenser_cooling_water_flow", "%", "Condenser cooling water flow, 0-272.6 m3/h", 18.114),
    ("agitator_speed", "%", "Agitator speed, 150-250 rpm", 50.000),
]

XMV = _group("XMV", [(f"XMV({i + 1})", n, u, d, b, 0.0, 100.0) for i, (n, u, d, b) in enumerate(_XMV_ROWS)])
STATES = _group("state", _state_rows())


# --- XMEAS: temexd_mod.c "Output 1"; base values Downs and Vogel Table 4 -------------------
# Instrument ranges (used to scale tolerances and margins): flows through an XMV valve use
# the valve's full-scale flow (Table 3); other flows, pressures and powers 0 to twice the
# base value; temperatures 0-200 degC; levels 0-100 %; compositions 0-100 mol%. Hard limits
# are the interlocks of tefunc ("Checking of Shut-Down-Constraints"); level interlocks act
# on holdup volume, given here in the indicated-level scale by the kernel's own formula.
def _xmeas_rows() -> list[tuple]:
    from tep_casadi import constants as k

    twice = lambda base: (0.0, 2.0 * base)  # noqa: E731
    temp = (0.0, 200.0)
    pct = (0.0, 100.0)
    rows = [
        ("a_feed", "kscmh", "A feed (stream 1)", 0.25052, (0.0, 1.017)),
        ("d_feed", "kg/h", "D feed (stream 2)", 3664.0, (0.0, 5811.0)),
        ("e_feed", "kg/h", "E feed (stream 3)", 4509.3, (0.0, 8354.0)),
        ("a_c_feed", "kscmh", "A and C feed (stream 4)", 9.3477, (0.0, 15.25)),
        ("recycle_flow", "kscmh", "Recycle flow (stream 8)", 26.902, twice(26.902)),
        ("reactor_feed_rate", "kscmh", "Reactor feed rate (stream 6)", 42.339, twice(42.339)),
        ("reactor_pressure", "kPa gauge", "Reactor pressure", 2705.0, (0.0, 3200.0), None, k.TRIP_REACTOR_PRESSURE_KPA),
        ("reactor_level", "%", "Reactor level", 75.0, pct,
         k.reactor_level_pct(k.TRIP_REACTOR_VOLUME_M3[0]), k.reactor_level_pct(k.TRIP_REACTOR_VOLUME_M3[1])),
        ("reactor_temperature", "degC", "Reactor temperature", 120.40, temp, None, k.TRIP_REACTOR_TEMPERATURE_C),
        ("purge_rate", "kscmh", "Purge rate (stream 9)", 0.33712, twice(0.33712)),
        ("separator_temperature", "degC", "Product separator temperature", 80.109, temp),
        ("separator_level", "%", "Product separator level", 50.0, pct,
         k.separator_level_pct(k.TRIP_SEPARATOR_VOLUME_M3[0]), k.separator_level_pct(k.TRIP_SEPARATOR_VOLUME_M3[1])),
        ("separator_pressure", "kPa gauge", "Product separator pressure", 2633.7, (0.0, 3200.0)),
        ("separator_underflow", "m3/h", "Product separator underflow (stream 10)", 25.160, (0.0, 65.71)),
        ("stripper_level", "%", "Stripper level", 50.0, pct,
         k.stripper_level_pct(k.TRIP_STRIPPER_VOLUME_M3[0]), k.stripper_level_pct(k.TRIP_STRIPPER_VOLUME_M3[1])),
        ("stripper_pressure", "kPa gauge", "Stripper pressure", 3102.2, (0.0, 3600.0)),
        ("stripper_underflow", "m3/h", "Stripper underflow (stream 11)", 22.949, (0.0, 49.10)),
        ("stripper_temperature", "degC", "Stripper temperature", 65.731, temp),
        ("stripper_steam_flow", "kg/h", "Stripper steam flow", 230.31, twice(230.31)),
        ("compressor_work", "kW", "Compressor work", 341.43, twice(341.43)),
        ("reactor_coolant_outlet_temperature", "degC", "Reactor cooling water outlet temperature", 94.599, temp),
        ("condenser_coolant_outlet_temperature", "degC", "Separator (condenser) cooling water outlet temperature", 77.297, temp),
    ]
    analyzers = [
        ("reactor_feed", "reactor feed (stream 6), 0.1 h analyzer", "abcdef",
         (32.188, 8.8933, 26.383, 6.8820, 18.776, 1.6567)),
        ("purge", "purge gas (stream 9), 0.1 h analyzer", "abcdefgh",
         (32.958, 13.823, 23.978, 1.2565, 18.579, 2.2633, 4.8436, 2.2986)),
        ("product", "product (stream 11), 0.25 h analyzer", "defgh",
         (0.01787, 0.83570, 0.09858, 53.724, 43.828)),
    ]
    for prefix, where, comps, bases in analyzers:
        for c, b in zip(comps, bases):
            rows.append((f"{prefix}_{c}", "mol%", f"Component {c.upper()} in {where}", b, pct))
    out = []
    for i, (name, unit, desc, base, rng, *hard) in enumerate(rows):
        lo, hi = (hard + [None, None])[:2]
        out.append((f"XMEAS({i + 1})", name, unit, desc, base, rng[0], rng[1], lo, hi))
    return out


XMEAS = _group("XMEAS", _xmeas_rows())

# --- IDV: temexd_mod.c "Inputs" table (magnitudes in [0, 1] with MSFlag bit 7) ----------
_IDV_ROWS = [
    ("a_c_feed_ratio_step", "A/C feed ratio of stream 4, B composition constant (step)"),
    ("b_composition_step", "B composition of stream 4, A/C ratio constant (step)"),
    ("d_feed_temperature_step", "D feed (stream 2) temperature (step)"),
    ("reactor_coolant_inlet_temperature_step", "Reactor cooling water inlet temperature (step)"),
    ("condenser_coolant_inlet_temperature_step", "Condenser cooling water inlet temperature (step)"),
    ("a_feed_loss", "A feed loss, stream 1 (step)"),
    ("c_header_pressure_loss", "C header pressure loss, stream 4 (step)"),
    ("feed_composition_random", "A, B, C composition of stream 4 (random variation)"),
    ("d_feed_temperature_random", "D feed (stream 2) temperature (random variation)"),
    ("c_feed_temperature_random", "C feed (stream 4) temperature (random variation)"),
    ("reactor_coolant_inlet_temperature_random", "Reactor cooling water inlet temperature (random variation)"),
    ("condenser_coolant_inlet_temperature_random", "Condenser cooling water inlet temperature (random variation)"),
    ("reaction_kinetics_drift", "Reaction kinetics (slow drift)"),
    ("reactor_coolant_valve_sticking", "Reactor cooling water valve (sticking)"),
    ("condenser_coolant_valve_sticking", "Condenser cooling water valve (sticking)"),
    ("stripper_heat_transfer_random", "Unknown in Downs and Vogel; stripper heat transfer (random)"),
    ("reactor_heat_transfer_random", "Unknown in Downs and Vogel; reactor heat transfer (random)"),
    ("condenser_heat_transfer_random", "Unknown in Downs and Vogel; condenser heat transfer (random)"),
    ("recycle_underflow_steam_valves_sticking", "Unknown in Downs and Vogel; recycle, underflow and steam valves (sticking)"),
    ("reactor_effluent_flow_random", "Unknown in Downs and Vogel; reactor-to-separator flow (random)"),
    ("a_feed_temperature_random", "A feed (stream 1) temperature (random, revised model)"),
    ("e_feed_temperature_random", "E feed (stream 3) temperature (random, revised model)"),
    ("a_feed_pressure_random", "A feed (stream 1) pressure, i.e. flow (random, revised model)"),
    ("d_feed_pressure_random", "D feed (stream 2) pressure, i.e. flow (random, revised model)"),
    ("e_feed_pressure_random", "E feed (stream 3) pressure, i.e. flow (random, revised model)"),
    ("a_c_feed_pressure_random", "A and C feed (stream 4) pressure, i.e. flow (random, revised model)"),
    ("reactor_coolant_pressure_random", "Reactor cooling water pressure, i.e. flow (random, revised model)"),
    ("condenser_coolant_pressure_random", "Condenser cooling water pressure, i.e. flow (random, revised model)"),
]
IDV = _group("IDV", [(f"IDV({i + 1})", n, "1", d, 0.0, 0.0, 1.0) for i, (n, d) in enumerate(_IDV_ROWS)])

# --- Disturbance signals: what the kernel's disturbance channels feed into the equations.
# The twenty random-variation processes (tefunc "Determination of Disturbed Values", the
# cubic splines of tesub8_) followed by the step channels IDV(1)..IDV(7). The model's
# right-hand side reads only this vector, never the IDV flags themselves.
_WALK_ROWS = [
    ("walk_feed4_a_fraction", "1", "Stream 4 A mole fraction before steps (process 1, IDV 8)", 0.485),
    ("walk_feed4_b_fraction", "1", "Stream 4 B mole fraction before steps (process 2, IDV 8)", 0.005),
    ("walk_d_feed_temperature", "degC", "D feed temperature before step (process 3, IDV 9)", 45.0),
    ("walk_c_feed_temperature", "degC", "Stream 4 temperature (process 4, IDV 10)", 45.0),
    ("walk_reactor_coolant_inlet_temperature", "degC", "Reactor cooling water inlet temperature before step (process 5, IDV 11)", 35.0),
    ("walk_condenser_coolant_inlet_temperature", "degC", "Condenser cooling water inlet temperature before step (process 6, IDV 12)", 40.0),
    ("walk_kinetics_factor_1", "1", "Rate factor of reaction 1 (process 7, IDV 13)", 1.0),
    ("walk_kinetics_factor_2", "1", "Rate factor of reaction 2 (process 8, IDV 13)", 1.0),
    ("walk_stripper_heat_transfer", "1", "Stripper heat-transfer deviation (process 9, IDV 16)", 0.0),
    ("walk_reactor_heat_transfer", "1", "Reactor heat-transfer deviation (process 10, IDV 17)", 0.0),
    ("walk_condenser_heat_transfer", "1", "Condenser heat-transfer deviation (process 11, IDV 18)", 0.0),
    ("walk_reactor_effluent_flow", "1", "Reactor-to-separator flow deviation (process 12, IDV 20)", 0.0),
    ("walk_a_feed_temperature", "degC", "A feed temperature (process 13, IDV 21)", 45.0),
    ("walk_e_feed_temperature", "degC", "E feed temperature (process 14, IDV 22)", 45.0),
    ("walk_a_feed_valve_range", "lbmol/h", "A feed full-scale flow (process 15, IDV 23)", 100.0),
    ("walk_d_feed_valve_range", "lbmol/h", "D feed full-scale flow (process 16, IDV 24)", 400.0),
    ("walk_e_feed_valve_range", "lbmol/h", "E feed full-scale flow (process 17, IDV 25)", 400.0),
    ("walk_a_c_feed_valve_range", "lbmol/h", "A and C feed full-scale flow (process 18, IDV 26)", 1500.0),
    ("walk_reactor_coolant_valve_range", "gpm", "Reactor cooling water full-scale flow (process 19, IDV 27)", 1000.0),
    ("walk_condenser_coolant_valve_range", "gpm", "Condenser cooling water full-scale flow (process 20, IDV 28)", 1200.0),
]
DISTURBANCE_SIGNALS = _group(
    "disturbance signal",
    [(f"WALK({i + 1})", n, u, d, b) for i, (n, u, d, b) in enumerate(_WALK_ROWS)]
    + [(f"IDV({i + 1})", f"step_{IDV.tags[i].name}", "1", IDV.tags[i].description, 0.0, 0.0, 1.0) for i in range(7)],
)
N_WALKS = len(_WALK_ROWS)

# --- True outputs: noise-free functions of the true state, for interlocks, endpoints and
# reports (tefunc "Monitoring Outputs", xmeasmonitor, and the shutdown checks). Never
# visible to a controller or the ASM layer as measurements.
def _true_output_rows() -> list[tuple]:
    from tep_casadi import constants as k

    rows = [
        ("reactor_pressure_true", "kPa gauge", "Reactor pressure, delay- and noise-free", 2705.0, None, k.TRIP_REACTOR_PRESSURE_KPA),
        ("reactor_temperature_true", "degC", "Reactor temperature, noise-free", 120.4, None, k.TRIP_REACTOR_TEMPERATURE_C),
        ("reactor_liquid_volume", "m3", "Reactor liquid holdup volume", None, *k.TRIP_REACTOR_VOLUME_M3),
        ("separator_liquid_volume", "m3", "Separator liquid holdup volume", None, *k.TRIP_SEPARATOR_VOLUME_M3),
        ("stripper_liquid_volume", "m3", "Stripper liquid holdup volume", None, *k.TRIP_STRIPPER_VOLUME_M3),
    ]
    out = [(f"TRUE({i + 1})", n, u, d, b if b is not None else float("nan"), None, None, lo, hi)
           for i, (n, u, d, b, lo, hi) in enumerate(rows)]
    more = []
    for c in "acdefgh":
        more.append((f"reactor_rate_{c}", "kmol/h", f"Net reaction rate of {c.upper()} in the reactor (xmeasmonitor)"))
    for c in _COMPONENTS:
        more.append((f"reactor_partial_pressure_{c}", "kPa abs", f"Reactor partial pressure of {c.upper()} (xmeasmonitor)"))
    for c in "abcdef":
        more.append((f"reactor_feed_{c}_true", "mol%", f"Delay-free {c.upper()} in reactor feed (stream 6)"))
    for c in _COMPONENTS:
        more.append((f"purge_{c}_true", "mol%", f"Delay-free {c.upper()} in purge (stream 9)"))
    for c in "defgh":
        more.append((f"product_{c}_true", "mol%", f"Delay-free {c.upper()} in product (stream 11)"))
    for c in "abc":
        more.append((f"feed4_{c}_true", "mol%", f"{c.upper()} in A and C feed (stream 4)"))
    more += [
        ("product_rate_g", "kmol/h", "G in the product stream (stream 11)"),
        ("product_rate_h", "kmol/h", "H in the product stream (stream 11)"),
        ("product_rate_f", "kmol/h", "F in the product stream (stream 11)"),
        ("operating_cost_per_hour", "$/h", "Operating cost on noise-free values (xmeasmonitor 62; Downs and Vogel)"),
        ("operating_cost_per_product", "ct/kmol", "Operating cost per product on noise-free values (xmeasmonitor 60)"),
        ("a_feed_temperature", "degC", "A feed temperature (xmeasadd 1)"),
        ("d_feed_temperature", "degC", "D feed temperature (xmeasadd 2)"),
        ("e_feed_temperature", "degC", "E feed temperature (xmeasadd 3)"),
        ("c_feed_temperature", "degC", "A and C feed temperature (xmeasadd 4)"),
        ("reactor_coolant_inlet_temperature", "degC", "Reactor cooling water inlet temperature (xmeasadd 5)"),
        ("reactor_coolant_flow", "m3/h", "Reactor cooling water flow (xmeasadd 6)"),
        ("condenser_coolant_inlet_temperature", "degC", "Condenser cooling water inlet temperature (xmeasadd 7)"),
        ("condenser_coolant_flow", "m3/h", "Condenser cooling water flow (xmeasadd 8)"),
    ]
    n0 = len(out)
    out += [(f"TRUE({n0 + i + 1})", n, u, d, float("nan")) for i, (n, u, d) in enumerate(more)]
    return out


TRUE_OUTPUTS = _group("true output", _true_output_rows())

# --- Sampled analyzers (tefunc "Analyzer Outputs"): which XMEAS each one reports ---------
GAS_ANALYZER = tuple(t.name for t in XMEAS if t.unit == "mol%" and t.name.startswith(("reactor_feed_", "purge_")))  # 0.1 h
PRODUCT_ANALYZER = tuple(t.name for t in XMEAS if t.unit == "mol%" and t.name.startswith("product_"))  # 0.25 h
ANALYZED = GAS_ANALYZER + PRODUCT_ANALYZER
CONTINUOUS = tuple(t.name for t in XMEAS if t.name not in ANALYZED)

# The valve-position states, in XMV order (states 39-50)
VALVE_STATES = slice(STATES.index(f"valve_{XMV.tags[0].name}"), STATES.index(f"valve_{XMV.tags[-1].name}") + 1)
assert tuple(STATES.names[VALVE_STATES]) == tuple(f"valve_{n}" for n in XMV.names)

# --- Supervisory setpoints: the nine setpoints a supervisor may move (paper, "Action
# interface"), with their validated ranges. Base values: the Downs and Vogel base case
# as run by Ricker (1996). Ranges: inside Downs and Vogel's operating constraints
# (Table 5: reactor pressure below 2895 kPa, reactor level 50-100 %, separator and
# stripper levels 30-100 %, reactor temperature below 150 degC), narrowed to what the
# regulatory layer is tuned for.
SETPOINTS = _group("setpoint", [
    ("SP(production_rate)", "production_rate", "m3/h", "Product flow target (stream 11), via the production index", 22.9, 16.0, 30.0),
    ("SP(pct_g)", "pct_g", "mol%", "G in product, loop 13 setpoint", 53.7, 10.0, 90.0),
    ("SP(reactor_pressure)", "reactor_pressure", "kPa gauge", "Reactor pressure, loop 12 setpoint", 2705.0, 2550.0, 2895.0),
    ("SP(reactor_level)", "reactor_level", "%", "Reactor level, loop 11 setpoint", 75.0, 50.0, 90.0),
    ("SP(separator_level)", "separator_level", "%", "Separator level, loop 10 setpoint", 50.0, 30.0, 80.0),
    ("SP(stripper_level)", "stripper_level", "%", "Stripper level, loop 9 setpoint", 50.0, 30.0, 80.0),
    ("SP(reactor_temperature)", "reactor_temperature", "degC", "Reactor temperature, loop 16 setpoint", 120.4, 110.0, 130.0),
    ("SP(ya)", "ya", "%", "A / (A + C) in reactor feed, loop 14 setpoint", 54.955, 40.0, 70.0),
    ("SP(yac)", "yac", "mol%", "A + C in reactor feed, loop 15 setpoint", 58.571, 45.0, 70.0),
])

# --- Regulatory controller: its state and its per-scan diagnostics --------------------
def _controller_rows() -> list[tuple]:
    rows = [(f"U({t.symbol})", f"u_{t.name}", "%", f"Commanded {t.description}") for t in XMV]
    rows += [(f"E({i})", f"e_loop{i}", "", f"Loop {i} error at its previous execution") for i in range(1, 19)]
    rows += [("E(19H)", "e_loop19_high", "%", "Loop 19 high-override error at the previous scan"),
             ("E(19L)", "e_loop19_low", "%", "Loop 19 low-override error at the previous scan")]
    rows += [(f"R({i})", f"r{i}", "", f"Ratio r{i} of loop {i}") for i in range(1, 8)]
    rows += [
        ("SP(17)", "separator_temperature_sp", "degC", "Loop 17 set-point, the output of loop 11"),
        ("EADJ", "eadj", "kmol/h", "Loop 13 output: E-feed molar adjustment"),
        ("F(8)", "production_trim", "Fp", "Loop 8 output, added to the feeds' production index"),
        ("F(RAMP)", "production_ramp", "Fp", "Rate-limited production index from the production set-point"),
        ("F(OR)", "pressure_override", "Fp", "Loop 18 output (<= 0), added to the production index"),
        ("U5(HI)", "recycle_override_high", "%", "Loop 19 high-override output (<= 0) on the recycle valve"),
        ("U5(LO)", "recycle_override_low", "%", "Loop 19 low-override output (>= 0) on the recycle valve"),
        ("SP(G)", "pct_g_ramp", "mol%", "Rate-limited %G set-point in use"),
        ("YMAX(1)", "capacity_a_feed", "kscmh", "Estimated A-feed capacity (eq. 2)"),
        ("YMAX(2)", "capacity_d_feed", "kg/h", "Estimated D-feed capacity (eq. 2)"),
        ("YMAX(3)", "capacity_e_feed", "kg/h", "Estimated E-feed capacity (eq. 2)"),
        ("YMAX(4)", "capacity_a_c_feed", "kscmh", "Estimated A and C feed capacity (eq. 2)"),
        ("SAT", "feed_constrained", "1", "1 while a saturated feed caps the production index"),
        ("LOST(A)", "a_feed_lost", "1", "1 once the A feed is declared lost (its demand moved to stream 4)"),
        ("M(TRIM)", "trims_on", "1", "Composition trims active (one-way)"),
        ("M(OVR)", "overrides_on", "1", "Override loops active (one-way)"),
    ]
    return [(s, n, u, d, 0.0) for s, n, u, d in rows]


CONTROLLER_STATES = _group("controller state", _controller_rows())


def _diagnostic_rows() -> list[tuple]:
    rows = [(f"LO({t.symbol})", f"saturated_low_{t.name}", "1", f"{t.description} at its low limit") for t in XMV]
    rows += [(f"HI({t.symbol})", f"saturated_high_{t.name}", "1", f"{t.description} at its high limit") for t in XMV]
    rows += [(f"ERR({i})", f"error_loop{i}", "", f"Loop {i} error this scan") for i in range(1, 19)]
    rows += [
        ("ERR(19H)", "error_loop19_high", "%", "Loop 19 high-override error this scan"),
        ("ERR(19L)", "error_loop19_low", "%", "Loop 19 low-override error this scan"),
        ("OVR(18)", "pressure_override_active", "1", "Loop 18 is cutting the production index"),
        ("OUT(18)", "pressure_override_output", "Fp", "Loop 18 output"),
        ("OVR(19)", "recycle_override_active", "1", "Loop 19 is moving the recycle valve"),
        ("OUT(19)", "recycle_override_output", "%", "Loop 19 output (high + low)"),
        ("OVR(SAT)", "feed_saturation_active", "1", "A saturated feed caps the production index"),
        ("OVR(LOSS)", "a_feed_loss_active", "1", "The A feed is declared lost"),
        ("FP", "production_index", "Fp", "Production index applied to the feeds"),
        ("FP(57)", "production_index_other", "Fp", "Production index applied to purge and underflows"),
    ]
    return [(s, n, u, d, 0.0) for s, n, u, d in rows]


CONTROLLER_DIAGNOSTICS = _group("controller diagnostic", _diagnostic_rows())
