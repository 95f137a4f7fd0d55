"""The soundness study (scenarios/studies/soundness.py): the stress set is a function of its
seed, a campaign's recorded verdicts are re-judged identically, the command writes its
tables, and bad input is one line."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import pytest

from scenarios.campaign import BENCHMARK, run_campaign
from scenarios.model import load_suite
from scenarios.studies.soundness import (FAMILIES, MODES, STARTS, Settings, _admissible, _capture, campaign_study,
                                        stress_draws)

SERIAL = SimpleNamespace(map=map)  # the study's pool, in this process


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Two first-suite scenarios (one that needs nothing, one that trips), one seed, 12 h."""
    suite = load_suite(BENCHMARK)
    small = suite.model_copy(update={"name": "tiny", "horizon_h": 12.0, "seeds": (1,),
                                     "scenarios": (suite.scenario("A1"), suite.scenario("S1"))})
    path = tmp_path_factory.mktemp("suite") / "tiny.json"
    path.write_text(small.model_dump_json(by_alias=True))
    return path, small


@pytest.fixture(scope="module")
def instants(tiny):
    return _capture(tiny[1], "scripted", SERIAL)


def _key(draws):
    return [(i.episode, i.truth.time_h, d.source, d.action.model_dump_json()) for i, d in draws]


def test_the_stress_set_is_a_function_of_its_seed(instants):
    a, b = stress_draws(instants, 30, 11, 6.0), stress_draws(instants, 30, 11, 6.0)
    assert _key(a) == _key(b) and len(a) == 30
    assert _key(stress_draws(instants, 30, 12, 6.0)) != _key(a)
    assert all(_admissible(d.action, i) for i, d in a)  # drawn from the admissible interface
    assert all(i.truth.time_h + 6.0 <= i.horizon_h + 1e-9 for i, _ in a)  # the horizon fits in the episode
    assert {d.source for _, d in a} <= set(FAMILIES) and "uniform" in {d.source for _, d in a}
    assert len({d.source for _, d in a}) >= 3  # adversarial families appear, not only uniform draws


def test_the_stress_command_writes_its_tables(tiny, tmp_path):
    out = tmp_path / "stress"
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "study", "soundness", "--stress", "12", "--seed", "3",
                        "--suite", str(tiny[0]), "--out", str(out), "--workers", "1"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in (out / "proposals.jsonl").read_text().splitlines()]
    assert len(rows) == 12
    assert {(v["mode"], v["start"]) for v in rows[0]["verdicts"]} == {(m.value, s) for m in MODES for s in STARTS}
    table = (out / "soundness.csv").read_text().splitlines()
    assert len(table) == 1 + len(MODES) * len(STARTS)
    assert "false-accept rate" in (out / "soundness.md").read_text()
    assert (out / "soundness.png").read_bytes()[:4] == b"\x89PNG"

    # stopped part-way, it goes on from the episodes it finished and writes the same tables:
    # one episode's judged proposals lost, another's instants damaged on disk
    first = {name: (out / name).read_bytes() for name in ("proposals.jsonl", "soundness.csv", "errors.csv")}
    kept = out / "checkpoints"
    judged, captured = sorted((kept / "judged").glob("*.pkl")), sorted((kept / "capture").glob("*.pkl"))
    assert len(captured) == 2 and len(judged) >= 1
    judged[0].unlink()
    damaged = bytearray(captured[-1].read_bytes())
    damaged[-1] ^= 0xFF
    captured[-1].write_bytes(bytes(damaged))
    base = [sys.executable, "-m", "scenarios.cli", "study", "soundness", "--suite", str(tiny[0]), "--out", str(out),
            "--workers", "1"]
    again = subprocess.run(base + ["--stress", "12", "--seed", "3"], capture_output=True, text=True, timeout=900)
    assert again.returncode == 2 and "pass --resume" in again.stderr and len(again.stderr.splitlines()) == 1
    other = subprocess.run(base + ["--stress", "12", "--seed", "4", "--resume"], capture_output=True, text=True,
                           timeout=900)
    assert other.returncode == 2 and "another seed" in other.stderr and len(other.stderr.splitlines()) == 1
    resumed = subprocess.run(base + ["--stress", "12", "--seed", "3", "--resume"], capture_output=True, text=True,
                             timeout=900)
    assert resumed.returncode == 0, resumed.stderr
    assert captured[-1].stem.replace("__", "/") in resumed.stderr  # the damaged piece was computed again
    assert {name: (out / name).read_bytes() for name in first} == first


