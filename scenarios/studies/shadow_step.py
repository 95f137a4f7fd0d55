"""The shadow's integration step, measured: ``tep-asm study shadow-step``.

The shadow is a model of the plant, so its RK4 step is a setting, not a fact of the
plant (which keeps the kernel's 1.8 s). This study rolls the held shadow out from every
start a supervised campaign logged (the validator's and the summary's starts) for the
horizon, at 1.8 s and at the coarser steps, and reports the prediction error of the
constrained variables against the 1.8-s rollout at every scan end: reactor pressure
(kPa), reactor temperature (degC), reactor, separator and stripper levels (%), RMS and
worst case over all starts, how often the two disagree on whether (and when) the
shadow trips, and what a rollout costs at each step.

The rule (docs/estimation.md, "The shadow's step"): a coarser step becomes the default
only if its RMS pressure error stays under 1 kPa, a small fraction of the validator's
50-kPa pressure floor.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from asm.protocol import ShadowContext
from estimation.whatif import KERNEL_STEP_S, shadow_loop
from scenarios.model import CampaignError
from scenarios.report.load import Campaign
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H
from tep_casadi.files import atomic_write
from tep_casadi.regulatory.closed_loop import SCAN_H, STEPS_PER_SCAN

VARIABLES = (("reactor_pressure", "kPa"), ("reactor_temperature", "degC"), ("reactor_level", "%"),
             ("separator_level", "%"), ("stripper_level", "%"))
PRESSURE_RULE_KPA = 1.0  # the bound on the RMS pressure error of a default shadow step


@dataclass(frozen=True)
class StepError:
    """One coarser step against the 1.8-s rollout, over every start."""

    step_s: float
    rms: dict[str, float]  # per variable, over every start and every scan end
    worst: dict[str, float]  # largest absolute error anywhere
    trip_disagreements: int  # starts where one rollout trips inside the horizon and the other does not
    worst_trip_shift_h: float | None  # largest difference in time to trip where both trip
    rollout_ms: float  # median wall time of one held rollout over the horizon
    meets_pressure_rule: bool


@dataclass(frozen=True)
class ShadowStepStudy:
    campaign: str
    config: str
    horizon_h: float
    starts: int
    reference_rollout_ms: float
    steps: tuple[StepError, ...]

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)


def _rollout(ctx: ShadowContext, horizon_h: float, stride: int) -> tuple[np.ndarray, np.ndarray, float | None, float]:
    """(scan-end kernel steps, the constrained variables there, time to trip, wall s)."""
    t0 = time.perf_counter()
    loop = shadow_loop(ctx.start, ctx.controller, ctx.setpoints, horizon_h, ctx.w_held, stride * KERNEL_STEP_S)
    rec = loop.run(int(round(horizon_h / SCAN_H)))
    wall = time.perf_counter() - t0
    ends = rec.steps % STEPS_PER_SCAN == 0
    cols = [tags.XMEAS.index(name) for name, _unit in VARIABLES]
    trip = None if loop.state.trip_step is None else (loop.state.trip_step - ctx.start.step) * STEP_H
    return rec.steps[ends], rec.y[ends][:, cols], trip, wall


def shadow_starts(campaign: Campaign) -> list[ShadowContext]:
    """Every shadow start ``campaign`` logged; refused before anything runs when there is none."""
    contexts = [ShadowContext.from_dict(inv.shadow) for run in campaign.episodes for inv in run.invocations
                if inv.shadow is not None]
    if not contexts:
        raise CampaignError(f"{campaign.path} logged no shadow starts: run a supervised campaign with the shadow on")
    return contexts


def shadow_step_study(campaign: Campaign, strides: tuple[int, ...] = (2, 4), horizon_h: float = 6.0,
                      limit: int | None = None) -> ShadowStepStudy:
    """Every logged start of ``campaign`` (at most ``limit``), held over ``horizon_h``."""
    contexts = shadow_starts(campaign)
    contexts = contexts[:limit] if limit else contexts
    sq = {m: np.zeros(len(VARIABLES)) for m in strides}
    worst = {m: np.zeros(len(VARIABLES)) for m in strides}
    count = {m: 0 for m in strides}
    disagree = {m: 0 for m in strides}
    shift: dict[int, float | None] = {m: None for m in strides}
    walls: dict[int, list[float]] = {m: [] for m in (1, *strides)}
    for ctx in contexts:
        ref_steps, ref, ref_trip, wall = _rollout(ctx, horizon_h, 1)
        walls[1].append(wall)
        for m in strides:
            steps, y, trip, wall = _rollout(ctx, horizon_h, m)
            walls[m].append(wall)
            n = min(len(steps), len(ref_steps))  # compare while both run (to the first trip)
            assert np.array_equal(steps[:n], ref_steps[:n])
            err = y[:n] - ref[:n]
            sq[m] += (err ** 2).sum(axis=0)
            worst[m] = np.maximum(worst[m], np.abs(err).max(axis=0, initial=0.0))
            count[m] += n
            if (trip is None) != (ref_trip is None):
                disagree[m] += 1
            elif trip is not None:
                shift[m] = max(shift[m] or 0.0, abs(trip - ref_trip))
    names = [name for name, _unit in VARIABLES]
    steps_out = []
    for m in strides:
        rms = np.sqrt(sq[m] / max(count[m], 1))
        steps_out.append(StepError(
            step_s=round(m * STEP_H * 3600, 6), rms={n: float(f"{v:.4g}") for n, v in zip(names, rms)},
            worst={n: float(f"{v:.4g}") for n, v in zip(names, worst[m])}, trip_disagreements=disagree[m],
            worst_trip_shift_h=None if shift[m] is None else round(shift[m], 6),
            rollout_ms=round(float(np.median(walls[m])) * 1e3, 2),
            meets_pressure_rule=bool(rms[0] < PRESSURE_RULE_KPA)))
    return ShadowStepStudy(str(campaign.path), campaign.config, horizon_h, len(contexts),
                           round(float(np.median(walls[1])) * 1e3, 2), tuple(steps_out))


def shadow_step_markdown(study: ShadowStepStudy) -> str:
    units = dict(VARIABLES)
    head = "| step | " + " | ".join(f"{n} RMS / worst ({units[n]})" for n, _u in VARIABLES) + \
        " | trips disagree | worst trip shift (h) | rollout (ms) | RMS pressure < 1 kPa |"
    lines = [f"Shadow step against 1.8 s: {study.starts} logged starts of {study.campaign} ({study.config}), "
             f"held {study.horizon_h:g} h; one 1.8-s rollout {study.reference_rollout_ms:g} ms (median).", "",
             head, "|" + " --- |" * (len(VARIABLES) + 5)]
    for s in study.steps:
        cells = [f"{s.rms[n]:.3g} / {s.worst[n]:.3g}" for n, _u in VARIABLES]
        shift = "-" if s.worst_trip_shift_h is None else f"{s.worst_trip_shift_h:g}"
        lines.append(f"| {s.step_s:g} s | " + " | ".join(cells) + f" | {s.trip_disagreements} | {shift} | "
                     f"{s.rollout_ms:g} | {'yes' if s.meets_pressure_rule else 'no'} |")
    return "\n".join(lines) + "\n"


def write_shadow_step(study: ShadowStepStudy, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "shadow_step.json", study.to_json())
    atomic_write(out / "shadow_step.md", shadow_step_markdown(study))


__all__ = ["ShadowStepStudy", "StepError", "shadow_step_study", "shadow_step_markdown", "write_shadow_step",
           "PRESSURE_RULE_KPA"]
