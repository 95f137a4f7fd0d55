"""One episode: a scenario, a noise seed and a configuration, run to the horizon.

The seed fixes the measurement-noise realization only (the process disturbances use the
kernel's default generator seed), so every configuration run on (scenario, seed) sees
identical conditions. Endpoints (paper, "Endpoints"): primary S = no trip and no ordered
shutdown; secondary: trip reason and time, constraint-violation integrals, operating
cost, off-specification production, steady grade offset.

This is the only code that reads the true plant's state: to score an episode against
the scenario's ground truth, and to start the oracle configurations' shadows from it.
A supervised episode runs the scenario-free ASM loop (``asm.loop``) on the plant built
here; supervised or not, one result builder scores it.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_serializer

from asm.interface import Diagnosis
from asm.invocation import InvocationPolicy
from asm.loop import AttemptEntry, EstimatedStart, IsolatingStart, LoopRun, LoopSession, ShadowSource
from asm.protocol import Reply, Request, ShadowStart, Supervisor
from asm.scripted import ScriptedSupervisor
from asm.search import SearchSupervisor
from asm.transcript import model_usage
from asm.validator import ValidatorSettings
from estimation.whatif import model_reading
from tep_casadi import constants as k
from tep_casadi import tags
from tep_casadi.disturbances import STEP_H, IdvEvent, IdvSchedule
from tep_casadi.faults import HeldFaults
from tep_casadi.files import atomic_savez, atomic_write
from tep_casadi.regulatory.closed_loop import SCAN_H, ClosedLoopSimulator, ScanRecord
from tep_casadi.regulatory.controller import Configuration
from tep_casadi.regulatory.loops import PRODUCTION_INDEX_PER_M3H
from tep_casadi.simulator import PlantState

from scenarios.configs import Config, ModelOptions, Supervision
from scenarios.model import CampaignError, Endpoint, Scenario

GRADE_WINDOW_H = 8.0  # the steady grade offset is judged over the last 8 h
OFF_SPEC_MOL_PCT = 2.0  # product more than 2 mol% G from the commanded grade is off-spec
# a grade tracked: its 8-h mean within 1 mol% of the commanded %G (the analyzer's noise is
# 0.5 mol% a sample, a regulated grade wanders +-0.9 mol% in hourly means; docs/benchmark.md)
GRADE_TRACK_MOL_PCT = 1.0
TRAJECTORY_EVERY_STEPS = 200  # decimation of recorded trajectories: 0.1 h
# Restoration (second suite): the production index (Ricker's Fp, 100 at 23 m3/h) averaged
# over the last hour within 5 % of the commanded rate's. Why 5 %: the index wanders about
# +-1 % hour to hour at the base case under the reference (its loop-8 trim), and Ricker's
# own production-rate runs settle within 2-3 % of a new target inside 8 h; 5 % separates
# "restored" from "still cut" (the smallest procedure cut is 25 %).
RESTORE_BAND = 0.05
RESTORE_WINDOW_H = 1.0
LATER_RESULT_FIELDS = ("endpoint_met", "restored", "final_production_index", "lost_production_m3")
GRADE_RESULT_FIELDS = ("true_grade_offset_mol_pct",)  # a grade-endpoint line's, beside the above

# Operating limits of Downs and Vogel (1993) Table 5 ("normal operating limits"), whose
# excursions are integrated: (true output or level, low, high).
OPERATING_LIMITS = {
    "reactor_pressure": (None, 2895.0),
    "reactor_level": (50.0, 100.0),
    "reactor_temperature": (None, 150.0),
    "separator_level": (30.0, 100.0),
    "stripper_level": (30.0, 100.0),
}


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
    # second-suite scenarios only (an endpoint): written only when set, so a first-suite
    # line is what it always was
    endpoint_met: bool | None = None
    restored: bool | None = None  # production index back within its band at the end
    final_production_index: float | None = None  # mean over the last hour
    lost_production_m3: float | None = None  # product short of the commanded rate, a trip's remainder included
    # grade-endpoint scenarios only: |mean true product G - commanded| over the last 8 h
    true_grade_offset_mol_pct: float | None = None
    # an episode the operator's estimator failed in: what it raised; the episode ended there
    # and is not a success. Written only when set, so every other line is what it always was
    estimator_failure: str | None = None

    @model_serializer(mode="wrap")
    def _drop_unset_later_fields(self, handler):
        doc = handler(self)
        for key in LATER_RESULT_FIELDS + GRADE_RESULT_FIELDS + ("estimator_failure",):
            if doc.get(key) is None:
                doc.pop(key, None)
        return doc

    def to_json(self) -> str:
        return self.model_dump_json(by_alias=True)


def met(e: EpisodeResult) -> bool:
    """The binary endpoint: a scenario's own where it has one (restoration and grade
    included), else in constraint."""
    return e.success if e.endpoint_met is None else e.endpoint_met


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


def production_endpoints(scenario: Scenario, rec: ScanRecord, horizon_h: float, in_constraint: bool) -> dict:
    """The second suite's production endpoints: the production index at the end against
    its target, the product lost against the commanded rate, and the endpoint itself."""
    target = PRODUCTION_INDEX_PER_M3H * scenario.production_rate
    fp = rec.diagnostics[:, tags.CONTROLLER_DIAGNOSTICS.index("production_index")]
    t = rec.scan_steps * STEP_H
    short = np.maximum(target - fp, 0.0) / PRODUCTION_INDEX_PER_M3H  # m3/h short at each scan
    lost = float(short.sum() * SCAN_H) + scenario.production_rate * max(horizon_h - rec.scan_steps.size * SCAN_H, 0.0)
    last = fp[t >= horizon_h - RESTORE_WINDOW_H - 1e-9]
    final = float(last.mean()) if in_constraint and last.size else None
    restored = final is not None and abs(final - target) <= RESTORE_BAND * target
    grade = {}
    if scenario.endpoint is Endpoint.GRADE:
        offset = true_grade_offset(scenario, rec, horizon_h) if in_constraint else None
        grade = {"true_grade_offset_mol_pct": None if offset is None else round(offset, 6)}
        met = offset is not None and offset <= GRADE_TRACK_MOL_PCT
    else:
        met = in_constraint and (restored or scenario.endpoint is Endpoint.IN_CONSTRAINT)
    return {"endpoint_met": met, "restored": restored, "final_production_index": final,
            "lost_production_m3": round(lost, 6), **grade}


def true_grade_offset(scenario: Scenario, rec: ScanRecord, horizon_h: float) -> float | None:
    """The product's true G content against the commanded grade, averaged over the last
    ``GRADE_WINDOW_H`` (None when the record does not reach into that window). The grade
    endpoint reads the plant: a biased or frozen analyzer holds its own reading on target
    while the product leaves the grade, and that is what the endpoint must see."""
    t = rec.steps * STEP_H
    window = t > horizon_h - GRADE_WINDOW_H
    if not window.any():
        return None
    target = commanded_pct_g(scenario, t[window])
    return float(abs(np.mean(_true(rec, "product_g_true")[window] - target)))


def simulator_for(scenario: Scenario, seed: int, regulatory: Configuration, horizon_h: float,
                  fault_held: dict[int, float] | None = None) -> ClosedLoopSimulator:
    """The true plant of (scenario, seed) under ``regulatory``, production rate commanded
    (``fault_held``: what its fault layer already holds, for a plant resumed mid-episode)."""
    schedule = IdvSchedule(tuple(IdvEvent(d.channel, d.magnitude, d.onset_h) for d in scenario.disturbances))
    sim = ClosedLoopSimulator(schedule, horizon_h=horizon_h, configuration=regulatory, noise_seed=float(seed),
                              faults=scenario.fault_schedule(), fault_held=fault_held)
    sim.set_setpoint("production_rate", scenario.production_rate)
    return sim


class TrueStart:
    """The oracle's shadow start: the true plant's state and its current disturbance
    signals, read here in the benchmark (the ASM layer never sees them otherwise)."""

    def __init__(self, sim: ClosedLoopSimulator) -> None:
        self._sim = sim
        self._state = sim.state

    def observe(self, rec: ScanRecord) -> None:
        # the loop may run many scans in one call: the state is the recorded scan's end
        self._state = rec.ends[-1].plant if rec.ends else self._sim.state

    def snapshot(self) -> Callable[[], PlantState]:
        state = self._state
        return lambda: state

    def held_disturbances(self) -> np.ndarray:
        return self._sim.plant.disturbances.signals(np.array([self._state.step]))[0, 0]

    def held_faults(self) -> HeldFaults:
        """The I/O faults in force now, as they stand (part of the true plant's state)."""
        return self._sim.faults.held_at(self._state.time_h, self._sim.held_values)

    def instrument_health(self) -> tuple:
        """The oracle isolates nothing: its summary is the operator's, only its shadow starts true."""
        return ()

    def inferred(self, tag: str) -> float:
        """The true variable, noise aside: a substituted loop on the oracle reads the truth."""
        return model_reading(self._state.x, self.held_disturbances(), tag)


class EstimatorFailure(Exception):
    """The operator's estimator (the episode's shadow source) raised: the episode ends there."""


class Guarded:
    """A shadow source passed through, every call of it guarded: whatever the estimator
    raises (OSQP's projection refusing a reading far outside its model, a singular
    update) becomes ``EstimatorFailure``, which ends the episode as its recorded failure
    instead of ending the campaign. It keeps the scans it observed, the episode's record
    up to the failure. The numbers are the inner source's, untouched."""

    def __init__(self, inner: ShadowSource) -> None:
        self.inner = inner
        self.observed: list[ScanRecord] = []

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    @staticmethod
    def _call(fn, *args):
        try:
            return fn(*args)
        except Exception as exc:
            what = (str(exc).splitlines() or [""])[0][:200]
            raise EstimatorFailure(f"{type(exc).__name__}: {what}" if what else type(exc).__name__) from exc

    def observe(self, rec: ScanRecord) -> None:
        self.observed.append(rec)
        self._call(self.inner.observe, rec)

    def snapshot(self) -> Callable[[], PlantState]:
        start = self._call(self.inner.snapshot)
        return lambda: self._call(start)

    def held_disturbances(self):
        return self._call(self.inner.held_disturbances)

    def held_faults(self) -> HeldFaults:
        return self._call(self.inner.held_faults)

    def instrument_health(self) -> tuple:
        return self._call(self.inner.instrument_health)

    def inferred(self, tag: str) -> float:
        return self._call(self.inner.inferred, tag)


@dataclass(frozen=True)
class Failure:
    """How an episode the estimator failed in ended: what it raised, where, and the
    invocations the supervisor had been asked by then."""

    what: str
    invocations: int


def _source(start: ShadowStart, sim: ClosedLoopSimulator, bias_tags: tuple[str, ...] = ()) -> ShadowSource:
    if start is ShadowStart.FDI:
        return IsolatingStart(sim)
    return EstimatedStart(sim, bias_tags) if start is ShadowStart.EKF else TrueStart(sim)


def supervisor_for(config: Config, scenario: Scenario, seed: int, model: ModelOptions | None = None) -> Supervisor:
    """The supervisor a supervised configuration runs; a model configuration's is bound to
    its response cache and to the episode (for naming a cache miss)."""
    if config.supervision is Supervision.SCRIPTED:
        return ScriptedSupervisor(scenario.interface)
    if config.supervision is Supervision.SEARCH:
        return SearchSupervisor(scenario.interface)
    if config.supervision is Supervision.MODEL:
        from asm.llm.supervisor import LLMSupervisor  # the provider SDKs load only for model configurations
        from asm.prompt import system_prompt

        opts = model or ModelOptions()
        # Part B describes the summary's instrument_health field where the estimate isolates faults
        prompt = system_prompt(config.regulatory.configuration, config.shadow_start is ShadowStart.FDI, scenario.interface)
        return LLMSupervisor(config.model, opts.cache_dir, opts.cache_mode(), opts.replicate,
                             f"{scenario.id}_seed{seed}", prompt=prompt, action_set=scenario.interface)
    raise CampaignError(f"configuration {config.name} has no supervisor")


def _result(scenario: Scenario, seed: int, config: Config, sim: ClosedLoopSimulator, rec: ScanRecord,
            horizon_h: float, t0: float, run: LoopRun | None = None, failure: "Failure | None" = None) -> EpisodeResult:
    """The one result builder: endpoints from the true record, and for a supervised run
    the scoring of its diagnoses against the scenario's ground truth. ``failure``: the
    estimator failed and the episode ended at the end of ``rec`` (the plant may have run
    on past it within its last stretch; that part is not the episode's)."""
    state = sim.state
    end_step = int(rec.steps[-1]) if failure is not None and rec.steps.size else None
    trip = state.trip_step is not None and (end_step is None or state.trip_step <= end_step)
    shutdown = run is not None and run.shutdown_ordered
    scoring = {}
    if run is not None:
        truth_tags = set(scenario.diagnosis)
        final = run.diagnoses[-1] if run.diagnoses else Diagnosis.NONE
        usage = model_usage(run.transcripts)
        scoring = dict(
            invocations=len(run.log) if failure is None else failure.invocations, accepted_actions=run.accepted_actions, rejected_actions=run.rejected_actions,
            final_diagnosis=final.value, final_diagnosis_correct=final in truth_tags,
            any_diagnosis_correct=(any(d in truth_tags for d in run.diagnoses)
                                   or (not run.diagnoses and final in truth_tags)),
            supervisor_faults=run.supervisor_faults, **({} if usage is None else usage.as_fields()))
    ok = not trip and not shutdown and failure is None
    later = {} if scenario.endpoint is None else production_endpoints(scenario, rec, horizon_h, ok)
    hours = state.time_h if end_step is None else end_step * STEP_H
    return EpisodeResult(
        scenario=scenario.id, scenario_class=scenario.scenario_class.value, seed=seed, config=config.label,
        success=ok, trip=trip, trip_reason=state.trip.reason if failure is None or trip else None,
        time_to_trip_h=round(state.trip_step * STEP_H, 6) if trip else None, shutdown_ordered=shutdown,
        hours_simulated=round(hours, 6), wall_s=round(time.perf_counter() - t0, 4),
        **scoring, **endpoints(scenario, rec, horizon_h), **later,
        **({} if failure is None else {"estimator_failure": failure.what}),
    )


def run_episode(scenario: Scenario, seed: int, config: Config, horizon_h: float = 48.0,
                trajectory_path: Path | None = None, log_path: Path | None = None,
                model: ModelOptions | None = None) -> EpisodeResult:
    """Run one episode of any configuration; optionally save its decimated trajectory
    (every tag, .npz) and, when supervised, its invocation log (.log.jsonl)."""
    if config.supervised:
        return run_supervised_episode(scenario, seed, config, horizon_h, supervisor_for(config, scenario, seed, model),
                                      log_path=log_path, trajectory_path=trajectory_path)
    t0 = time.perf_counter()
    sim = simulator_for(scenario, seed, config.regulatory.configuration, horizon_h)
    rec = sim.run(int(round(horizon_h / SCAN_H)), scenario.setpoints)
    if trajectory_path is not None:
        save_trajectory(trajectory_path, rec)
    return _result(scenario, seed, config, sim, rec, horizon_h, t0)


def run_supervised_episode(scenario: Scenario, seed: int, config: Config, horizon_h: float = 48.0,
                           supervisor: Supervisor | None = None, settings: ValidatorSettings | None = None,
                           policy: InvocationPolicy = InvocationPolicy(), log_path: Path | None = None,
                           trajectory_path: Path | None = None, start: ShadowStart | None = None) -> EpisodeResult:
    """One episode under the baseline regulatory layer with the ASM layer on top
    (``supervisor``: the configuration's own by default; ``start`` overrides where the
    shadow starts)."""
    return supervised_run(scenario, seed, config, horizon_h, supervisor, settings, policy, log_path, trajectory_path,
                          start)[0]


def supervised_run(scenario: Scenario, seed: int, config: Config, horizon_h: float = 48.0,
                   supervisor: Supervisor | None = None, settings: ValidatorSettings | None = None,
                   policy: InvocationPolicy = InvocationPolicy(), log_path: Path | None = None,
                   trajectory_path: Path | None = None, start: ShadowStart | None = None,
                   watch: Callable[[ShadowSource, ClosedLoopSimulator], ShadowSource] | None = None,
                   ) -> tuple[EpisodeResult, LoopRun]:
    """``run_supervised_episode`` with the loop's own record; ``watch`` wraps the shadow
    source (the benchmark's ground truth reads the true plant at each invocation there)."""
    session = EpisodeSession(scenario, seed, config, horizon_h, settings, policy, start, watch)
    supervisor = supervisor or supervisor_for(config, scenario, seed)
    while session.request is not None:
        session.answer(supervisor.propose(session.request))
    return session.finish(log_path, trajectory_path)


class EpisodeSession:
    """One supervised episode whose supervisor is driven from outside, one call at a time
    (the MCP server, the Gymnasium environment): ``request`` is what the supervisor is
    asked (None once the episode has ended), ``answer`` gives the layer its reply and
    returns the validator's record, ``finish`` scores the episode. ``supervised_run``
    drives the same session with an in-process supervisor, so an outside client's episode
    line equals the one the same policy gives in process."""

    def __init__(self, scenario: Scenario, seed: int, config: Config, horizon_h: float = 48.0,
                 settings: ValidatorSettings | None = None, policy: InvocationPolicy = InvocationPolicy(),
                 start: ShadowStart | None = None,
                 watch: Callable[[ShadowSource, ClosedLoopSimulator], ShadowSource] | None = None) -> None:
        if not config.supervised:
            raise CampaignError(f"configuration {config.name} has no supervisor: run it with run_episode")
        self.scenario, self.seed, self.config, self.horizon_h = scenario, seed, config, horizon_h
        self.policy = policy
        self.sim = simulator_for(scenario, seed, config.regulatory.configuration, horizon_h)
        source = _source(start or config.shadow_start, self.sim, config.bias_tags)
        if watch is not None:
            source = watch(source, self.sim)
        self._source = Guarded(source)  # outermost: a watch's own estimators are guarded too
        self._t0 = time.perf_counter()
        self.failure: Failure | None = None
        self._answered: list[tuple[Reply, AttemptEntry]] = []
        self._invocations = 0
        self.loop: LoopSession | None = None
        try:
            self.loop = LoopSession(self.sim, scenario.setpoints, settings or ValidatorSettings(mode=config.validator),
                                    policy, self._source, int(round(horizon_h / SCAN_H)), config.operating_target,
                                    action_set=scenario.interface)
        except EstimatorFailure as exc:
            self._failed(exc)
        self._count()

    @property
    def request(self) -> Request | None:
        return None if self.failure is not None else self.loop.request

    def answer(self, reply: Reply) -> AttemptEntry:
        if self.request is None:
            raise RuntimeError("the episode has ended: there is no request to answer")
        try:
            entry = self.loop.answer(reply)
        except EstimatorFailure as exc:
            self._failed(exc)
            # the loop stopped inside this answer: its verdict is lost with it, so the
            # proposal is answered by the failure itself
            return {"proposal": reply.text, "accepted": False,
                    "reasons": [{"code": "estimator_failure", "field": "episode", "detail": self.failure.what}]}
        self._answered.append((reply, entry))
        self._count()
        return entry

    def _count(self) -> None:
        req = self.request
        if req is not None and req.previous is None:
            self._invocations += 1

    def _failed(self, exc: EstimatorFailure) -> None:
        rec = self._source.observed
        at = rec[-1].steps[-1] * STEP_H if rec and rec[-1].steps.size else self.sim.time_h
        self.failure = Failure(f"{exc} at {at:.3f} h", self._invocations)

    def _failed_run(self) -> LoopRun:
        """What the loop had run and logged when the estimator failed: every invocation it
        finished, the counts, the scans (before the first request, the scans observed)."""
        if self.loop is not None:
            return self.loop.so_far()
        return LoopRun(ScanRecord.concat(self._source.observed), (), (), 0, 0, False, 0, ())

    def finish(self, log_path: Path | None = None,
               trajectory_path: Path | None = None) -> tuple[EpisodeResult, LoopRun]:
        """The episode's result and the loop's record (the episode must have ended);
        optionally its trajectory and invocation log, written atomically. An episode the
        estimator failed in ends where it failed, its result saying so."""
        run = self.loop.run if self.failure is None else self._failed_run()
        if trajectory_path is not None:
            save_trajectory(trajectory_path, run.record)
        if log_path is not None:
            atomic_write(log_path, invocation_log(run))
        return _result(self.scenario, self.seed, self.config, self.sim, run.record, self.horizon_h, self._t0,
                       run, self.failure), run


def invocation_log(run: LoopRun) -> str:
    """The episode's ``.log.jsonl``: one line per invocation."""
    return "".join(json.dumps(e, separators=(",", ":")) + "\n" for e in run.log)


def decimated(rec: ScanRecord) -> dict[str, np.ndarray]:
    """The trajectory of every tag (XMEAS, XMV, true outputs) every 0.1 h and at the end."""
    keep = (rec.steps % TRAJECTORY_EVERY_STEPS == 0) | (rec.steps == rec.steps[-1])
    return {"time_h": rec.steps[keep] * STEP_H, "xmeas": rec.y[keep], "xmv": rec.xmv[keep], "true": rec.true[keep],
            "xmeas_names": np.array(tags.XMEAS.names), "xmv_names": np.array(tags.XMV.names),
            "true_names": np.array(tags.TRUE_OUTPUTS.names)}


def save_trajectory(path: Path, rec: ScanRecord) -> None:
    """The decimated trajectory, written atomically."""
    atomic_savez(path, **decimated(rec))
