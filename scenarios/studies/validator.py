"""The validator-sensitivity study: re-check a campaign's proposals offline under other
shadow horizons and pressure-margin floors.

Every invocation logs what the validator's shadow started from (asm.episode.ShadowContext),
so each proposal the shadow judged can be validated again, with the same validator state,
set-points and protections, under any (horizon, floor). A cell of the grid counts the
proposals checked, those vetoed, and the episodes whose course would change: an episode
changes when, at some invocation, the re-checked verdict differs from the recorded one.
That is where the course first departs; what would have followed is not simulated.

The re-check at the recorded settings must reproduce the log (``agreement``): that is the
study's own consistency check. At a fixed horizon a higher floor can only veto more (the
floor enters one rule, ``margin < floor and margin < holding's``, monotonically).
"""

from __future__ import annotations

import io
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from threadpoolctl import threadpool_limits

from asm.interface import Proposal, parse_proposal
from scenarios.report.load import Campaign, EpisodeRun
from scenarios.report.render import to_csv, to_markdown
from asm.validator import ValidatorMode, ValidatorSettings, validate
from asm.protocol import ShadowContext
from estimation.whatif import roll_out_horizons
from scenarios.campaign import worker_pool
from scenarios.configs import config
from scenarios.model import CampaignError
from tep_casadi.files import atomic_write
from tep_casadi import tags
from tep_casadi.regulatory.actions import ActivateAction, SetpointAction

# The actions validate() sends to the shadow (asm/validator.py: set-point changes and
# activations). A procedure gets the static checks only, so no horizon or floor can change
# its verdict: counting it would only dilute the veto rate.
SHADOWED = (SetpointAction, ActivateAction)
RECORDED = ValidatorSettings()  # what every campaign ran with (only the mode differs)
WORKERS = 2


@dataclass(frozen=True)
class StudyCell:
    horizon_h: float
    floor_kpa: float
    checked: int
    vetoed: int
    veto_rate: float | None  # None when nothing was checked
    episodes_changed: int
    changed_episodes: tuple[str, ...]


@dataclass(frozen=True)
class Disagreement:
    """A proposal whose re-check at the recorded settings differs from the log."""

    episode: str
    time_h: float
    attempt: int
    recorded: bool
    rechecked: bool


@dataclass(frozen=True)
class StudyResult:
    campaign: str
    config: str
    temperature_floor_c: float
    cells: tuple[StudyCell, ...]  # horizon-major, in the order given
    recorded: StudyCell  # the recorded settings (6 h, 50 kPa, 10 degC)
    agreement: int  # checked proposals whose re-check at the recorded settings matches the log
    disagreements: tuple[Disagreement, ...]
    wall_s: float

    @property
    def consistent(self) -> bool:
        return self.agreement == self.recorded.checked and not self.disagreements


@dataclass(frozen=True)
class _Check:
    """One proposal's recorded verdict and its verdict in every settings cell."""

    episode: str
    time_h: float
    attempt: int
    recorded: bool
    verdicts: tuple[bool, ...]


def _validator_mode(name: str) -> ValidatorMode:
    cfg = config(name)
    if not cfg.supervised:
        raise CampaignError(f"{name} has no supervisor: there is nothing for the validator study to re-check")
    return cfg.validator


def _checkable(run: EpisodeRun) -> list[dict]:
    """The episode's shadow-judged proposals, as JSON-able records for a worker."""
    out = []
    for inv in run.invocations:
        if inv.shadow is None:
            continue
        attempts = [{"index": i, "proposal": a.proposal_text, "accepted": a.accepted}
                    for i, a in enumerate(inv.attempts)
                    if not a.held and a.proposal is not None and isinstance(a.proposal.action, SHADOWED)]
        if attempts:
            out.append({"time_h": inv.time_h, "shadow": inv.shadow, "attempts": attempts})
    return out


