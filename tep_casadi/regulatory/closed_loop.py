"""The closed loop: a regulatory scan (36 s) and the 20 plant steps it holds, compiled.

One scan is one CasADi function - the PI law of every loop followed by 20 RK4 steps of
the plant - so the closed loop is exactly linearizable and runs with no Python between
steps; ``mapaccum`` strings scans into loops of many scans. ``ClosedLoopSimulator``
drives it over an episode with set-point and configuration schedules; the plant side
(disturbances, noise, analyzers, interlocks) is a ``PlantSimulator``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from tep_casadi import tags
from tep_casadi.codegen import BufferedFunction, cached_function
from tep_casadi.disturbances import STEP_H, IdvSchedule
from tep_casadi.faults import FaultSchedule
from tep_casadi.plant import Trip, build, chunk
from tep_casadi.regulatory.controller import Configuration, initial_state, scan_function
from tep_casadi.regulatory.loops import SUBSTITUTABLE
from tep_casadi.regulatory.setpoints import SetpointChange
from tep_casadi.simulator import NonFiniteStateError, PlantSimulator, PlantState

STEPS_PER_SCAN = 20
SCAN_H = STEPS_PER_SCAN * STEP_H
SCAN_LOOP_SIZES = (100, 10, 1)  # scans per compiled call (100 scans = 1 h)
N_CARRIED = 7  # plant (x, vcv, an_held, an_sample, tripped), controller state, last y


def _suffix(substeps: int, faulted: bool = False, substituted: bool = False) -> str:
    """Function names: the kernel's 20 steps per scan keep the plain name, a shadow's
    coarser scan is named by its step count, the fault layer's variant ends in _f, the
    variant with substituted transmitters in _s."""
    return ("" if substeps == STEPS_PER_SCAN else f"_{substeps}") + ("_f" if faulted else "") + \
        ("_s" if substituted else "")


FAULT_INPUTS = ("y_offset", "y_hold", "y_held", "xmv_hold", "xmv_held")  # tep_casadi.faults.FaultInputs
# A transmitter taken out of service: where ``y_substitute`` is set, the controller reads
# ``y_substitute_value`` in its place (a value the caller infers, as a control room runs a
# loop on an inferential measurement); the recorded measurement stays the transmitter's.
SUBSTITUTE_INPUTS = ("y_substitute", "y_substitute_value")


@lru_cache(maxsize=None)
def closed_loop_scan(substeps: int = STEPS_PER_SCAN, faulted: bool = False,
                     substituted: bool = False) -> ca.Function:
    """(plant carried, c, y, set-points, activation, analyzer flags, per-step inputs)
    -> (plant carried, c, y) and per-scan records. The plant makes ``substeps`` RK4
    steps per scan: 20 of 1.8 s (the kernel's step), or fewer, longer ones in a shadow.

    ``faulted``: the I/O fault layer (``tep_casadi.faults``) sits between the plant and
    the controller, with five more per-scan inputs: every recorded and carried
    measurement is the plant's plus an offset, or a held value where a transmitter is
    frozen, and a stuck valve receives its held position instead of its command (the
    recorded XMV stays the command, as a control room sees it). The plain scan is kept
    for runs without faults, so they are computed exactly as before.

    ``substituted``: two more per-scan inputs (``SUBSTITUTE_INPUTS``) put transmitters
    out of service for the controller only: it reads the given value where the mask is
    set, and every recorded measurement stays what the transmitter reads."""
    plant = chunk(build(SCAN_H / substeps), substeps)
    ctrl = scan_function()
    names = [plant.name_in(i) for i in range(plant.n_in())]
    sym = {n: ca.MX.sym(n, plant.size1_in(i), plant.size2_in(i)) for i, n in enumerate(names)}
    c = ca.MX.sym("c", ctrl.size1_in(1))
    y = ca.MX.sym("y", ctrl.size1_in(0))
    sp = ca.MX.sym("setpoints", ctrl.size1_in(2))
    act = ca.MX.sym("activate", 2)
    gas_new = ca.MX.sym("gas_new")
    prod_new = ca.MX.sym("product_new")
    ny = ctrl.size1_in(0)
    sub_in = [ca.MX.sym(n, ny) for n in SUBSTITUTE_INPUTS] if substituted else []
    y_read = ca.if_else(sub_in[0] > 0.5, sub_in[1], y) if substituted else y
    xmv, c_next, diag = ctrl(y_read, c, sp, act, gas_new, prod_new)
    nu = xmv.size1()
    fault_in = [ca.MX.sym(n, ny if n.startswith("y") else nu) for n in FAULT_INPUTS] if faulted else []
    applied = xmv
    if faulted:
        _off, _yh, _yv, uh, uv = fault_in
        applied = ca.if_else(uh > 0.5, uv, xmv)
    args = [sym[n] for n in names]
    args[names.index("xmv")] = ca.repmat(applied, 1, substeps)
    x_n, vcv_n, held_n, sample_n, tripped_n, y_steps, trip, true = plant(*args)
    if faulted:
        off, yh, yv = (ca.repmat(v, 1, substeps) for v in fault_in[:3])
        y_steps = ca.if_else(yh > 0.5, yv, y_steps + off)
    carried_in = [sym["x"], sym["vcv"], sym["an_held"], sym["an_sample"], sym["tripped"], c, y]
    per_scan_in = [sp, act, gas_new, prod_new] + [sym[n] for n in names[6:]] + fault_in + sub_in
    inputs = carried_in + per_scan_in
    in_names = ["x", "vcv", "an_held", "an_sample", "tripped", "c", "y",
                "setpoints", "activate", "gas_new", "product_new"] + names[6:] + (list(FAULT_INPUTS) if faulted else []) \
        + (list(SUBSTITUTE_INPUTS) if substituted else [])
    outputs = [x_n, vcv_n, held_n, sample_n, tripped_n, c_next, y_steps[:, -1], y_steps, trip, true, xmv, diag]
    out_names = ["x_next", "vcv_next", "an_held_next", "an_sample_next", "tripped_next", "c_next", "y_next",
                 "y_steps", "trip_steps", "true_steps", "xmv", "diagnostics"]
    return ca.Function(f"tep_closed_loop_scan{_suffix(substeps, faulted, substituted)}", inputs, outputs, in_names,
                       out_names)


@lru_cache(maxsize=None)
def _compiled_scans(n_scans: int, substeps: int = STEPS_PER_SCAN, faulted: bool = False,
                    substituted: bool = False) -> ca.Function:
    """``n_scans`` scans in one compiled call; the carried values are returned after
    every scan (a column each), so a caller can stop at any scan without re-running.
    Found by the model's source key on a warm cache (no symbolic build)."""
    name = f"tep_scan_states{n_scans}{_suffix(substeps, faulted, substituted)}"
    if substituted:
        return cached_function(name, lambda: _scan_states(n_scans, substeps, faulted, True),
                               args=(n_scans, substeps, faulted, "substituted"))
    if not faulted:  # the key of the plain loops as before
        return cached_function(name, lambda: _scan_states(n_scans, substeps, False), args=(n_scans, substeps))
    return cached_function(name, lambda: _scan_states(n_scans, substeps, True), args=(n_scans, substeps, True))


def _scan_states(n_scans: int, substeps: int, faulted: bool, substituted: bool = False) -> ca.Function:
    scan = closed_loop_scan(substeps, faulted, substituted)
    suffix = _suffix(substeps, faulted, substituted)
    loop = scan.mapaccum(f"tep_scan_loop{n_scans}{suffix}", n_scans, N_CARRIED)
    ins = [ca.MX.sym(scan.name_in(i), scan.size1_in(i), scan.size2_in(i) * (1 if i < N_CARRIED else n_scans))
           for i in range(scan.n_in())]
    outs = loop(*ins)
    return ca.Function(f"tep_scan_states{n_scans}{suffix}", ins, list(outs),
                       [scan.name_in(i) for i in range(scan.n_in())], [scan.name_out(i) for i in range(scan.n_out())])


@dataclass(frozen=True)
class ControllerDiagnostics:
    """The regulatory layer's diagnostics at one scan (tags.CONTROLLER_DIAGNOSTICS)."""

    time_h: float
    saturated: dict[str, str]  # XMV name -> "low" or "high", for valves at a limit
    pressure_override_active: bool
    pressure_override_output: float
    recycle_override_active: bool
    recycle_override_output: float
    feed_saturation_active: bool
    a_feed_loss_active: bool
    loop_errors: dict[str, float]  # "loop1".."loop18", "loop19_high", "loop19_low"
    production_index: float

    @classmethod
    def from_row(cls, time_h: float, row: np.ndarray) -> "ControllerDiagnostics":
        d = dict(zip(tags.CONTROLLER_DIAGNOSTICS.names, row.tolist()))
        saturated = {}
        for name in tags.XMV.names:
            if d[f"saturated_low_{name}"] > 0.5:
                saturated[name] = "low"
            elif d[f"saturated_high_{name}"] > 0.5:
                saturated[name] = "high"
        errors = {k.removeprefix("error_"): v for k, v in d.items() if k.startswith("error_")}
        return cls(
            time_h=time_h, saturated=saturated,
            pressure_override_active=d["pressure_override_active"] > 0.5,
            pressure_override_output=d["pressure_override_output"],
            recycle_override_active=d["recycle_override_active"] > 0.5,
            recycle_override_output=d["recycle_override_output"],
            feed_saturation_active=d["feed_saturation_active"] > 0.5,
            a_feed_loss_active=d["a_feed_loss_active"] > 0.5,
            loop_errors=errors, production_index=d["production_index"],
        )


def activated(controller: np.ndarray, trims: bool = False, overrides: bool = False) -> np.ndarray:
    """The controller state with a component switched on (one way: never off)."""
    c = np.array(controller, dtype=float)
    if trims:
        c[tags.CONTROLLER_STATES.index("trims_on")] = 1.0
    if overrides:
        c[tags.CONTROLLER_STATES.index("overrides_on")] = 1.0
    return c


@dataclass(frozen=True)
class ScanEnd:
    """The closed loop's whole state at the end of one scan: where a caller that ran
    many scans in one call can resume as if it had stopped there."""

    plant: PlantState
    controller: np.ndarray


@dataclass(frozen=True)
class ScanRecord:
    """What one call to ``advance`` recorded: per plant step and per scan."""

    steps: np.ndarray  # kernel step index (t = step x 1.8 s) of each recorded plant step
    y: np.ndarray
    true: np.ndarray
    xmv: np.ndarray  # per step (the scan's command, held)
    scan_steps: np.ndarray
    diagnostics: np.ndarray  # per scan (tags.CONTROLLER_DIAGNOSTICS)
    ends: tuple[ScanEnd, ...] = ()  # per scan, when asked for (``advance(keep_ends=True)``)

    def diagnostics_at(self, i: int) -> ControllerDiagnostics:
        """Typed diagnostics of the i-th recorded scan."""
        return ControllerDiagnostics.from_row(float(self.scan_steps[i] * STEP_H), self.diagnostics[i])

    def scan(self, i: int) -> "ScanRecord":
        """The record of the i-th scan alone (what ``advance(1)`` would have returned)."""
        a, b = np.searchsorted(self.steps, self.scan_steps[i], "right"), np.searchsorted(
            self.steps, self.scan_steps[i] + STEPS_PER_SCAN, "right")
        return ScanRecord(self.steps[a:b], self.y[a:b], self.true[a:b], self.xmv[a:b], self.scan_steps[i:i + 1],
                          self.diagnostics[i:i + 1], self.ends[i:i + 1])

    @classmethod
    def concat(cls, parts: list["ScanRecord"]) -> "ScanRecord":
        """One record of consecutive stretches (empty, with the right widths, for none)."""
        if not parts:
            return cls(np.empty(0, int), np.empty((0, len(tags.XMEAS))), np.empty((0, len(tags.TRUE_OUTPUTS))),
                       np.empty((0, len(tags.XMV))), np.empty(0, int),
                       np.empty((0, len(tags.CONTROLLER_DIAGNOSTICS))))
        if len(parts) == 1:
            return parts[0]
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                     ("steps", "y", "true", "xmv", "scan_steps", "diagnostics")),
                   ends=tuple(e for p in parts for e in p.ends))


