"""Alarms on the measured signals: a table in the plant schema, hysteresis and on-delay.

Annunciation limits sit strictly inside the trip limits (tags.XMEAS hard limits): the
normal operating limits of Downs and Vogel (1993) Table 5 for pressure, temperature and
levels, and a critical reactor-pressure alarm between the high alarm and the interlock.
An alarm annunciates when its signal has stayed beyond the limit for the on-delay, and
clears when the signal is back inside by the hysteresis band. The tracker is a pure step
function over an immutable state.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum

import numpy as np

from tep_casadi import tags


class Direction(str, Enum):
    HIGH = "high"
    LOW = "low"


class Priority(int, Enum):
    CRITICAL = 0
    HIGH = 1
    MEDIUM = 2


@dataclass(frozen=True)
class AlarmSpec:
    name: str
    tag: str  # XMEAS name
    direction: Direction
    limit: float
    hysteresis: float
    on_delay_h: float
    priority: Priority
    source: str


ON_DELAY_H = 0.02  # two regulatory scans: one noisy sample does not annunciate

ALARMS: tuple[AlarmSpec, ...] = (
    AlarmSpec("reactor_pressure_high", "reactor_pressure", Direction.HIGH, 2895.0, 10.0, ON_DELAY_H,
              Priority.HIGH, "Downs and Vogel Table 5: reactor pressure normal limit 2895 kPa"),
    AlarmSpec("reactor_pressure_critical", "reactor_pressure", Direction.HIGH, 2950.0, 10.0, ON_DELAY_H,
              Priority.CRITICAL, "between the high alarm and the 3000 kPa interlock (Ricker's override limit)"),
    AlarmSpec("reactor_temperature_high", "reactor_temperature", Direction.HIGH, 150.0, 1.0, ON_DELAY_H,
              Priority.HIGH, "Downs and Vogel Table 5: reactor temperature normal limit 150 degC"),
    AlarmSpec("reactor_level_low", "reactor_level", Direction.LOW, 50.0, 2.0, ON_DELAY_H, Priority.HIGH,
              "Downs and Vogel Table 5: reactor level 50-100 %"),
    AlarmSpec("reactor_level_high", "reactor_level", Direction.HIGH, 100.0, 2.0, ON_DELAY_H, Priority.HIGH,
              "Downs and Vogel Table 5: reactor level 50-100 %"),
    AlarmSpec("separator_level_low", "separator_level", Direction.LOW, 30.0, 2.0, ON_DELAY_H, Priority.MEDIUM,
              "Downs and Vogel Table 5: separator level 30-100 %"),
    AlarmSpec("separator_level_high", "separator_level", Direction.HIGH, 100.0, 2.0, ON_DELAY_H, Priority.MEDIUM,
              "Downs and Vogel Table 5: separator level 30-100 %"),
    AlarmSpec("stripper_level_low", "stripper_level", Direction.LOW, 30.0, 2.0, ON_DELAY_H, Priority.MEDIUM,
              "Downs and Vogel Table 5: stripper level 30-100 %"),
    AlarmSpec("stripper_level_high", "stripper_level", Direction.HIGH, 100.0, 2.0, ON_DELAY_H, Priority.MEDIUM,
              "Downs and Vogel Table 5: stripper level 30-100 %"),
)
ALARM = {a.name: a for a in ALARMS}
_COLUMN = np.array([tags.XMEAS.index(a.tag) for a in ALARMS])
_HIGH = np.array([a.direction is Direction.HIGH for a in ALARMS])
_LIMIT = np.array([a.limit for a in ALARMS])
_HYST = np.array([a.hysteresis for a in ALARMS])
_DELAY = np.array([a.on_delay_h for a in ALARMS])


@dataclass(frozen=True)
class AlarmState:
    """Per alarm: active or not, when it annunciated, since when it has been beyond."""

    active: tuple[bool, ...] = (False,) * len(ALARMS)
    onset_h: tuple[float | None, ...] = (None,) * len(ALARMS)
    beyond_since_h: tuple[float | None, ...] = (None,) * len(ALARMS)

    def active_alarms(self, now_h: float) -> dict[str, float]:
        """Active alarm names with their ages, h."""
        return {a.name: now_h - t for a, on, t in zip(ALARMS, self.active, self.onset_h) if on}


@dataclass(frozen=True)
class AlarmEvents:
    onsets: tuple[str, ...]
    clears: tuple[str, ...]


def step(state: AlarmState, now_h: float, y: np.ndarray) -> tuple[AlarmState, AlarmEvents]:
    """Advance the alarms by one measurement ``y`` (XMEAS) at ``now_h``."""
    v = np.asarray(y, float)[_COLUMN]
    beyond = np.where(_HIGH, v > _LIMIT, v < _LIMIT)
    inside = np.where(_HIGH, v < _LIMIT - _HYST, v > _LIMIT + _HYST)
    active, onset, since = list(state.active), list(state.onset_h), list(state.beyond_since_h)
    onsets, clears = [], []
    for i, a in enumerate(ALARMS):
        since[i] = (since[i] if since[i] is not None else now_h) if beyond[i] else None
        if not active[i] and since[i] is not None and now_h - since[i] >= _DELAY[i] - 1e-12:
            active[i], onset[i] = True, now_h
            onsets.append(a.name)
        elif active[i] and inside[i]:
            active[i], onset[i] = False, None
            clears.append(a.name)
    new = replace(state, active=tuple(active), onset_h=tuple(onset), beyond_since_h=tuple(since))
    return new, AlarmEvents(tuple(onsets), tuple(clears))
