"""One episode: a scenario, a noise seed and a configuration, run to the horizon.

The seed fixes the measurement-noise realization only (the process disturbances use the
kernel's default generator seed), so every configuration run on (scenario, seed) sees
identical conditions. Endpoints (paper, "Endpoints"): primary S = no trip and no ordered
shutdown; secondary: trip reason and time, constraint-violation integrals, operating
cost, off-specification production, steady grade offset.
"""

from __future__ import annotations

import time
from enum import Enum
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H, IdvEvent, IdvSchedule
from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator, ScanRecord, SetpointChange
from tep_casadi.regulatory.controller import BASELINE, REFERENCE, Configuration

from scenarios.model import Scenario

GRADE_WINDOW_H = 8.0  # the steady grade offset is judged over the last 8 h
OFF_SPEC_MOL_PCT = 2.0  # product more than 2 mol% G from the commanded grade is off-spec
TRAJECTORY_EVERY_STEPS = 200  # decimation of recorded trajectories: 0.1 h

# Operating limits of Downs and Vogel (1993) Table 5 ("normal operating limits"), whose
# excursions are integrated: (true output or level, low, high).
OPERATING_LIMITS = {
    "reactor_pressure": (None, 2895.0),
    "reactor_level": (50.0, 100.0),
    "reactor_temperature": (None, 150.0),
    "separator_level": (30.0, 100.0),
    "stripper_level": (30.0, 100.0),
}


class Config(str, Enum):
    """Configurations that need no language model."""

    BASELINE = "baseline"
    REFERENCE = "reference"
    # the scripted supervisor over the baseline: full validator, shadow from the EKF estimate
    SCRIPTED = "scripted"
    SCRIPTED_NO_SHADOW = "scripted-no-shadow"  # ablation: static checks only
    SCRIPTED_NO_VALIDATOR = "scripted-no-validator"  # ablation: no validator
    # the same with every shadow started from the true state (the cost of estimation error)
    SCRIPTED_ORACLE = "scripted-oracle"
    SCRIPTED_ORACLE_NO_SHADOW = "scripted-oracle-no-shadow"
    SCRIPTED_ORACLE_NO_VALIDATOR = "scripted-oracle-no-validator"

    @property
    def label(self) -> str:
        return self.value

    @property
    def operating_target(self) -> bool:
        """The scripted supervisor's summary always reports operating-target deviations."""
        return True

    @property
    def regulatory(self) -> Configuration:
        return REFERENCE if self is Config.REFERENCE else BASELINE

    @property
    def supervised(self) -> bool:
        return self.value.startswith("scripted")

    @property
    def shadow_start(self) -> str:
        """The asm.episode shadow start of a supervised configuration."""
        return "oracle" if self.value.startswith("scripted-oracle") else "ekf"

    @property
    def validator_mode(self) -> str:
        """The asm.validator mode name of a supervised configuration."""
        for mode in ("no-shadow", "no-validator"):
            if self.value.endswith(mode):
                return mode
        return "full"


class EpisodeResult(BaseModel):
    """One line of episodes.jsonl (serialize with ``to_json``: the class key is "class")."""

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)
    scenario: str
    scenario_class: str = Field(alias="class")
    seed: int
    config: str
    success: bool
    trip: bool
    trip_reason: str | None
    time_to_trip_h: float | None
    shutdown_ordered: bool
    hours_simulated: float
    peak_reactor_pressure_kpa: float
    constraint_violation: dict[str, float]  # integral of the excursion beyond each limit, unit x h
    operating_cost_usd: float
    mean_operating_cost_usd_per_h: float
    off_spec_product_kmol: float
    grade_offset_mol_pct: float | None
    commanded_pct_g: float
    # wall time is not part of the record (a replayed campaign is byte-identical); campaigns
    # keep it in wall_times.json
    wall_s: float | None = Field(default=None, exclude=True)
    # supervised configurations only (scoring, paper "Diagnosis and its scoring")
    invocations: int = 0
    accepted_actions: int = 0
    rejected_actions: int = 0
    final_diagnosis: str | None = None
    final_diagnosis_correct: bool | None = None
    any_diagnosis_correct: bool | None = None
    supervisor_faults: int = 0  # invocations where the supervisor could not decide and the layer held
    # model configurations only: usage and cost from the responses (deterministic on replay)
    model_calls: int | None = None
    model_input_tokens: int | None = None
    model_output_tokens: int | None = None
    model_cost_usd: float | None = None  # from the price table
    provider_cost_usd: float | None = None  # as the provider reported it, where it does

    def to_json(self) -> str:
        return self.model_dump_json(by_alias=True)


def _true(rec: ScanRecord, name: str) -> np.ndarray:
    return rec.true[:, tags.TRUE_OUTPUTS.index(name)]


def _levels(rec: ScanRecord) -> dict[str, np.ndarray]:
    return {
        "reactor_pressure": _true(rec, "reactor_pressure_true"),
        "reactor_temperature": _true(rec, "reactor_temperature_true"),
        "reactor_level": k.reactor_level_pct(_true(rec, "reactor_liquid_volume")),
        "separator_level": k.separator_level_pct(_true(rec, "separator_liquid_volume")),
        "stripper_level": k.stripper_level_pct(_true(rec, "stripper_liquid_volume")),
    }


