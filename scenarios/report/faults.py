"""What an I/O fault did to a signal, for the figures and the viewer.

An episode's trajectory records the measurement as the loops and the supervisor read it,
that is faulted (``tep_casadi.faults``), and the true process beside it in
``tags.TRUE_OUTPUTS``. ``TRUE_TWIN`` is the one place that pairs a reading with the true
value it reports, in the reading's unit (a level's true twin is a liquid volume, turned
into the indicated % by the kernel's own formula). A stuck valve's position is not
recorded, only its command: its panel shows the command, and the caption says that the
valve held its position from the fault's onset.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from scenarios.model import FaultSpec
from tep_casadi import constants, tags
from tep_casadi.faults import FaultKind

MAX_FAULT_PANELS = 2  # more faulted signals than this are listed, not drawn (the figure stays readable)

_LEVELS = {"reactor_level": ("reactor_liquid_volume", constants.reactor_level_pct),
           "separator_level": ("separator_liquid_volume", constants.separator_level_pct),
           "stripper_level": ("stripper_liquid_volume", constants.stripper_level_pct)}


def _twins() -> dict[str, tuple[str, Callable[[np.ndarray], np.ndarray] | None]]:
    """XMEAS name -> (its true output, conversion to the reading's unit or None): a level's
    volume, else the true output named after the reading (reactor pressure and temperature,
    every analyzer)."""
    out: dict[str, tuple[str, Callable | None]] = {}
    for name in tags.XMEAS.names:
        if name in _LEVELS:
            out[name] = _LEVELS[name]
        elif f"{name}_true" in tags.TRUE_OUTPUTS.names:
            out[name] = (f"{name}_true", None)
    return out


TRUE_TWIN = _twins()


def true_value(traj, tag: str) -> np.ndarray | None:
    """The true value behind reading ``tag`` over ``traj`` (a ``load.Trajectory``), in the
    reading's unit; None where the plant records none (a flow, a compressor's work)."""
    twin = TRUE_TWIN.get(tag)
    if twin is None or twin[0] not in traj.true_names:
        return None
    name, convert = twin
    values = traj.true_output(name)
    return values if convert is None else convert(values)


@dataclass(frozen=True)
class FaultPanel:
    """One faulted signal as the episode figure draws it, with every fault acting on it."""

    tag: str  # an XMEAS name, or an XMV name for a stuck valve
    on_valve: bool
    faults: tuple[FaultSpec, ...]


def fault_panels(faults: tuple[FaultSpec, ...]) -> tuple[FaultPanel, ...]:
    """The faulted signals in the scenario's order, at most ``MAX_FAULT_PANELS``."""
    order: list[tuple[str, bool]] = []
    for f in faults:
        key = (f.tag, f.kind.on_valve)
        if key not in order:
            order.append(key)
    return tuple(FaultPanel(tag, valve, tuple(f for f in faults if (f.tag, f.kind.on_valve) == (tag, valve)))
                 for tag, valve in order[:MAX_FAULT_PANELS])


def signal(tag: str, on_valve: bool):
    """The schema row of the faulted signal (for its description and unit)."""
    return tags.XMV[tag] if on_valve else tags.XMEAS[tag]


def describe(f: FaultSpec) -> str:
    """One fault in words, for a human reader of the report (never shown to a supervisor)."""
    s = signal(f.tag, f.kind.on_valve)
    when = f"from {f.onset_h:g} h, " + ("never cleared" if f.clear_h is None else f"cleared at {f.clear_h:g} h")
    what = {FaultKind.SENSOR_BIAS: f"the reading is the true value {f.magnitude:+g} {s.unit}",
            FaultKind.SENSOR_DRIFT: f"the reading drifts from the true value at {f.magnitude:+g} {s.unit}/h",
            FaultKind.SENSOR_FREEZE: "the reading holds the value it showed at onset",
            FaultKind.VALVE_STUCK: "the valve held its position at onset whatever its command (its position is "
                                   "not recorded: the panel shows the command)"}[f.kind]
    return f"{f.kind.value} on {f.tag}: {what}, {when}"


def caption(faults: tuple[FaultSpec, ...]) -> str:
    """The figure caption's account of the fault panels (empty without faults)."""
    if not faults:
        return ""
    panels = fault_panels(faults)
    drawn = {(p.tag, p.on_valve) for p in panels}
    parts = []
    for p in panels:
        s = signal(p.tag, p.on_valve)
        if p.on_valve:
            shown = f"{s.description}, its command"
        elif TRUE_TWIN.get(p.tag) is not None:
            shown = f"{s.description}, measured (solid) and true (dashed)"
        else:
            shown = f"{s.description}, measured (the plant records no true value for it)"
        parts.append(f"{shown}: " + "; ".join(describe(f) for f in p.faults))
    text = "Fault panels (onset and clearing marked): " + ". ".join(parts) + "."
    rest = [f for f in faults if (f.tag, f.kind.on_valve) not in drawn]
    if rest:
        text += " Not drawn: " + "; ".join(describe(f) for f in rest) + "."
    return text
