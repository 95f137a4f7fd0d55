"""The Gymnasium environment (scenarios.gym_env): Gymnasium's own checker, bit-for-bit
seeded rollouts, the action-space guard, the same episode as the same policy in process,
no leakage, and the reward's order. Short horizons (5-6 h: two or more invocations)."""

from __future__ import annotations

import gc
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import gymnasium
from gymnasium.utils.env_checker import check_env

from asm.invocation import InvocationPolicy
from asm.protocol import Reply, Request
from scenarios import gym_env
from scenarios.campaign import BENCHMARK, BENCHMARK_V2
from scenarios.configs import config
from scenarios.episode import invocation_log, supervised_run
from scenarios.model import load_suite
from tep_casadi import tags
from test_leakage import _forbidden, _truth

ROOT = Path(__file__).resolve().parent.parent
ID = f"scenarios.gym_env:{gym_env.ENV_ID}"
H = 5.0


def make(**kw) -> gymnasium.Env:
    kw.setdefault("horizon_h", H)
    return gymnasium.make(ID, **kw)


def hold(diagnosis: str = "none") -> dict:
    return {"kind": 0, "setpoint": 0, "move_fraction": np.zeros(len(gym_env.SETPOINT_NAMES), np.float32),
            "component": 0, "procedure": 0, "diagnosis": gym_env.DIAGNOSES.index(diagnosis)}


def test_check_env_passes():
    env = make(scenario="A1", horizon_h=6.0)  # two invocations at least: the checker's first step must not truncate
    gc.collect()  # an earlier test's unclosed sockets warn when collected, not the checker
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # the checker's findings are warnings of their own categories; a ResourceWarning is some
    # other object's finalizer running meanwhile
    assert not [str(w.message) for w in caught if not issubclass(w.category, ResourceWarning)]
    assert env.unwrapped.spec.id == gym_env.ENV_ID


def test_registration_is_idempotent():
    code = ("import importlib, warnings\n"
            "import gymnasium\n"
            "import scenarios.gym_env as g\n"
            "with warnings.catch_warnings(record=True) as caught:\n"
            "    warnings.simplefilter('always')\n"
            "    importlib.reload(g)\n"
            "    env = gymnasium.make('scenarios.gym_env:tep_asm/Supervisory-v0', scenario='S1')\n"
            "print(type(env.unwrapped).__name__, env.unwrapped.horizon_h, len(caught))\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["SupervisoryEnv", "48.0", "0"], proc.stdout


def test_constructor_arguments_are_checked_in_one_line():
    with pytest.raises(ValueError, match=r"no scenario 'Z9' \(one of A1, A2.*Q3\)") as err:
        make(scenario="Z9")
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="no supervisor"):
        make(config="baseline")
    with pytest.raises(ValueError, match="noise seed"):
        make(seed=0)
    with pytest.raises(ValueError, match="horizon_h"):
        make(horizon_h=-1.0)
    with pytest.raises(ValueError, match="unknown config 'nobody'"):
        make(config="nobody")
    env = make(scenario="A1")
    with pytest.raises(ValueError, match="no scenario 'Z9'"):
        env.reset(options={"scenario": "Z9"})
    with pytest.raises(ValueError, match="the only option"):
        env.reset(options={"fault": 1})
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(hold())


def _rollout(env: gymnasium.Env, seed: int, action_seed: int, options: dict | None = None):
    env.action_space.seed(action_seed)
    obs, info = env.reset(seed=seed, options=options)
    steps = [(obs, info)]
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs in env.observation_space
        steps.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            return steps, env.unwrapped.result().to_json()


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    return type(a) is type(b) and a == b


