"""The two-part system prompt (paper, Methods: "Prompt").

Part A is a process-agnostic operating procedure, a text file frozen by sha256 in
``asm/data/prompt_freeze.json``: a changed Part A is refused until it is refrozen
(``tep-asm prompt-freeze``). Part B is generated from the plant configuration (the tag
table, the loop registry, validated bounds, the alarm table, the procedures, the
validator's settings, the sensitivity table of the nominal model), so moving the layer to
another process means regenerating Part B only. Both hashes go into every campaign
manifest. Zero-shot: neither part holds a worked example.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path

from pydantic import BaseModel, ConfigDict

from asm.alarms import ALARMS
from asm.interface import ACTION_BUDGET, COOLDOWN_H, MAX_MOVE
from asm.validator import ValidatorSettings
from asm.interface import Diagnosis
from tep_casadi import tags
from tep_casadi.files import atomic_write
from tep_casadi.regulatory.actions import ActionSet, procedures
from tep_casadi.regulatory.controller import BASELINE, Configuration
from tep_casadi.regulatory.loops import LOOPS, SUBSTITUTABLE

DATA = Path(__file__).resolve().parent / "data"
PART_A = DATA / "prompt_part_a.md"
# appended to Part A in the interface with the instrument actions only, frozen beside it:
# the frozen suites' prompt is the bytes it was
PART_A_INSTRUMENTS = DATA / "prompt_part_a_instruments.md"
FREEZE = DATA / "prompt_freeze.json"
SENSITIVITY_THRESHOLD = 1e-3  # smaller steady gains are numerical noise of the orbit, not plant facts


class PromptError(Exception):
    """Part A differs from its freeze, or the freeze file is unreadable."""


class PromptFreeze(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    part_a_sha256: str
    frozen_utc: str
    part_a_instruments_sha256: str | None = None  # Part A's section for the instrument actions


def sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def part_a(path: Path | None = None, freeze: Path | None = None) -> str:
    """Part A, refused when its hash differs from the freeze."""
    path, freeze = path or PART_A, freeze or FREEZE
    text = path.read_text(encoding="utf-8")
    try:
        frozen = PromptFreeze.model_validate_json(freeze.read_text())
    except (OSError, ValueError) as exc:
        raise PromptError(f"{freeze} is missing or invalid ({exc}); run tep-asm prompt-freeze") from None
    digest = sha256(text)
    if digest != frozen.part_a_sha256:
        raise PromptError(f"prompt Part A {path} has hash {digest}, but {freeze} froze {frozen.part_a_sha256}; "
                          "review the change and run tep-asm prompt-freeze")
    return text


def part_a_for(action_set: ActionSet = ActionSet.BASE) -> str:
    """Part A for an interface: with the instrument actions, its section on transmitters
    out of service appended (refused, like Part A, when it differs from its freeze)."""
    text = part_a()
    if ActionSet(action_set) is ActionSet.BASE:
        return text
    extra = PART_A_INSTRUMENTS.read_text(encoding="utf-8")
    frozen = PromptFreeze.model_validate_json(FREEZE.read_text())
    if sha256(extra) != frozen.part_a_instruments_sha256:
        raise PromptError(f"prompt Part A's instruments section {PART_A_INSTRUMENTS} has hash {sha256(extra)}, but "
                          f"{FREEZE} froze {frozen.part_a_instruments_sha256}; review the change and run "
                          "tep-asm prompt-freeze")
    return text.rstrip("\n") + "\n\n" + extra


def freeze_part_a(path: Path | None = None, freeze: Path | None = None) -> PromptFreeze:
    """Record Part A's current hash (a deliberate act: the results before and after differ)."""
    path, freeze = path or PART_A, freeze or FREEZE
    record = PromptFreeze(part_a_sha256=sha256(path.read_text(encoding="utf-8")),
                          frozen_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                          part_a_instruments_sha256=sha256(PART_A_INSTRUMENTS.read_text(encoding="utf-8")))
    atomic_write(freeze, record.model_dump_json(indent=2) + "\n")
    return record


def _limit(t: tags.Tag) -> str:
    parts = []
    if t.hard_low is not None:
        parts.append(f"trip below {t.hard_low:g}")
    if t.hard_high is not None:
        parts.append(f"trip above {t.hard_high:g}")
    return ", ".join(parts)


def _sensitivity_lines(configuration: Configuration) -> list[str]:
    from estimation.sensitivity import render_text, sensitivity_table

    return render_text(sensitivity_table(configuration), threshold=SENSITIVITY_THRESHOLD).splitlines()