def test_a_campaigns_recorded_verdicts_are_re_judged_identically(tiny, tmp_path):
    """The study's consistency check: each recorded proposal, re-judged at the recorded
    settings from the recorded start, gets the recorded verdict; the re-run episodes equal
    the recorded lines (else the study refuses)."""
    out = tmp_path / "camp"
    run_campaign("scripted", out, tiny[0], workers=1, unfrozen=True)
    result = campaign_study(out, Settings((6.0,), (50.0,)), workers=1)
    assert result.recorded and result.reproduced == result.recorded and not result.disagreements
    assert all(j.source == "recorded" for j in result.judged)
    assert len(result.judged) >= result.recorded


@pytest.mark.parametrize("args, message", [
    ([], "exactly one of --campaign DIR and --stress N"),
    (["--stress", "0", "--out", "x"], "--stress: 0 is not a positive number"),
    (["--stress", "5"], "give --out DIR"),
    (["--stress", "5", "--out", "x", "--horizons", "0"], "--horizons"),
    (["--stress", "5", "--out", "x", "--suite", "/nonexistent.json"], "--suite: /nonexistent.json is not a file"),
    (["--campaign", "/nonexistent"], "not a campaign directory"),
    (["--campaign", "/nonexistent", "--resume"], "--resume: only a --stress study keeps pieces"),
])
def test_bad_input_is_one_line_and_exit_2(args, message, tmp_path):
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "study", "soundness", *args], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "x").exists()


def test_the_validators_tolerances_are_the_measured_shadow_error():
    """The margin and trip-time tolerances are the committed measurement's 90th percentiles
    (asm/data/shadow_error.json, written by docs/scripts/tolerances.py), rounded as stated;
    the trip-time tolerance never below the paper's 0.1 h."""
    from pathlib import Path

    from asm.validator import ValidatorSettings

    doc = json.loads((Path(__file__).resolve().parent.parent / "asm" / "data" / "shadow_error.json").read_text())
    e, s = doc["effect_error"], ValidatorSettings()
    assert e["pressure_margin_kpa"]["n"] >= 50 and e["trip_time_h"]["n"] >= 20
    assert s.pressure_margin_tolerance_kpa == round(e["pressure_margin_kpa"]["p90"], 1)
    assert s.temperature_margin_tolerance_c == round(e["temperature_margin_c"]["p90"], 3)
    assert s.trip_earlier_h == max(0.1, round(e["trip_time_h"]["p90"], 2))


def test_the_plan_checks_deviation_tolerances_are_the_measured_holding_error():
    from pathlib import Path

    from asm.validator import ValidatorSettings

    doc = json.loads((Path(__file__).resolve().parent.parent / "asm" / "data" / "shadow_error.json").read_text())
    h, s = doc["holding_error_1h"], ValidatorSettings()
    worst = lambda key: max(h["first_suite"][key], h["second_suite"][key])  # noqa: E731
    assert s.deviation_pressure_kpa == round(worst("pressure_kpa_p90"))
    assert s.deviation_temperature_c == round(worst("temperature_c_p90"), 1)
    assert s.deviation_level_pct == round(worst("level_pct_p90"))


def test_the_bias_start_is_judged_beside_the_others_and_changes_none_of_theirs(tiny, instants):
    """``--bias-start``: an EKF with the -bias configurations' bias states filters the same
    episodes alongside; its start is judged as a fourth, and the other three starts'
    verdicts, labels and the stress set itself are what they are without it."""
    from scenarios.configs import BIAS_TAGS
    from scenarios.studies.soundness import BIAS_START, judge

    with_bias = _capture(tiny[1], "scripted", SERIAL, bias_tags=BIAS_TAGS)
    assert all(i.truth.bias_start is not None for i in with_bias) and all(i.truth.bias_start is None
                                                                           for i in instants)
    a, b = stress_draws(instants, 8, 5, 6.0), stress_draws(with_bias, 8, 5, 6.0)
    assert _key(a) == _key(b)  # the bias EKF only watches: the same instants, the same draws
    plain, biased = Settings((6.0,), (50.0,)), Settings((6.0,), (50.0,), bias_tags=BIAS_TAGS)
    assert biased.starts == STARTS + (BIAS_START,)
    (ia, da), (ib, db) = a[-1], b[-1]
    ja, _ = judge(ia, [da], plain)
    jb, _ = judge(ib, [db], biased)
    assert ja[0].truth == jb[0].truth
    assert {k: v for k, v in jb[0].verdict.items() if k[1] != BIAS_START} == ja[0].verdict
    assert {k[1] for k in jb[0].verdict} == set(STARTS) | {BIAS_START}
    # the bias EKF's estimate is its own: not the plain EKF's start
    assert not (ib.truth.bias_start.x[: ib.truth.ekf_start.x.size] == ib.truth.ekf_start.x).all()


