"""The I/O fault layer: what the regulatory layer and the operator read, and what the
valves do, when instruments and actuators fail.

Faults sit at the boundary between the plant and everything that reads or commands it,
never inside the kernel: the plant's states and its interlocks keep acting on the true
process (Downs and Vogel's shutdown limits are on the true pressure, level and
temperature), while the measurement every loop, alarm and estimator reads passes through
this layer, and a stuck valve ignores its command. The kinds are the instrument failures
of alarm-management practice (EEMUA 191, ISA-18.2: bias, drift, frozen or "flat-lined"
transmitters) and the stuck actuator of the fault-tolerant-control literature (Blanke et
al., *Diagnosis and Fault-Tolerant Control*, ch. 1):

* ``SENSOR_BIAS``: XMEAS j reads its value plus a constant offset;
* ``SENSOR_DRIFT``: the offset grows as a ramp from zero at onset;
* ``SENSOR_FREEZE``: XMEAS j holds the value it showed at onset;
* ``VALVE_STUCK``: XMV j stays at the valve's position at onset, whatever its command.

Each acts from its onset to its optional clearing time, on the 36-s scan grid (the
regulatory layer's sampling: a fault takes effect from the first scan that starts at or
after its onset). The layer's values per scan are inputs of the compiled scan, so a
schedule is data and the kernel is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from tep_casadi import tags
from tep_casadi.regulatory.loops import SCAN_H  # the regulatory scan (36 s); the closed loop imports this module


class FaultKind(str, Enum):
    SENSOR_BIAS = "sensor_bias"
    SENSOR_DRIFT = "sensor_drift"
    SENSOR_FREEZE = "sensor_freeze"
    VALVE_STUCK = "valve_stuck"

    @property
    def on_valve(self) -> bool:
        return self is FaultKind.VALVE_STUCK


def scan_index(time_h: float) -> int:
    """The first scan that starts at or after ``time_h``."""
    return int(np.ceil(time_h / SCAN_H - 1e-9))


@dataclass(frozen=True)
class Fault:
    """One instrument or actuator fault. ``tag`` is an XMEAS name (sensor kinds) or an
    XMV name (``VALVE_STUCK``); ``magnitude`` is the bias in the tag's unit, or the drift
    rate in unit per hour (unused for a freeze or a stuck valve)."""

    kind: FaultKind
    tag: str
    onset_h: float
    clear_h: float | None = None
    magnitude: float = 0.0

    def __post_init__(self) -> None:
        group = tags.XMV if self.kind.on_valve else tags.XMEAS
        if self.tag not in group.names:
            what = "an XMV (manipulated variable)" if self.kind.on_valve else "an XMEAS tag"
            raise ValueError(f"{self.kind.value} on {self.tag!r}: not {what}")
        if not (np.isfinite(self.onset_h) and self.onset_h >= 0.0):
            raise ValueError(f"{self.kind.value} on {self.tag}: onset {self.onset_h} h must be finite and >= 0")
        if self.clear_h is not None and not (np.isfinite(self.clear_h) and self.clear_h > self.onset_h):
            raise ValueError(f"{self.kind.value} on {self.tag}: clearing time {self.clear_h} h is not after its "
                             f"onset {self.onset_h} h")
        if not np.isfinite(self.magnitude):
            raise ValueError(f"{self.kind.value} on {self.tag}: magnitude must be finite")

    @property
    def index(self) -> int:
        return (tags.XMV if self.kind.on_valve else tags.XMEAS).index(self.tag)

    @property
    def onset_scan(self) -> int:
        return scan_index(self.onset_h)

    @property
    def clear_scan(self) -> int | None:
        return None if self.clear_h is None else scan_index(self.clear_h)

    def active(self, scans: np.ndarray) -> np.ndarray:
        on = scans >= self.onset_scan
        return on if self.clear_scan is None else on & (scans < self.clear_scan)

    def offset(self, scans: np.ndarray) -> np.ndarray:
        """The additive offset at each scan's start (bias and drift; zero elsewhere)."""
        if self.kind is FaultKind.SENSOR_BIAS:
            return np.where(self.active(scans), self.magnitude, 0.0)
        if self.kind is FaultKind.SENSOR_DRIFT:
            return np.where(self.active(scans), self.magnitude * (scans - self.onset_scan) * SCAN_H, 0.0)
        return np.zeros(scans.shape)


@dataclass(frozen=True)
class FaultInputs:
    """The fault layer's inputs to ``n`` scans of the compiled closed loop, one row a scan."""

    y_offset: np.ndarray  # (n, XMEAS)
    y_hold: np.ndarray  # (n, XMEAS): 1 where the transmitter is frozen
    y_held: np.ndarray  # (n, XMEAS): the value it is frozen at
    xmv_hold: np.ndarray  # (n, XMV): 1 where the valve is stuck
    xmv_held: np.ndarray  # (n, XMV): the position it is stuck at

    def as_args(self) -> tuple[np.ndarray, ...]:
        return self.y_offset, self.y_hold, self.y_held, self.xmv_hold, self.xmv_held