@dataclass
class ClosedLoopSimulator:
    """The plant under the regulatory layer, advanced a scan at a time."""

    schedule: IdvSchedule = field(default_factory=IdvSchedule)
    horizon_h: float = 48.0
    configuration: Configuration = Configuration(False, False)
    noise_seed: float = 1431655765.0  # the measurement-noise generator's seed (the kernel's default)
    disturbance_seed: float = 1431655765.0  # the process-disturbance generator's seed (the kernel's default)
    setpoints: np.ndarray = field(default_factory=lambda: np.array(tags.SETPOINTS.base_vector()))
    plant: PlantSimulator | None = None  # given: run this plant instance (e.g. a shadow)
    controller: np.ndarray | None = None  # given: start from this controller state
    faults: FaultSchedule = FaultSchedule()  # the I/O fault layer (none: the instruments are sound)
    fault_held: dict[int, float] | None = None  # given: values already held (a shadow that knows the faults)

    def __post_init__(self) -> None:
        if self.plant is None:
            self.plant = PlantSimulator(self.schedule, self.horizon_h, noise_seed=self.noise_seed,
                                        disturbance_seed=self.disturbance_seed)
        s = self.plant.state
        if self.controller is None:
            self.controller = initial_state(s.y, s.x[tags.VALVE_STATES], self.setpoints,
                                            self.configuration.trims, self.configuration.overrides)
        self.controller = np.array(self.controller, dtype=float)
        self.setpoints = np.array(self.setpoints, dtype=float)
        self._loops: dict[int, BufferedFunction] = {}
        # what frozen transmitters and stuck valves hold, captured at their onsets: the run's state
        self._held: dict[int, float] = dict(self.fault_held or {})
        # transmitters out of service for the controller: XMEAS index -> the value it reads instead
        self._substitutes: dict[int, float] = {}

    @property
    def state(self) -> PlantState:
        """The plant's whole state, the true one for the true plant: only the benchmark's
        episode runner reads it there (the ASM layer reads the properties below)."""
        return self.plant.state

    # What the control room sees of the plant: time, the measurement, the analyzers'
    # schedule (public), whether an interlock has tripped.
    @property
    def time_h(self) -> float:
        return self.plant.state.time_h

    @property
    def step(self) -> int:
        return self.plant.state.step

    @property
    def measurement(self) -> np.ndarray:
        """The last XMEAS vector (noisy, analyzers as displayed)."""
        return self.plant.state.y

    @property
    def tripped(self) -> bool:
        return self.plant.state.trip_step is not None

    def activate(self, trims: bool = False, overrides: bool = False) -> None:
        """Switch a component on from the next scan (one way: it cannot be switched off)."""
        self.controller = activated(self.controller, trims, overrides)

    def set_setpoint(self, name: str, value: float) -> None:
        SetpointChange(name, value, 0.0)
        sp = self.setpoints.copy()
        sp[tags.SETPOINTS.index(name)] = value
        self.setpoints = sp

    def substitute(self, name: str, value: float) -> None:
        """From the next scan the controller reads ``value`` in place of the transmitter
        ``name`` (one a loop measures: ``loops.SUBSTITUTABLE``); the recorded measurement
        stays the transmitter's. Called again, it refreshes the value: a caller whose
        value changes scan by scan advances one scan at a time."""
        if name not in SUBSTITUTABLE:
            raise ValueError(f"{name!r} feeds no regulatory loop (substitutable: {', '.join(SUBSTITUTABLE)})")
        if not np.isfinite(value):
            raise ValueError(f"substitute value for {name!r} is not finite: {value!r}")
        self._substitutes[tags.XMEAS.index(name)] = float(value)

    def restore(self, name: str) -> None:
        """The controller reads the transmitter ``name`` again from the next scan."""
        if self._substitutes.pop(tags.XMEAS.index(name), None) is None:
            raise ValueError(f"{name!r} is not substituted")

    @property
    def substituted(self) -> dict[str, float]:
        """The transmitters out of service for the controller and the values it reads."""
        return {tags.XMEAS.names[i]: v for i, v in sorted(self._substitutes.items())}

    def _loop(self, n: int) -> BufferedFunction:
        key = (n, bool(self._substitutes))
        if key not in self._loops:
            self._loops[key] = BufferedFunction(_compiled_scans(n, STEPS_PER_SCAN // self.plant.stride,
                                                                bool(self.faults), *((True,) if key[1] else ())))
        return self._loops[key]

    def _substitute_args(self, n: int) -> tuple[np.ndarray, ...]:
        """The substitution's inputs to ``n`` scans (none without a substitution)."""
        if not self._substitutes:
            return ()
        mask, value = np.zeros((n, len(tags.XMEAS))), np.zeros((n, len(tags.XMEAS)))
        for i, v in self._substitutes.items():
            mask[:, i], value[:, i] = 1.0, v
        return mask, value

    def _scans_per_call(self, scan: int, left: int) -> int:
        """The largest compiled loop that fits in ``left`` scans without crossing the
        fault layer's next onset or clearing (a held value is captured at a call's start)."""
        b = self.faults.next_boundary(scan) if self.faults else None
        room = left if b is None else min(left, b - scan)
        return next(c for c in SCAN_LOOP_SIZES if c <= room)

    def _fault_args(self, scan: int, n: int, plant: PlantState) -> tuple[np.ndarray, ...]:
        """The fault layer's inputs to ``n`` scans from ``scan`` (none without faults),
        after capturing what a fault starting now holds."""
        if not self.faults:
            return ()
        self._held = self.faults.capture(scan, plant.y, plant.x[tags.VALVE_STATES], self._held)
        return self.faults.inputs(scan, n, self._held).as_args()

    @property
    def held_values(self) -> dict[int, float]:
        """What the fault layer holds now (frozen readings, stuck positions), by fault."""
        return dict(self._held)

    def resume(self, end: ScanEnd) -> None:
        """Continue from the end of a recorded scan of this loop (fused runs stop where
        an event turned out to fall, without re-running)."""
        self.plant.state = end.plant
        self.controller = end.controller.copy()

    def _analyzer_news(self, scan_steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Did a new analyzer value appear in the 20 steps before each scan?"""
        gas, prod = self.plant.gas_due, self.plant.product_due
        window = np.arange(-STEPS_PER_SCAN + 1, 1)
        idx = np.clip(scan_steps[:, None] + window[None, :], 0, gas.size - 1)
        return gas[idx].any(axis=1).astype(float), prod[idx].any(axis=1).astype(float)

    def run(self, n_scans: int, changes: tuple[SetpointChange, ...] = ()) -> ScanRecord:
        """Run ``n_scans`` scans, applying each set-point change at the first scan at or
        after its time; stops at a trip. Returns one record for the whole stretch."""
        pending = sorted(changes, key=lambda c: c.time_h)
        parts = []
        end = self.state.step // STEPS_PER_SCAN + n_scans
        while self.state.step // STEPS_PER_SCAN < end and self.state.trip_step is None:
            scan = self.state.step // STEPS_PER_SCAN
            while pending and pending[0].time_h <= scan * SCAN_H + 1e-9:
                change = pending.pop(0)
                self.set_setpoint(change.name, change.value)
            stop = end if not pending else max(scan + 1, min(end, int(np.ceil(pending[0].time_h / SCAN_H - 1e-9))))
            parts.append(self.advance(stop - scan))
        return ScanRecord.concat(parts)

    def advance(self, n_scans: int, keep_ends: bool = False) -> ScanRecord:
        """Run ``n_scans`` scans with the current set-points and configuration; stops at a
        trip. ``keep_ends``: record the loop's state at the end of every scan."""
        s = self.plant.state
        if s.step % STEPS_PER_SCAN:
            raise ValueError("the closed loop starts scans on the 36-s grid")
        m = self.plant.stride
        per_scan = STEPS_PER_SCAN // m  # model steps per scan
        rows = n_scans * per_scan  # the record is written in place, each row once
        y_out, true_out = np.empty((rows, len(tags.XMEAS))), np.empty((rows, len(tags.TRUE_OUTPUTS)))
        xmv_out, diag_out = np.empty((rows, len(tags.XMV))), np.empty((n_scans, len(tags.CONTROLLER_DIAGNOSTICS)))
        ends: list[ScanEnd] = []
        first_step, done, row = s.step, 0, 0
        while done < n_scans and s.trip is Trip.NONE:
            n = self._scans_per_call(s.step // STEPS_PER_SCAN, n_scans - done)
            scan_steps = s.step + STEPS_PER_SCAN * np.arange(n)
            gas_new, prod_new = self._analyzer_news(scan_steps)
            exo = self.plant.model_inputs(s.step, n * per_scan)
            out = self._loop(n)(
                s.x, s.vcv, s.an_held, s.an_sample, 0.0, self.controller, s.y,
                np.tile(self.setpoints, (n, 1)), np.zeros((n, 2)), gas_new[:, None], prod_new[:, None], *exo,
                *self._fault_args(s.step // STEPS_PER_SCAN, n, s), *self._substitute_args(n),
            )
            x_n, vcv_n, held_n, sample_n, _tr, c_n, _y_last, y_steps, trip, true, xmv, diag = out
            if not np.all(np.isfinite(x_n)):
                raise NonFiniteStateError(f"closed loop became non-finite between t = {s.time_h:.4f} h and "
                                   f"{(s.step + n * STEPS_PER_SCAN) * STEP_H:.4f} h")
            codes = trip[:, 0]
            hit = np.flatnonzero(codes > 0)
            take = codes.size if hit.size == 0 else int(hit[0]) + 1
            n_scans_done = -(-take // per_scan)
            y_out[row:row + take] = y_steps[:take]
            true_out[row:row + take] = true[:take]
            xmv_out[row:row + n * per_scan].reshape(n, per_scan, -1)[...] = xmv[:, None, :]
            diag_out[done:done + n_scans_done] = diag[:n_scans_done]
            trip_code = Trip(int(codes[take - 1]))
            if keep_ends:  # every scan but the last ends untripped, on its carried values
                for i in range(n_scans_done - 1):
                    r = (i + 1) * per_scan - 1
                    ends.append(ScanEnd(PlantState(
                        step=s.step + m * (r + 1), x=x_n[i].copy(), vcv=vcv_n[i].copy(), an_held=held_n[i].copy(),
                        an_sample=sample_n[i].copy(), trip=Trip.NONE, trip_step=None, y=y_steps[r].copy(),
                        true=true[r].copy()), c_n[i].copy()))
            # the last scan's values are the call's final ones: after a trip the kernel
            # freezes x (the trip-step state) and the rest is never used again
            self.controller = c_n[-1].copy()
            self.plant.state = PlantState(
                step=s.step + m * take, x=x_n[-1].copy(), vcv=vcv_n[-1].copy(), an_held=held_n[-1].copy(),
                an_sample=sample_n[-1].copy(), trip=trip_code,
                trip_step=(s.step + m * take) if trip_code is not Trip.NONE else None,
                y=y_steps[take - 1].copy(), true=true[take - 1].copy(),
            )
            s = self.plant.state
            if keep_ends:
                ends.append(ScanEnd(s, self.controller.copy()))
            done += n_scans_done
            row += take
        return ScanRecord(
            steps=first_step + m * (1 + np.arange(row)), y=y_out[:row], true=true_out[:row], xmv=xmv_out[:row],
            scan_steps=first_step + STEPS_PER_SCAN * np.arange(done), diagnostics=diag_out[:done], ends=tuple(ends),
        )