def test_the_fdi_start_is_judged_beside_the_others_and_changes_none_of_theirs(tiny, instants):
    """``--fdi-start``: the fault-isolating estimate filters the same episodes alongside;
    its start is judged as one more, and the other starts' verdicts, labels and the stress
    set are what they are without it."""
    from scenarios.studies.soundness import FDI_START, judge

    with_fdi = _capture(tiny[1], "scripted", SERIAL, fdi=True)
    assert all(i.truth.fdi_start is not None for i in with_fdi) and all(i.truth.fdi_start is None for i in instants)
    a, b = stress_draws(instants, 8, 5, 6.0), stress_draws(with_fdi, 8, 5, 6.0)
    assert _key(a) == _key(b)
    plain, isolating = Settings((6.0,), (50.0,)), Settings((6.0,), (50.0,), fdi=True)
    assert isolating.starts == STARTS + (FDI_START,)
    (ia, da), (ib, db) = a[-1], b[-1]
    ja, _ = judge(ia, [da], plain)
    jb, _ = judge(ib, [db], isolating)
    assert ja[0].truth == jb[0].truth
    assert {k: v for k, v in jb[0].verdict.items() if k[1] != FDI_START} == ja[0].verdict
    assert {k[1] for k in jb[0].verdict} == set(STARTS) | {FDI_START}


def test_judging_from_some_starts_gives_their_verdicts_and_no_others(tiny, instants):
    """``--starts``: a judgement from a subset of the starts is the full judgement's
    verdicts for those starts, the same labels, and no verdict from the others."""
    from scenarios.studies.soundness import judge

    (inst, draw), = stress_draws(instants, 1, 7, 6.0)
    full, some = Settings((6.0,), (50.0,)), Settings((6.0,), (50.0,), only=("oracle", "ekf"))
    assert some.starts == ("ekf", "oracle")  # in the study's order, whatever the order asked
    (jf,), _ = judge(inst, [draw], full)
    (js,), errors = judge(inst, [draw], some)
    assert js.truth == jf.truth
    assert js.verdict == {k: v for k, v in jf.verdict.items() if k[1] in ("ekf", "oracle")}
    assert {e.start for e in errors} == {"ekf", "oracle"}


@pytest.mark.parametrize("starts, named", [("oracle,ekf-fdi", "ekf-fdi"), ("oracle,", "'oracle,'"),
                                           ("truth", "truth")])
def test_a_start_the_study_has_not_is_one_line(starts, named, tmp_path):
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "study", "soundness", "--stress", "5", "--out", "x",
                        "--starts", starts], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and f"--starts: {named} is not a start" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


def test_a_campaign_with_the_instrument_actions_is_refused_in_one_line(tmp_path):
    """A substitution's true counterfactual needs the operator's estimator in the loop, which
    the study's copies of the true plant do not run: such a campaign is refused, not mislabelled."""
    suite = tmp_path / "instruments.json"
    suite.write_text(json.dumps({"name": "instruments", "horizon_h": 2.5, "seeds": [1], "scenarios": [{
        "id": "M1", "class": "M", "description": "level transmitter frozen", "diagnosis": ["sensor_fault"],
        "faults": [{"kind": "sensor_freeze", "tag": "reactor_level", "onset_h": 1.0}], "endpoint": "in_constraint",
        "interface": "instruments"}]}))
    out = tmp_path / "camp"
    run_campaign("scripted", out, suite, workers=1, unfrozen=True)
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "study", "soundness", "--campaign", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "instrument actions" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (out / "soundness").exists()
