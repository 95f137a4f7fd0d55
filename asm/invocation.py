"""When the ASM layer is invoked (paper, Methods: "Invocation").

On a new alarm, subject to a minimum interval between invocations; a periodic check;
a per-episode budget. An accepted action takes effect after a modelled decision latency.
Simulated time only: wall time never enters.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum


class Trigger(str, Enum):
    NEW_ALARM = "new_alarm"
    PERIODIC = "periodic"


@dataclass(frozen=True)
class InvocationPolicy:
    min_interval_h: float = 0.25
    periodic_h: float = 2.0
    budget: int = 12
    latency_h: float = 0.05


@dataclass(frozen=True)
class InvocationState:
    last_h: float | None = None
    used: int = 0
    alarm_pending: bool = False  # a new alarm arrived inside the minimum interval


def decide(policy: InvocationPolicy, state: InvocationState, now_h: float,
           new_alarm: bool) -> tuple[Trigger | None, InvocationState]:
    """Whether to invoke at ``now_h``; a new alarm inside the minimum interval is kept
    pending and invokes as soon as the interval has passed."""
    pending = state.alarm_pending or new_alarm
    if state.used >= policy.budget:
        return None, replace(state, alarm_pending=pending)
    since = None if state.last_h is None else now_h - state.last_h
    if pending and (since is None or since >= policy.min_interval_h - 1e-9):
        return Trigger.NEW_ALARM, InvocationState(now_h, state.used + 1, False)
    reference = 0.0 if state.last_h is None else state.last_h
    if now_h - reference >= policy.periodic_h - 1e-9:
        return Trigger.PERIODIC, InvocationState(now_h, state.used + 1, pending)
    return None, replace(state, alarm_pending=pending)


def effective_at(policy: InvocationPolicy, invoked_h: float) -> float:
    """When an action accepted at ``invoked_h`` is applied."""
    return invoked_h + policy.latency_h