def _predictions(ctx: ShadowContext, proposals: list[Proposal], horizons_h: list[float]) -> dict[float, Callable]:
    """Every rollout one invocation needs, in one batched call: holding and each proposal,
    at the longest horizon (shorter ones are its first part); every floor re-judges the
    same predictions."""
    actions: dict[str | None, object] = {None: None}
    for p in proposals:
        actions.setdefault(p.action.model_dump_json(), p.action)
    outcomes = roll_out_horizons(ctx.start, ctx.controller, ctx.setpoints, list(actions.values()), horizons_h,
                                 ctx.w_held, ctx.step_s)
    tables = {h: dict(zip(actions, row)) for h, row in zip(horizons_h, outcomes)}
    return {h: partial(_look_up, table) for h, table in tables.items()}


def _look_up(table: dict, action) -> object:
    """A recorded prediction, by the action's JSON (None: holding)."""
    return table[None if action is None else action.model_dump_json()]


def _episode_job(payload: str) -> str:
    """Worker entry point (top level, picklable): JSON in, JSON out. One BLAS thread per
    worker, as in the campaigns (the parallelism is across episodes)."""
    d = json.loads(payload)
    settings = [ValidatorSettings(mode=ValidatorMode(d["mode"]), horizon_h=h, pressure_margin_floor_kpa=f,
                                  temperature_margin_floor_c=t, pressure_margin_tolerance_kpa=tol)
                for h, f, t, tol in d["settings"]]
    out = []
    with threadpool_limits(limits=1):
        for inv in d["invocations"]:
            ctx = ShadowContext.from_dict(inv["shadow"])
            setpoints = dict(zip(tags.SETPOINTS.names, ctx.setpoints.tolist()))
            proposals = [parse_proposal(a["proposal"]) for a in inv["attempts"]]
            assert all(isinstance(p, Proposal) for p in proposals)  # _checkable sent only parsing proposals
            predictors = _predictions(ctx, proposals, sorted({s.horizon_h for s in settings}))
            for a, proposal in zip(inv["attempts"], proposals):
                verdicts = []
                for s in settings:
                    verdict, _ = validate(proposal, s, ctx.validator, ctx.time_h, setpoints, ctx.active,
                                          predictors[s.horizon_h])
                    verdicts.append(verdict.accepted)
                out.append({"time_h": inv["time_h"], "attempt": a["index"], "recorded": a["accepted"],
                            "verdicts": verdicts})
    return json.dumps({"key": d["key"], "checks": out})


def _cell(h: float, f: float, checks: list[_Check], column: int) -> StudyCell:
    vetoed = sum(not c.verdicts[column] for c in checks)
    changed = tuple(dict.fromkeys(c.episode for c in checks if c.verdicts[column] != c.recorded))
    return StudyCell(h, f, len(checks), vetoed, vetoed / len(checks) if checks else None, len(changed), changed)