@dataclass(frozen=True)
class FaultSchedule:
    """Every fault of a run. Frozen values are taken from the run itself at onset
    (``capture``), so the schedule is pure data and the captures are the run's state."""

    faults: tuple[Fault, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.faults)

    def boundaries(self) -> tuple[int, ...]:
        """Scans at which the layer's inputs change shape (onsets, clearings), sorted."""
        out = {f.onset_scan for f in self.faults} | {f.clear_scan for f in self.faults if f.clear_scan is not None}
        return tuple(sorted(out))

    def next_boundary(self, scan: int) -> int | None:
        """The first boundary after ``scan``."""
        return next((b for b in self.boundaries() if b > scan), None)

    def capture(self, scan: int, y: np.ndarray, valves: np.ndarray, held: dict[int, float]) -> dict[int, float]:
        """The held values after scan ``scan`` starts: a freeze or a stuck valve whose
        onset is this scan takes the measurement ``y`` / valve position ``valves`` now
        (once: a run resumed before the onset reaches the same value again)."""
        out = dict(held)
        for i, f in enumerate(self.faults):
            if f.kind in (FaultKind.SENSOR_FREEZE, FaultKind.VALVE_STUCK) and f.onset_scan == scan and i not in out:
                out[i] = float((valves if f.kind.on_valve else y)[f.index])
        return out

    def captures_within(self, first_scan: int, end_scan: int) -> bool:
        """Whether a freeze or a stuck valve starts in scans [first_scan, end_scan): its
        held value is taken from the run's own path then."""
        return any(f.kind in (FaultKind.SENSOR_FREEZE, FaultKind.VALVE_STUCK) and first_scan <= f.onset_scan < end_scan
                   for f in self.faults)

    def inputs(self, first_scan: int, n: int, held: dict[int, float]) -> FaultInputs:
        scans = first_scan + np.arange(n)
        nx, nu = len(tags.XMEAS), len(tags.XMV)
        off, yh, yv = np.zeros((n, nx)), np.zeros((n, nx)), np.zeros((n, nx))
        uh, uv = np.zeros((n, nu)), np.zeros((n, nu))
        for i, f in enumerate(self.faults):
            on = f.active(scans)
            if f.kind in (FaultKind.SENSOR_BIAS, FaultKind.SENSOR_DRIFT):
                off[:, f.index] += f.offset(scans)
            elif on.any():
                if i not in held:
                    raise ValueError(f"{f.kind.value} on {f.tag}: its held value was never captured at onset "
                                     f"(scan {f.onset_scan})")
                hold, value = (uh, uv) if f.kind.on_valve else (yh, yv)
                hold[on, f.index] = 1.0
                value[on, f.index] = held[i]
        return FaultInputs(off, yh, yv, uh, uv)

    def held_at(self, time_h: float, held: dict[int, float]) -> "HeldFaults":
        """The faults in force at ``time_h`` as they stand, for a shadow that knows them
        (the benchmark's oracle): a bias at its value, a drift at its offset now and
        still growing at its rate, a frozen transmitter or stuck valve at its held
        value; none clears (the future is not known)."""
        scan = scan_index(time_h)
        out = []
        for i, f in enumerate(self.faults):
            if not f.active(np.array([scan]))[0]:
                continue
            value = held.get(i, float(f.offset(np.array([scan]))[0]))
            out.append(HeldFault(f.kind, f.tag, value, f.magnitude if f.kind is FaultKind.SENSOR_DRIFT else 0.0))
        return HeldFaults(tuple(out))


@dataclass(frozen=True)
class HeldFault:
    """A fault as it stands at a shadow's start: ``value`` is the offset now (bias,
    drift) or the held value (freeze, stuck valve); ``rate_per_h`` the drift's rate."""

    kind: FaultKind
    tag: str
    value: float
    rate_per_h: float = 0.0

    def as_dict(self) -> dict:
        return {"kind": self.kind.value, "tag": self.tag, "value": self.value, "rate_per_h": self.rate_per_h}

    @classmethod
    def from_dict(cls, d: dict) -> "HeldFault":
        return cls(FaultKind(d["kind"]), str(d["tag"]), float(d["value"]), float(d.get("rate_per_h", 0.0)))


@dataclass(frozen=True)
class HeldFaults:
    """Faults held from a shadow's start on (empty: the nominal instruments)."""

    faults: tuple[HeldFault, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.faults)

    def without_sensors(self, names) -> "HeldFaults":
        """These faults less the transmitter faults (bias, drift, freeze) on ``names``: what
        a loop that no longer reads those transmitters is affected by. Valves stay."""
        drop = set(names)
        return HeldFaults(tuple(f for f in self.faults if f.kind.on_valve or f.tag not in drop))

    def schedule(self, start_h: float) -> tuple[FaultSchedule, dict[int, float]]:
        """The schedule and captures a shadow starting at ``start_h`` runs with."""
        out, held = [], {}
        for i, h in enumerate(self.faults):
            if h.kind is FaultKind.SENSOR_BIAS:
                out.append(Fault(h.kind, h.tag, start_h, None, h.value))
            elif h.kind is FaultKind.SENSOR_DRIFT:
                # the offset now, then the ramp: a bias at the present offset plus a drift from zero
                out.append(Fault(FaultKind.SENSOR_BIAS, h.tag, start_h, None, h.value))
                out.append(Fault(FaultKind.SENSOR_DRIFT, h.tag, start_h, None, h.rate_per_h))
            else:
                held[len(out)] = h.value
                out.append(Fault(h.kind, h.tag, start_h, None, 0.0))
        return FaultSchedule(tuple(out)), held