# What an operator knows of the instruments in general (never which one fails, or when):
# the failure modes of alarm-management practice (EEMUA 191; ISA-18.2) and the evidence the
# summary carries for them.
INSTRUMENTS_NOTE = (
    "Any transmitter can fail: read with a constant offset (bias), drift slowly away from the true value, or "
    "freeze at its last reading (a frozen continuous reading shows no noise); any control valve can stick and stop "
    "following its command, which the regulatory layer keeps issuing. Loops, overrides and alarms act on the "
    "readings, while the interlocks act on the true process. Evidence: the consistency residuals (measurement "
    "against the nominal model, in standard deviations), the comparison with the nominal model, readings that "
    "disagree with the rest of the plant, and continuous readings listed as flat-lined in the summary. A loop whose "
    "transmitter reads low can be compensated through its set-point.")
# Only where the estimate doubts its instruments (the fdi shadow start): what the summary's
# instrument_health field says and what the shadow already does with it.
INSTRUMENT_HEALTH_NOTE = (
    "The estimator tests every continuous transmitter and every valve at each scan. While it holds one as faulty, "
    "the summary's instrument_health lists it: tag, kind (bias, drift, frozen, stuck), magnitude in its unit (a "
    "bias's offset; a drift's rate per hour, with its offset now; a frozen reading's value; a stuck valve's position "
    "in %), since_h (the estimated onset) and confidence (the posterior probability of that finding). The estimate, "
    "the what-if tool and the validator's shadow already account for it: the shadow's loops read that transmitter as "
    "it reads, and a stuck valve stays where it is. The entry disappears when the evidence says the instrument has "
    "recovered.")


# Only in the interface with the instrument actions: what substitute and restore do.
SUBSTITUTION_NOTE = (
    "substitute takes one transmitter that a loop reads out of service: from the scan the action takes effect, "
    "every loop that reads it acts on the estimator's value of the variable, while the reading stays as the "
    "transmitter gives it; restore puts it back. The summary's controller lists the transmitters out of service "
    "(substituted). The what-if tool and the validator's shadow run such a loop on the shadow's own value of the "
    "variable. Substitutable: ")


def part_b_document(configuration: Configuration = BASELINE,
                    validator: ValidatorSettings = ValidatorSettings(), instrument_health: bool = False,
                    action_set: ActionSet = ActionSet.BASE) -> dict:
    """Part B as data (``tep-asm describe --json``); ``part_b_text`` renders it.
    ``instrument_health``: the summary carries the estimator's isolated faults (the fdi
    shadow start), and Part B says what that field is; without it Part B is as before.
    ``action_set``: with the instrument actions, Part B lists and explains them."""
    doc = _part_b_base(configuration, validator, instrument_health)
    if ActionSet(action_set) is ActionSet.INSTRUMENTS:
        doc["actions"] = doc["actions"] + ['{"kind": "substitute", "tag": <transmitter a loop reads>}',
                                           '{"kind": "restore", "tag": <a substituted transmitter>}']
        doc["validator"]["substituted_at_once"] = validator.max_substituted
        doc["validator"]["cooldown_h_per_substituted_tag"] = validator.substitution_cooldown_h
        doc["validator"]["rejects"] += (", a transmitter no loop reads, one already out of service or beyond the "
                                        "number at once, or a restoration of one in service")
        doc["instruments"] += " " + SUBSTITUTION_NOTE + ", ".join(SUBSTITUTABLE) + "."
    return doc