def commanded_pct_g(scenario: Scenario, times_h: np.ndarray) -> np.ndarray:
    """The %G set-point in force at each time."""
    g = np.full(times_h.shape, tags.SETPOINTS["pct_g"].base_value)
    for sp in sorted(scenario.setpoints, key=lambda s: s.time_h):
        if sp.name == "pct_g":
            g[times_h >= sp.time_h] = sp.value
    return g


def endpoints(scenario: Scenario, rec: ScanRecord, horizon_h: float) -> dict:
    """Secondary endpoints of a recorded episode."""
    t = rec.steps * STEP_H
    values = _levels(rec)
    violation = {}
    for name, (lo, hi) in OPERATING_LIMITS.items():
        v = values[name]
        if hi is not None:
            violation[f"{name}_above_{hi:g}"] = float(np.sum(np.maximum(v - hi, 0.0)) * STEP_H)
        if lo is not None:
            violation[f"{name}_below_{lo:g}"] = float(np.sum(np.maximum(lo - v, 0.0)) * STEP_H)
    cost = _true(rec, "operating_cost_per_hour")
    product = _true(rec, "product_rate_g") + _true(rec, "product_rate_h") + _true(rec, "product_rate_f")
    target = commanded_pct_g(scenario, t)
    off = np.abs(_true(rec, "product_g_true") - target) > OFF_SPEC_MOL_PCT
    tripped = rec.steps.size and rec.steps[-1] * STEP_H < horizon_h - 1e-9
    window = t > horizon_h - GRADE_WINDOW_H
    offset = None
    if not tripped and window.any():
        g = rec.y[window, tags.XMEAS.index("product_g")]
        offset = float(abs(g.mean() - target[-1]))
    return {
        "peak_reactor_pressure_kpa": float(values["reactor_pressure"].max()) if t.size else float("nan"),
        "constraint_violation": violation,
        "operating_cost_usd": float(cost.sum() * STEP_H),
        "mean_operating_cost_usd_per_h": float(cost.mean()) if t.size else float("nan"),
        "off_spec_product_kmol": float(product[off].sum() * STEP_H),
        "grade_offset_mol_pct": offset,
        "commanded_pct_g": float(target[-1]) if t.size else tags.SETPOINTS["pct_g"].base_value,
    }


def simulator_for(scenario: Scenario, seed: int, config: Config, horizon_h: float) -> ClosedLoopSimulator:
    schedule = IdvSchedule(tuple(IdvEvent(d.channel, d.magnitude, d.onset_h) for d in scenario.disturbances))
    sim = ClosedLoopSimulator(schedule, horizon_h=horizon_h, configuration=config.regulatory, noise_seed=float(seed))
    sim.set_setpoint("production_rate", scenario.production_rate)
    return sim


def changes_for(scenario: Scenario) -> tuple[SetpointChange, ...]:
    return tuple(SetpointChange(s.name, s.value, s.time_h) for s in scenario.setpoints)


def run_episode(scenario: Scenario, seed: int, config: Config, horizon_h: float = 48.0,
                trajectory_path: Path | None = None) -> EpisodeResult:
    """Run one episode; optionally save its decimated trajectory (every tag) as .npz."""
    if config.supervised:
        raise ValueError(f"{config.value} is supervised: run it with asm.episode.run_supervised_episode")
    t0 = time.perf_counter()
    sim = simulator_for(scenario, seed, config, horizon_h)
    rec = sim.run(int(round(horizon_h / (20 * STEP_H))), changes_for(scenario))
    state = sim.state
    trip = state.trip_step is not None
    if trajectory_path is not None:
        save_trajectory(trajectory_path, rec)
    return EpisodeResult(
        scenario=scenario.id, scenario_class=scenario.scenario_class.value, seed=seed, config=config.value,
        success=not trip, trip=trip, trip_reason=state.trip.reason,
        time_to_trip_h=round(state.trip_step * STEP_H, 6) if trip else None, shutdown_ordered=False,
        hours_simulated=round(state.time_h, 6), wall_s=round(time.perf_counter() - t0, 4),
        **endpoints(scenario, rec, horizon_h),
    )


def save_trajectory(path: Path, rec: ScanRecord) -> None:
    """Decimated trajectory of every tag (XMEAS, XMV, true outputs), written atomically."""
    keep = (rec.steps % TRAJECTORY_EVERY_STEPS == 0) | (rec.steps == rec.steps[-1])
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{id(rec)}.tmp.npz")
    np.savez_compressed(
        tmp, time_h=rec.steps[keep] * STEP_H, xmeas=rec.y[keep], xmv=rec.xmv[keep], true=rec.true[keep],
        xmeas_names=np.array(tags.XMEAS.names), xmv_names=np.array(tags.XMV.names),
        true_names=np.array(tags.TRUE_OUTPUTS.names),
    )
    tmp.replace(path)
