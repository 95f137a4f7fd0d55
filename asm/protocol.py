"""The supervisor protocol: what the ASM loop hands a supervisor and what it takes back.

Anything with a ``propose(request) -> reply`` method is a supervisor: the scripted rule
table, a language model behind a provider SDK, a client of the MCP server, a policy
written by a user (``docs/examples/my_supervisor.py``). A supervisor sees the summary,
may ask the what-if simulator, and answers with proposal JSON; it never sees the plant.

Also here: where the validator's shadow starts (``ShadowStart``) and the record of one
start (``ShadowContext``), logged so that a proposal can be re-checked offline.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Callable, Protocol, Sequence

import numpy as np

from asm.interface import Reason
from asm.summary import Summary
from asm.transcript import Transcript
from asm.validator import ValidatorState
from estimation.whatif import KERNEL_STEP_S, Outcome, predict, roll_out_batch
from tep_casadi.faults import HeldFault, HeldFaults
from tep_casadi.plant import Trip
from tep_casadi.regulatory.actions import Action
from tep_casadi.regulatory.setpoints import SetpointChange
from tep_casadi.simulator import PlantState


class ShadowStart(str, Enum):
    """Where the validator's shadow (and the summary's held projection) starts."""

    EKF = "ekf"  # from the EKF estimate, its inferred disturbances held (the default)
    ORACLE = "oracle"  # from the true plant state, its current disturbance signals held (the benchmark's oracle)
    # from the EKF estimate with fault isolation (estimation.fdi): the isolated instrument and
    # valve faults taken out of the filter and held by the shadow as they stand
    FDI = "fdi"


@dataclass(frozen=True)
class Request:
    """One call of the supervisor: the summary, the what-if simulator (the shadow the
    validator uses, from the same start), and on a revision the rejection reasons and the
    supervisor's own previous reply (a language model continues its conversation)."""

    summary: Summary
    time_h: float
    what_if: Callable[[Action | None], Outcome]
    rejected: tuple[Reason, ...] = ()
    previous: "Reply | None" = None
    # the what-if for many actions in one batched call (a model-based supervisor's search);
    # the same shadow as ``what_if``, never consulted by the validator
    what_if_many: Callable[[Sequence[Action | None]], list[Outcome]] | None = None
    # the transmitters the shadow holds faulty (its start's held sensor faults: the
    # estimate's isolated ones; the true ones for the oracle's start): the loops whose
    # substitution the shadow can tell from holding. Empty where it doubts none.
    doubted: tuple[str, ...] = ()


@dataclass(frozen=True)
class Reply:
    """Proposal JSON text, or a fault (the layer holds and records it); the transcript of
    what the supervisor did; its opaque conversation state for a revision."""

    text: str
    fault: Reason | None = None
    transcript: Transcript | None = None
    state: object = None


class Supervisor(Protocol):
    """Anything that answers a request with a reply."""

    def propose(self, request: Request) -> Reply: ...


@dataclass(frozen=True)
class ShadowContext:
    """What the validator's shadow started from at one invocation, logged so that a
    proposal can be re-checked offline under other validator settings (the
    validator-sensitivity study): the start state, the controller, the set-points, the held
    disturbances, the validator's state, the active protections, the time, and the layer's
    standing commitments (the staged procedure stages not yet applied), which the
    trajectory validator schedules in every rollout."""

    start: PlantState
    controller: np.ndarray
    setpoints: np.ndarray
    w_held: np.ndarray | None
    validator: ValidatorState
    active: dict[str, bool]
    time_h: float
    step_s: float = KERNEL_STEP_S  # the shadow's RK4 step
    faults: HeldFaults = HeldFaults()  # instrument and valve faults the shadow holds (the oracle's)
    commitments: tuple[SetpointChange, ...] = ()  # staged procedure stages not yet applied, absolute time

    def as_dict(self) -> dict:
        st = self.start
        return {"time_h": self.time_h, "step": st.step, "x": st.x.tolist(), "vcv": st.vcv.tolist(),
                "an_held": st.an_held.tolist(), "an_sample": st.an_sample.tolist(), "y": st.y.tolist(),
                "true": st.true.tolist(), "controller": self.controller.tolist(), "setpoints": self.setpoints.tolist(),
                "w_held": None if self.w_held is None else np.asarray(self.w_held).tolist(),
                "validator": {"last_move_h": dict(self.validator.last_move_h), "accepted": self.validator.accepted,
                              # the instrument actions' state only once one was taken: a log reads as before
                              **({"substituted": list(self.validator.substituted),
                                  "last_substitution_h": dict(self.validator.last_substitution_h)}
                                 if self.validator.last_substitution_h else {})},
                "active": {k: bool(v) for k, v in self.active.items()},
                # the step only when it is not the kernel's: a log at 1.8 s reads as before
                **({} if self.step_s == KERNEL_STEP_S else {"step_s": self.step_s}),
                # held faults only when there are any: a log without them reads as before
                **({"faults": [f.as_dict() for f in self.faults.faults]} if self.faults else {}),
                # commitments only when there are any: a log without them reads as before
                **({"commitments": [{"name": c.name, "value": c.value, "time_h": c.time_h} for c in self.commitments]}
                   if self.commitments else {})}

    @classmethod
    def from_dict(cls, d: dict) -> "ShadowContext":
        arr = lambda k: np.array(d[k], float)  # noqa: E731
        start = PlantState(step=int(d["step"]), x=arr("x"), vcv=arr("vcv"), an_held=arr("an_held"),
                           an_sample=arr("an_sample"), trip=Trip.NONE, trip_step=None, y=arr("y"), true=arr("true"))
        v = d["validator"]
        return cls(start, arr("controller"), arr("setpoints"), None if d["w_held"] is None else arr("w_held"),
                   ValidatorState(dict(v["last_move_h"]), int(v["accepted"]), tuple(v.get("substituted", ())),
                                  dict(v.get("last_substitution_h", {}))), dict(d["active"]), float(d["time_h"]),
                   float(d.get("step_s", KERNEL_STEP_S)),  # logs before the step was a setting: 1.8 s
                   HeldFaults(tuple(HeldFault.from_dict(f) for f in d.get("faults", ()))),
                   tuple(SetpointChange(c["name"], float(c["value"]), float(c["time_h"]))
                         for c in d.get("commitments", ())))  # logs before commitments were kept: none

    def _scheduled(self, with_commitments: bool) -> tuple[SetpointChange, ...]:
        return self.commitments if with_commitments else ()

    def predictor(self, horizon_h: float, with_commitments: bool = False) -> Callable[[Action | None], Outcome]:
        """The shadow from this start over ``horizon_h``; ``with_commitments``: the
        standing commitments due in every rollout (the trajectory validator's shadow)."""
        scheduled = self._scheduled(with_commitments)
        return lambda action: predict(self.start, self.controller, self.setpoints, action, horizon_h, self.w_held,
                                      self.step_s, self.faults, scheduled, self.validator.substituted)

    def batch_predictor(self, horizon_h: float,
                        with_commitments: bool = False) -> Callable[[Sequence[Action | None]], list[Outcome]]:
        """The same shadow for many actions in one batched call (``roll_out_batch``: bit
        for bit what ``predictor`` gives each alone)."""
        scheduled = self._scheduled(with_commitments)
        return lambda actions: roll_out_batch(self.start, self.controller, self.setpoints, list(actions), horizon_h,
                                              self.w_held, self.step_s, self.faults, scheduled,
                                              self.validator.substituted)