def _part_b_base(configuration: Configuration, validator: ValidatorSettings, instrument_health: bool) -> dict:
    procs = procedures()
    return {
        "process": ("Tennessee Eastman process, revised model of Bathelt, Ricker and Jelali (2015): gaseous feeds "
                    "A, D, E and A+C react in a two-phase reactor to products G and H (byproduct F); the reactor "
                    "vapour is cooled in a condenser, separated, and recycled by a compressor; a stripper recovers "
                    "the product. Regulatory layer: Ricker's (1996) decentralized PI control, 36-s scan, "
                    f"composition trims {'on' if configuration.trims else 'off'}, "
                    f"overrides {'on' if configuration.overrides else 'off'}."),
        "measurements": [{"tag": t.name, "unit": t.unit, "base": t.base_value,
                          **({"interlock": _limit(t)} if _limit(t) else {})} for t in tags.XMEAS],
        "setpoints": [{"setpoint": t.name, "unit": t.unit, "base": t.base_value, "range": [t.range_low, t.range_high],
                       "max_move": round(MAX_MOVE[t.name], 6), "description": t.description} for t in tags.SETPOINTS],
        "loops": [{"loop": s.number, "measured": s.measured, "moves": s.moves, "component": s.component.value,
                   "scan_h": s.ts_h} for s in LOOPS],
        "components": {
            "trims": "loops 13-15: product-grade and reactor-feed composition (A, A+C) trims; off in the baseline",
            "overrides": ("loop 18 (reactor pressure above 2950 kPa cuts production), loop 19 (condenser valve "
                          "kept within 5-95 % by the recycle valve), feed saturation re-estimation, A-feed-loss "
                          "rule; off in the baseline"),
        },
        "alarms": [{"alarm": a.name, "tag": a.tag, "direction": a.direction.value, "limit": a.limit,
                    "priority": a.priority.name.lower()} for a in ALARMS],
        "procedures": [{"procedure": p.value, "description": s.description} for p, s in procs.items()],
        "actions": [
            '{"kind": "setpoint", "setpoint": <set-point name>, "value": <number in its unit>}',
            '{"kind": "activate", "component": "trims" | "overrides"}',
            '{"kind": "procedure", "procedure": <procedure name>}',
            '{"kind": "none"}',
            '{"kind": "shutdown"}',
        ],
        "validator": {"cooldown_h_per_setpoint": COOLDOWN_H, "accepted_actions_per_episode": ACTION_BUDGET,
                      "shadow_horizon_h": validator.horizon_h,
                      "pressure_margin_floor_kpa": validator.pressure_margin_floor_kpa,
                      "temperature_margin_floor_c": validator.temperature_margin_floor_c,
                      "rejects": "out of range, move above max_move, inside cooldown, budget spent, "
                                 "or predicted to trip or to erode a margin below its floor"},
        "instruments": INSTRUMENTS_NOTE + (" " + INSTRUMENT_HEALTH_NOTE if instrument_health else ""),
        "diagnoses": [d.value for d in Diagnosis],
        "what_if": ("what_if(action): the nominal closed loop from the current estimated state under the action "
                    f"for {validator.horizon_h:g} h; returns within_constraints, time_to_trip_h, trip_reason, "
                    "min_margins (per hard limit, kPa, degC or m3) and pct_g_end"),
        "sensitivity": _sensitivity_lines(configuration),
    }


def _rows(rows: list[dict]) -> list[str]:
    """One line per row: its name, then ``key value`` pairs."""
    lines = []
    for r in rows:
        name, *rest = r.values()
        lines.append(f"- {name}: " + ", ".join(f"{k} {v}" for k, v in list(r.items())[1:]))
    return lines


def part_b_text(doc: dict) -> str:
    out = ["# Process description", "", doc["process"], "",
           "## Measurements (tag, unit, base value, interlock)", *_rows(doc["measurements"]), "",
           "## Set-points you may change (validated range, largest move per action)", *_rows(doc["setpoints"]), "",
           "## Control loops", *_rows(doc["loops"]), "",
           "## Switchable components", *(f"- {k}: {v}" for k, v in doc["components"].items()), "",
           "## Alarms", *_rows(doc["alarms"]), "",
           "## Procedures", *_rows(doc["procedures"]), "",
           "## Actions (exactly one per answer)", *(f"- {a}" for a in doc["actions"]), "",
           "## Validator", *(f"- {k}: {v}" for k, v in doc["validator"].items()), "",
           "## Instruments and valves", doc["instruments"], "",
           "## Diagnosis vocabulary", ", ".join(doc["diagnoses"]), "",
           "## What-if tool", doc["what_if"], "",
           "## Sensitivity of the nominal model", *doc["sensitivity"]]
    return "\n".join(out) + "\n"


@dataclass(frozen=True)
class SystemPrompt:
    part_a: str
    part_b: str
    part_a_sha256: str
    part_b_sha256: str

    @property
    def text(self) -> str:
        return self.part_a.rstrip("\n") + "\n\n" + self.part_b

    def hashes(self) -> dict[str, str]:
        return {"prompt_part_a_sha256": self.part_a_sha256, "prompt_part_b_sha256": self.part_b_sha256}


@lru_cache(maxsize=8)
def system_prompt(configuration: Configuration = BASELINE, instrument_health: bool = False,
                  action_set: ActionSet = ActionSet.BASE) -> SystemPrompt:
    """Part A (checked against its freeze) and Part B for ``configuration`` (and, with
    ``instrument_health``, the summary's field of isolated faults; with ``action_set``'s
    instrument actions, both parts' sections on them)."""
    a = part_a_for(action_set)
    b = part_b_text(part_b_document(configuration, instrument_health=instrument_health, action_set=action_set))
    return SystemPrompt(a, b, sha256(a), sha256(b))


def describe_json(configuration: Configuration = BASELINE, instrument_health: bool = False,
                  action_set: ActionSet = ActionSet.BASE) -> str:
    doc = part_b_document(configuration, instrument_health=instrument_health, action_set=action_set)
    return json.dumps({"part_b_sha256": sha256(part_b_text(doc)), **doc}, indent=1)