def test_a_seeded_random_rollout_is_reproducible_bit_for_bit():
    suite = load_suite(BENCHMARK)
    for scenario in ("A1", "S1"):
        first, first_json = _rollout(make(scenario="A1"), 7, 11, {"scenario": scenario})
        again_env = make(scenario="A1")
        _rollout(again_env, 3, 5, {"scenario": scenario})  # another episode first: nothing carries over
        again, again_json = _rollout(again_env, 7, 11)
        assert len(first) == len(again) >= 2
        assert all(_same(x, y) for x, y in zip(first, again, strict=True)), scenario
        assert first_json == again_json
        assert json.loads(first_json)["scenario"] == scenario and json.loads(first_json)["seed"] == 7
        end = first[-1]
        assert end[2] != end[3] and "endpoints" in end[4]
        other, other_json = _rollout(again_env, 8, 11)
        assert not all(_same(x, y) for x, y in zip(first, other, strict=False)) and other_json != first_json
    assert suite.seeds[0] == 1
    assert make(scenario="A1").reset()[1]["seed"] == 1  # no seed: the suite's first


def test_an_action_outside_the_space_is_one_line_and_changes_nothing():
    env = make(scenario="S1")
    obs0, _ = env.reset(seed=2)
    inner = env.unwrapped
    request = inner._session.request
    n = len(gym_env.SETPOINT_NAMES)
    bad = [
        ("kind", dict(hold(), kind=len(gym_env.KINDS))),
        ("move_fraction", dict(hold(), move_fraction=np.full(n, 1.5, np.float32))),
        ("move_fraction", dict(hold(), move_fraction=np.full(n, np.nan, np.float32))),
        ("move_fraction", dict(hold(), move_fraction=np.zeros(n, np.float64))),  # float64 is not the Box's float32
        ("move_fraction", dict(hold(), move_fraction=[0.0] * n)),
        ("diagnosis", dict(hold(), diagnosis=-1)),
        ("setpoint", dict(hold(), setpoint=2.0)),
        ("procedure", {k: v for k, v in hold().items() if k != "procedure"}),
        ("colour", dict(hold(), colour=1)),
    ]
    for field, action in bad:
        with pytest.raises(ValueError) as err:
            env.step(action)
        message = str(err.value)
        assert "\n" not in message and (repr(field) in message or f" {field}" in message), message
    with pytest.raises(ValueError, match="must be a dict"):
        env.step([0, 1, 2])
    assert inner._session.request is request and inner._result is None
    move = hold("unknown")
    move.update(kind=gym_env.KINDS.index("setpoint"), setpoint=gym_env.SETPOINT_NAMES.index("reactor_pressure"))
    move["move_fraction"][gym_env.SETPOINT_NAMES.index("reactor_pressure")] = -0.5
    after = env.step(move)
    twin = make(scenario="S1")
    assert _same(twin.reset(seed=2)[0], obs0)
    assert _same(twin.step(move), after)


def _rule(obs: dict) -> dict:
    """A fixed policy on the observation: overrides on an alarm, a production cut while
    the pressure margin is short, else hold."""
    a = hold("unknown")
    if obs["alarm_count"] > 0 and obs["tiers_present"][2] and not obs["protections_on"][1]:
        a.update(kind=gym_env.KINDS.index("activate"), component=gym_env.COMPONENTS.index("overrides"),
                 diagnosis=gym_env.DIAGNOSES.index("feed_composition_upset"))
    elif obs["reactor_pressure_margin_kpa_present"][0] and obs["reactor_pressure_margin_kpa"][0] < 250.0:
        a.update(kind=gym_env.KINDS.index("setpoint"), setpoint=gym_env.SETPOINT_NAMES.index("production_rate"))
        a["move_fraction"][gym_env.SETPOINT_NAMES.index("production_rate")] = -0.5
    return a


class _RuleSupervisor:
    """The same rule as an asm.protocol supervisor; the commanded set-points it moves from
    are the plant's controller's (``watch`` hands it the closed loop), as the env's are."""

    def __init__(self) -> None:
        self.sims = []

    def propose(self, request: Request) -> Reply:
        a = _rule(gym_env.observation(request.summary.document))
        if request.rejected:
            return Reply(gym_env.hold(gym_env.DIAGNOSES[a["diagnosis"]]))
        sp = dict(zip(tags.SETPOINTS.names, self.sims[0].setpoints.tolist(), strict=True))
        return Reply(gym_env.proposal(a, sp))