def validator_study(campaign: Campaign, horizons_h: list[float], floors_kpa: list[float],
                    temperature_floor_c: float | None = None,
                    pressure_tolerance_kpa: float | None = None) -> StudyResult:
    """Re-check every shadow-judged proposal on the grid horizons x floors (and at the
    recorded settings, for the consistency check); ``pressure_tolerance_kpa``: the margin
    rule's tolerance on the grid (the default's otherwise)."""
    t0 = time.perf_counter()
    mode = _validator_mode(campaign.config)
    if mode is ValidatorMode.TRAJECTORY:  # its rollouts schedule commitments and its plan check exempts reversions
        raise CampaignError(f"{campaign.config} ran with the trajectory validator: the study re-checks the "
                            "single-action validator's verdicts only")
    if mode is not ValidatorMode.FULL:
        raise CampaignError(f"{campaign.config} ran with validator mode {mode.value}: its shadow never judged, "
                            "so its verdicts do not depend on the horizon or the floors")
    temp = RECORDED.temperature_margin_floor_c if temperature_floor_c is None else temperature_floor_c
    grid = [(float(h), float(f)) for h in horizons_h for f in floors_kpa]
    tol = RECORDED.pressure_margin_tolerance_kpa if pressure_tolerance_kpa is None else pressure_tolerance_kpa
    settings = [[h, f, temp, tol] for h, f in grid] + [[RECORDED.horizon_h, RECORDED.pressure_margin_floor_kpa,
                                                        RECORDED.temperature_margin_floor_c,
                                                        RECORDED.pressure_margin_tolerance_kpa]]
    payloads = [json.dumps({"key": run.key, "mode": mode.value, "settings": settings, "invocations": inv})
                for run in campaign.episodes if (inv := _checkable(run))]
    with worker_pool(WORKERS) as pool:
        results = [json.loads(r) for r in pool.map(_episode_job, payloads)]
    checks = [_Check(r["key"], c["time_h"], c["attempt"], c["recorded"], tuple(c["verdicts"]))
              for r in results for c in r["checks"]]
    cells = tuple(_cell(h, f, checks, i) for i, (h, f) in enumerate(grid))
    own = len(grid)  # the recorded settings' column
    recorded = _cell(RECORDED.horizon_h, RECORDED.pressure_margin_floor_kpa, checks, own)
    disagreements = tuple(Disagreement(c.episode, c.time_h, c.attempt, c.recorded, c.verdicts[own])
                          for c in checks if c.verdicts[own] != c.recorded)
    return StudyResult(str(campaign.path), campaign.config, temp, cells, recorded,
                       len(checks) - len(disagreements), disagreements, round(time.perf_counter() - t0, 3))


def _figure(result: StudyResult) -> tuple[bytes, bytes]:
    """Veto rate against horizon, one line per floor: PNG and SVG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for floor in dict.fromkeys(c.floor_kpa for c in result.cells):
        line = [c for c in result.cells if c.floor_kpa == floor]
        ax.plot([c.horizon_h for c in line], [math.nan if c.veto_rate is None else c.veto_rate for c in line],
                marker="o", label=f"floor {floor:g} kPa")
    ax.set_xlabel("shadow horizon (h)")
    ax.set_ylabel("veto rate")
    ax.set_ylim(-0.05, 1.05)
    n = result.cells[0].checked if result.cells else 0
    ax.set_title(f"{result.config}: {n} shadow-checked proposals", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = []
    for fmt, meta in (("png", {"Software": None}), ("svg", {"Date": None})):  # no timestamps: reruns are identical
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=150, metadata=meta)
        out.append(buf.getvalue())
    plt.close(fig)
    return out[0], out[1]


def study_markdown(result: StudyResult) -> str:
    r = result.recorded
    check = (f"Re-checked at the recorded settings ({RECORDED.horizon_h:g} h, {RECORDED.pressure_margin_floor_kpa:g} kPa, "
             f"{RECORDED.temperature_margin_floor_c:g} degC): {result.agreement} of {r.checked} recorded verdicts "
             f"reproduced{'' if result.consistent else ' -- INCONSISTENT'}.")
    head = (f"Campaign `{result.campaign}` ({result.config}); temperature floor {result.temperature_floor_c:g} degC "
            "throughout.")
    lines = [head, "", check, ""]
    lines += [f"- disagreement: {d.episode} at {d.time_h:g} h, attempt {d.attempt}: recorded "
              f"{'accept' if d.recorded else 'veto'}, re-checked {'accept' if d.rechecked else 'veto'}"
              for d in result.disagreements]
    return "\n".join(lines).rstrip() + "\n\n" + to_markdown(list(result.cells), "Validator sensitivity")


def write_study(result: StudyResult, out_dir: Path) -> dict[str, Path]:
    """study.md, study.csv, study.png, study.svg, each written atomically; paths by file name."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    png, svg = _figure(result)
    files = {"study.md": study_markdown(result), "study.csv": to_csv(list(result.cells)),
             "study.png": png, "study.svg": svg}
    for name, data in files.items():
        atomic_write(out_dir / name, data)
    return {name: out_dir / name for name in files}