def test_the_step_result_matches_the_same_policy_in_process():
    horizon = 6.0
    env = make(scenario="S1", horizon_h=horizon)
    obs, _ = env.reset(seed=1)
    done = False
    while not done:
        obs, _r, terminated, truncated, _info = env.step(_rule(obs))
        done = terminated or truncated
    sup = _RuleSupervisor()
    scenario = load_suite(BENCHMARK).scenario("S1")
    result, run = supervised_run(scenario, 1, config("scripted"), horizon, sup,
                                 watch=lambda src, sim: sup.sims.append(sim) or src)
    assert env.unwrapped.result().to_json() == result.to_json()
    assert env.unwrapped.invocation_log() == invocation_log(run)
    kinds = [json.loads(a["proposal"])["action"]["kind"] for e in run.log for a in e["attempts"]]
    assert {"setpoint", "activate", "none"} <= set(kinds), kinds  # every path of the rule was taken


def test_the_observation_and_info_never_name_the_scenario():
    seen = []
    for path, scenario in ((BENCHMARK, "S1"), (BENCHMARK_V2, "M1")):
        env = make(suite=path, scenario=scenario, horizon_h=6.0)
        env.action_space.seed(4)
        obs, info = env.reset(seed=2)
        records = [(obs, info)]
        done = False
        while not done:
            a = env.action_space.sample()
            if gym_env.KINDS[a["kind"]] == "shutdown":  # run on: more summaries to search
                a["kind"] = gym_env.KINDS.index("none")
            a["diagnosis"] = gym_env.DIAGNOSES.index("unknown")  # the agent's own words are not a leak
            obs, r, terminated, truncated, info = env.step(a)
            records.append((obs, r, info))
            done = terminated or truncated
        assert len(records) >= 3 and not set(gym_env.GROUND_TRUTH_FIELDS) & set(info["endpoints"])
        seen.append(json.dumps(records, default=lambda v: v.tolist()))
    text = "\n".join(seen)
    suites = (load_suite(BENCHMARK), load_suite(BENCHMARK_V2))
    hits = sorted({p.pattern for s in suites for p in _forbidden(s) + _truth(s) if p.search(text)})
    assert not hits, f"the agent saw {hits}"


def test_absent_fields_are_zero_with_their_presence_bit_off():
    space = gym_env.observation_space()
    empty = gym_env.observation({"time_h": None, "active_alarms": [], "constraint_margins": {}})
    assert empty in space
    assert all(not v.any() for k, v in empty.items() if isinstance(v, np.ndarray) and k != "tiers_present")
    doc = {"time_h": 3.0, "active_alarms": [{"alarm": "more_alarms_truncated"}],
           "constraint_margins": {"reactor_pressure": {"value": 2990.0, "limit": 3000.0, "margin": 10.0,
                                                       "unit": "kPa gauge", "time_to_limit_h": "stable"}},
           "residuals_over_2_sigma": {"feed_header": {"z": None, "unit": "kscmh"},
                                      "a_feed_valve": {"z": 1e9, "unit": "kscmh"}}}
    obs = gym_env.observation(doc)
    assert obs in space
    assert obs["reactor_pressure_kpa"][0] == 2990.0 and obs["reactor_pressure_time_to_limit_h_present"][0] == 0
    z = gym_env.RESIDUAL_NAMES.index
    assert obs["residual_z_present"][z("feed_header")] == 0 and obs["residual_z"][z("a_feed_valve")] == gym_env.Z_CAP
    assert obs["alarms_truncated"][0] == 1 and obs["alarm_count"] == 0
    assert list(obs["tiers_present"]) == [1, 0, 0, 0, 1, 0, 0]
    for key, v in obs.items():
        if key.endswith("_present") and key != "tiers_present":
            assert not np.any(obs[key[: -len("_present")]][v == 0]), key


def test_the_reward_keeps_the_papers_order():
    w = gym_env.RewardWeights()
    assert w.lexicographic(InvocationPolicy().budget)
    low, high = w.step_bounds()
    assert -w.trip_or_shutdown < InvocationPolicy().budget * low  # a trip is worse than any episode without one
    space = gym_env.observation_space()
    space.seed(0)
    rewards = [gym_env.step_reward(space.sample(), w) for _ in range(100)]
    assert low <= min(rewards) and max(rewards) <= high
    assert not gym_env.RewardWeights(trip_or_shutdown=1.0).lexicographic(12)
    with pytest.raises(ValueError):
        gym_env.RewardWeights(margin=float("nan"))
    # at the interlock a variable's margin term is 1; at its normal operating limit 0
    base = gym_env.observation({"time_h": 1.0, "active_alarms": [], "constraint_margins": {
        "reactor_pressure": {"value": 2895.0, "limit": 3000.0, "margin": 105.0, "unit": "kPa gauge",
                             "time_to_limit_h": "stable"}}})
    assert gym_env.margin_term(base) == 0.0
    base["reactor_pressure_kpa"][0] = 3000.0
    assert gym_env.margin_term(base) == pytest.approx(1.0)


def test_a_trip_ends_the_episode_terminated_below_every_step_reward():
    env = make(scenario="S1", horizon_h=6.0)  # held, S1 seed 1 trips on pressure at 5.65 h
    env.reset(seed=1)
    low, high = env.unwrapped.weights.step_bounds()
    rewards, terminated, truncated = [], False, False
    while not (terminated or truncated):
        _obs, r, terminated, truncated, info = env.step(hold())
        rewards.append(r)
    assert terminated and not truncated and info["endpoints"]["trip"]
    assert info["endpoints"]["trip_reason"] == "reactor_pressure_high"
    assert rewards[-1] == -env.unwrapped.weights.trip_or_shutdown < low
    assert all(low <= r <= high for r in rewards[:-1])
    assert env.unwrapped.result().scenario == "S1"  # the researcher's record names it; info does not


def _instrument_suite(tmp_path) -> Path:
    """One scenario of a frozen loop transmitter in the interface with the instrument actions."""
    path = tmp_path / "instruments.json"
    path.write_text(json.dumps({"name": "instruments", "horizon_h": 6.0, "seeds": [1], "scenarios": [{
        "id": "M1", "class": "M", "description": "level transmitter frozen", "diagnosis": ["sensor_fault"],
        "faults": [{"kind": "sensor_freeze", "tag": "reactor_level", "onset_h": 1.0}], "endpoint": "in_constraint",
        "interface": "instruments"}]}))
    return path


def test_the_instrument_interface_passes_the_checker_and_a_substitution_shows_in_the_observation(tmp_path):
    """With the instrument actions the action space gains substitute and restore and the
    transmitter they name, the observation the substituted flags; the checker passes, a
    substitution accepted shows in the next observation, and a first-suite space is as it was."""
    suite = _instrument_suite(tmp_path)
    env = make(suite=suite, scenario="M1", config="scripted-oracle", horizon_h=6.0).unwrapped
    gc.collect()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert not [str(w.message) for w in caught if not issubclass(w.category, ResourceWarning)]
    assert env.action_space["kind"].n == len(gym_env.KINDS) + 2
    assert env.action_space["transmitter"].n == len(gym_env.TRANSMITTERS) == 14
    assert "transmitter" not in gym_env.action_space().spaces and "substituted" not in gym_env.observation_space().spaces
    obs, _ = env.reset(seed=1)
    assert not obs["substituted"].any()
    act = dict(hold("sensor_fault"), kind=gym_env.kinds(env.action_set).index("substitute"),
               transmitter=gym_env.TRANSMITTERS.index("reactor_level"))
    obs, _, terminated, truncated, info = env.step(act)
    assert info["accepted"], info["reasons"]
    assert not (terminated or truncated)
    assert obs["substituted"].tolist() == [int(t == "reactor_level") for t in gym_env.TRANSMITTERS]
    assert env.observation_space.contains(obs)
    env.close()
