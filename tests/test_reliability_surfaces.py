"""Fault injection on the surfaces beyond the campaign (docs/reliability.md): the MCP
server, the Gymnasium environment, the dask scheduler, the studies, the response cache's
check. The same promises as the campaign's: one line naming what is wrong and a non-zero
exit for bad input, no finished episode lost, nothing that hangs."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from scenarios.campaign import BENCHMARK, BENCHMARK_V2, FROZEN_MANIFESTS
from scenarios.cli import main
from scenarios.model import CampaignError, load_suite
from tep_casadi import tags
from test_reliability import ROOT, _listing, _suite, _text

MCP_OUT_TIMEOUT_S = 15.0  # the longest a refused or interrupted process may take to end


def _run(argv: list[str], capsys) -> tuple[int, list[str]]:
    """``tep-asm ARGV`` in process: its exit code and its stderr lines."""
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.fixture
def no_stdio(monkeypatch):
    """``tep-asm mcp`` in process without a client: a server that would start records
    that it started instead of reading the test's stdin."""
    from scenarios import mcp_server

    started = []

    class Recorder:
        def __init__(self, task) -> None:
            self.task = task

        def run(self, transport: str) -> None:
            started.append(self.task)

    monkeypatch.setattr(mcp_server, "build_server", Recorder)
    return started


# --- a raw MCP client over stdio (newline-delimited JSON-RPC), for real processes ------------
class RawClient:
    """``tep-asm mcp ARGS`` as a child process, spoken to line by line: the test holds its
    pid, so it can signal the server while a client is connected."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "mcp", *args], cwd=ROOT,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self._id = 0

    def _send(self, message: dict) -> None:
        self.proc.stdin.write(json.dumps(message) + "\n")
        self.proc.stdin.flush()

    def request(self, method: str, params: dict) -> dict:
        self._id += 1
        self._send({"jsonrpc": "2.0", "id": self._id, "method": method, "params": params})
        while True:
            line = self.proc.stdout.readline()
            assert line, f"the server ended: {self.proc.stderr.read()}"
            msg = json.loads(line)
            if msg.get("id") == self._id:
                return msg

    def connect(self) -> dict:
        init = self.request("initialize", {"protocolVersion": "2025-06-18", "capabilities": {},
                                           "clientInfo": {"name": "raw-test-client", "version": "0"}})
        self._send({"jsonrpc": "2.0", "method": "notifications/initialized"})
        return init

    def tool(self, name: str, **arguments) -> dict:
        result = self.request("tools/call", {"name": name, "arguments": arguments})["result"]
        assert not result.get("isError"), result
        return json.loads(result["content"][0]["text"])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


# --- 1. an --out that cannot be made ---------------------------------------------------------
def _unmakeable(tmp: Path, kind: str) -> str:
    if kind == "under a file":
        return str(_text(tmp / "plain.txt", "x") / "sub")
    return "/proc/tep-asm-cannot-be-here"  # procfs makes no directory for anyone


@pytest.mark.parametrize("kind", ["under a file", "in /proc"])
@pytest.mark.parametrize("command", ["mcp", "campaign", "study detection", "study detection --matrix"])
def test_an_out_that_cannot_be_made_is_one_line_before_anything_runs(tmp_path, capsys, no_stdio, command, kind):
    out = _unmakeable(tmp_path, kind)
    argv = {"mcp": ["mcp", "--scenario", "S1", "--horizon-h", "2.5", "--out", out],
            "campaign": ["campaign", "--config", "baseline", "--out", out, "--unfrozen", "--workers", "1",
                         "--suite", str(_suite(tmp_path / "s.json"))],
            "study detection": ["study", "detection", "--out", out],
            "study detection --matrix": ["study", "detection", "--matrix", "--out", out]}[command]
    before = _listing(tmp_path)
    code, err = _run(argv, capsys)
    assert code == 2 and len(err) == 1 and "--out" in err[0], err
    assert not no_stdio, "the server started"
    assert _listing(tmp_path) == before


@pytest.fixture
def studies_refused(monkeypatch):
    """Every study's work replaced by ``Started``: an --out checked only after the work
    shows as an exception, without running the study."""
    from scenarios.studies import counterfactual, shadow_step, soundness
    from scenarios.studies import validator as study

    def started(*args, **kw):
        raise Started()

    for module, name in ((study, "validator_study"), (counterfactual, "counterfactual_study"),
                         (soundness, "campaign_study"), (soundness, "stress_study"),
                         (shadow_step, "shadow_step_study")):
        monkeypatch.setattr(module, name, started)


@pytest.mark.parametrize("kind", ["under a file", "in /proc"])
@pytest.mark.parametrize("command", ["study validator", "study validator --counterfactual", "study soundness",
                                     "study soundness --stress", "study shadow-step"])
def test_a_study_out_that_cannot_be_made_is_one_line_before_the_study_runs(tmp_path, tmp_path_factory, capsys,
                                                                           studies_refused, command, kind):
    from report_support import tiny_campaigns

    scripted = str(tiny_campaigns(tmp_path_factory)["scripted"])
    out = _unmakeable(tmp_path, kind)
    argv = {"study validator": ["study", "validator", "--campaign", scripted, "--out", out],
            "study validator --counterfactual": ["study", "validator", "--counterfactual", "--campaign", scripted,
                                                 "--out", out],
            "study soundness": ["study", "soundness", "--campaign", scripted, "--out", out],
            "study soundness --stress": ["study", "soundness", "--stress", "3", "--out", out],
            "study shadow-step": ["study", "shadow-step", "--campaign", scripted, "--out", out]}[command]
    before = _listing(tmp_path)
    code, err = _run(argv, capsys)
    assert code == 2 and len(err) == 1 and "--out" in err[0] and "cannot create" in err[0], err
    assert _listing(tmp_path) == before


# --- 2. two servers on one --out ------------------------------------------------------------
def test_a_second_mcp_server_on_the_same_out_is_refused_and_the_first_keeps_its_episode(tmp_path):
    out = tmp_path / "episode"
    first = RawClient("--scenario", "A1", "--config", "scripted-oracle", "--horizon-h", "2.5", "--out", str(out))
    try:
        first.connect()
        assert not first.tool("status")["finished"]
        second = subprocess.run([sys.executable, "-m", "scenarios.cli", "mcp", "--scenario", "A1", "--config",
                                 "scripted-oracle", "--horizon-h", "2.5", "--out", str(out)], cwd=ROOT,
                                stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120)
        err = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(err) == 1, second.stderr
        assert "locked" in err[0] and f'"pid": {first.proc.pid}' in err[0]
        done = first.tool("propose", action={"kind": "none"}, diagnosis="none")  # 2.5 h: one call, at 2 h
        assert done["finished"]
        first.proc.stdin.close()
        assert first.proc.wait(timeout=60) == 0
    finally:
        first.close()
    line = json.loads((out / "episodes.jsonl").read_text())
    assert line["scenario"] == "A1" and line["hours_simulated"] == 2.5
    assert sorted(p.name for p in out.iterdir()) == ["episode.log.jsonl", "episodes.jsonl", "supervisor.json"]


# --- 3. a scheduler that accepts and never answers ------------------------------------------
class MuteListener:
    """A loopback TCP listener that accepts every connection and never writes a byte."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.port = self.sock.getsockname()[1]
        self.accepted_at: list[float] = []
        self._held: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.accepted_at.append(time.monotonic())
            self._held.append(conn)

    def close(self) -> None:
        self.sock.close()
        for c in self._held:
            c.close()


def test_a_scheduler_that_never_answers_is_one_line_and_exit_2_within_15_s(tmp_path):
    pytest.importorskip("distributed")
    listener = MuteListener()
    out = tmp_path / "run"
    try:
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "campaign", "--config", "baseline", "--out",
                               str(out), "--unfrozen", "--suite", str(_suite(tmp_path / "s.json")), "--scheduler",
                               f"tcp://127.0.0.1:{listener.port}"], cwd=ROOT, capture_output=True, text=True,
                              timeout=60)
        ended = time.monotonic()
    finally:
        listener.close()
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert f"tcp://127.0.0.1:{listener.port}" in err[0] and "no dask scheduler answered" in err[0]
    assert listener.accepted_at, "the campaign never connected"
    waited = ended - listener.accepted_at[0]
    print(f"ended {waited:.1f} s after the listener accepted, {ended - t0:.1f} s after launch")
    assert waited <= MCP_OUT_TIMEOUT_S
    assert not out.exists()


# --- 4. SIGINT to a server with a client connected ------------------------------------------
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_mcp_server_ends_in_one_line_leaving_nothing(tmp_path, sig):
    out = tmp_path / "episode"
    client = RawClient("--scenario", "S1", "--horizon-h", "6", "--out", str(out))
    try:
        client.connect()
        assert client.tool("status")["invocation"] == 1  # a client connected, mid-episode
        t0 = time.monotonic()
        client.proc.send_signal(sig)
        code = client.proc.wait(timeout=60)
        waited = time.monotonic() - t0
        err = client.proc.stderr.read().strip().splitlines()
    finally:
        client.close()
    print(f"{signal.Signals(sig).name}: ended {waited:.2f} s after the signal, exit {code}")
    assert waited <= MCP_OUT_TIMEOUT_S
    assert code == 128 + sig and len(err) == 1 and "interrupted" in err[0], err
    assert not out.exists()  # the episode had not ended: nothing of it, and no lock left


# --- 5. the MCP server's seed ---------------------------------------------------------------
@pytest.mark.parametrize("seed", ["0", "-1", str(2**32)])
def test_an_mcp_seed_outside_1_to_2_32_is_one_line(capsys, no_stdio, seed):
    code, err = _run(["mcp", "--scenario", "S1", "--seed", seed], capsys)
    assert code == 2 and len(err) == 1 and "--seed" in err[0], err
    assert not no_stdio


# --- 6. a horizon with no supervisor call in it ---------------------------------------------
@pytest.mark.parametrize("horizon", ["0.0001", "1"])  # below one scan; an hour with no alarm before the 2-h check
def test_an_mcp_horizon_without_a_supervisor_call_is_refused_writing_nothing(tmp_path, capsys, no_stdio, horizon):
    out = tmp_path / "episode"
    code, err = _run(["mcp", "--scenario", "A1", "--horizon-h", horizon, "--out", str(out)], capsys)
    assert code == 2 and len(err) == 1 and "--horizon-h" in err[0], err
    assert not no_stdio and not out.exists()


# --- 7. a what-if outside the validated range -----------------------------------------------
@pytest.mark.parametrize("value", [31.0, 1e308, -5.0])
def test_a_what_if_outside_the_range_is_the_structured_error_and_costs_nothing(value):
    from asm.interface import WHAT_IF_CALLS
    from scenarios.configs import config
    from scenarios.mcp_server import SupervisoryTask

    task = SupervisoryTask(load_suite(BENCHMARK).scenario("S1"), 1, config("scripted"), 2.5)
    out = task.what_if({"kind": "setpoint", "setpoint": "production_rate", "value": value})
    t = tags.SETPOINTS["production_rate"]
    assert out.error == "out_of_range" and f"[{t.range_low:g}, {t.range_high:g}]" in out.detail
    assert out.what_if_left == WHAT_IF_CALLS and task.status().what_if_left == WHAT_IF_CALLS


def test_a_whatif_command_outside_the_range_is_one_line(capsys):
    action = json.dumps({"kind": "setpoint", "setpoint": "production_rate", "value": 31})
    code, err = _run(["whatif", "--scenario", "S1", "--at", "3", "--action", action], capsys)
    assert code == 2 and len(err) == 1 and "--action" in err[0] and "production_rate" in err[0], err


# --- 8. a suite that is not text ------------------------------------------------------------
BINARY = bytes(range(256)) * 4


def _binary(tmp: Path) -> str:
    path = tmp / "binary.json"
    path.write_bytes(BINARY)
    return str(path)


@pytest.mark.parametrize("command", ["campaign", "calibrate", "mcp", "study soundness", "study detection"])
def test_a_suite_that_is_not_utf8_is_one_line(tmp_path, capsys, no_stdio, command):
    suite = _binary(tmp_path)
    argv = {"campaign": ["campaign", "--config", "baseline", "--out", str(tmp_path / "out"), "--suite", suite],
            "calibrate": ["calibrate", "--workers", "1", "--suite", suite],
            "mcp": ["mcp", "--scenario", "S1", "--suite", suite],
            "study soundness": ["study", "soundness", "--stress", "1", "--workers", "1", "--suite", suite, "--out",
                                str(tmp_path / "out")],
            "study detection": ["study", "detection", "--workers", "1", "--suite", suite, "--out",
                                str(tmp_path / "out")]}[command]
    before = _listing(tmp_path)
    code, err = _run(argv, capsys)
    assert code == 2 and len(err) == 1 and "UTF-8" in err[0] and "binary.json" in err[0], err
    assert _listing(tmp_path) == before


def test_the_gym_constructor_names_a_suite_that_is_not_utf8(tmp_path):
    from scenarios.gym_env import SupervisoryEnv

    with pytest.raises(ValueError) as err:
        SupervisoryEnv(suite=_binary(tmp_path))
    assert type(err.value) is ValueError and "UTF-8" in str(err.value) and "\n" not in str(err.value)


# --- 9. fault magnitudes and estimator failures ---------------------------------------------
def _v2_suite(path: Path, edit) -> Path:
    suite = json.loads(BENCHMARK_V2.read_text())
    suite.update(name="reliability-v2", seeds=[1])
    suite["scenarios"] = [s for s in suite["scenarios"] if s["id"] in ("M1", "M2", "R1")]
    edit(suite)
    path.write_text(json.dumps(suite))
    return path


def _fault(sid: str, magnitude: float):
    def edit(suite) -> None:
        next(s for s in suite["scenarios"] if s["id"] == sid)["faults"][0]["magnitude"] = magnitude
    return edit


RP_SPAN = tags.XMEAS["reactor_pressure"].span


@pytest.mark.parametrize("sid, magnitude", [
    ("M2", 1e300), ("M2", -1e300), ("M2", 1e31), ("M2", RP_SPAN * 1.01),  # a bias, kPa
    ("M1", 1e300), ("M1", -RP_SPAN * 2),  # a drift, kPa per hour
    ("R1", 1e300),  # a stuck valve: its magnitude is unused, and bounded all the same
])
def test_a_fault_magnitude_beyond_its_tags_span_is_refused_by_the_suite_check(tmp_path, capsys, sid, magnitude):
    path = _v2_suite(tmp_path / "s.json", _fault(sid, magnitude))
    with pytest.raises(CampaignError, match="span"):
        load_suite(path)
    code, err = _run(["campaign", "--config", "scripted", "--out", str(tmp_path / "out"), "--unfrozen",
                      "--suite", str(path)], capsys)
    assert code == 2 and len(err) == 1 and "span" in err[0] and not (tmp_path / "out").exists(), err


def test_a_fault_magnitude_of_one_span_is_accepted_and_the_frozen_suites_are_unchanged(tmp_path):
    load_suite(_v2_suite(tmp_path / "s.json", _fault("M2", -RP_SPAN)))
    from scenarios.campaign import load_frozen

    from scenarios.campaign import BENCHMARK_V3

    for path in (BENCHMARK, BENCHMARK_V2, BENCHMARK_V3):
        suite = load_suite(path)
        assert suite.sha256() == load_frozen(suite.name).sha256, path
    assert set(FROZEN_MANIFESTS) == {"tep-asm-benchmark-v1", "tep-asm-benchmark-v2", "tep-asm-benchmark-v3"}


# the EKF updates once a 36-s scan (100 an hour); S1's first supervisor call is at 2 h
@pytest.mark.parametrize("config_name, calls", [("scripted", 150), ("scripted", 250), ("scripted-bias", 250)])
def test_an_estimator_failure_is_the_episodes_recorded_failure(monkeypatch, tmp_path, config_name, calls):
    """The EKF's projection raising (as OSQP did for a 1e300-kPa bias) ends the episode
    there: a result that says so, not an exception out of the campaign, and the
    invocations finished before it still logged."""
    from osqp.interface import OSQPException

    from estimation import ekf
    from scenarios.configs import config
    from scenarios.episode import run_episode

    n_calls, calls = calls, {"n": 0}
    update = ekf.PlantEKF.update

    def failing(self, *args, **kw):
        calls["n"] += 1
        if calls["n"] > n_calls:  # before the first supervisor call, or after it
            raise OSQPException(1)
        return update(self, *args, **kw)

    monkeypatch.setattr(ekf.PlantEKF, "update", failing)
    scenario = load_suite(BENCHMARK).scenario("S1")
    log = tmp_path / "log.jsonl"
    result = run_episode(scenario, 1, config(config_name), 6.0, log_path=log)
    assert not result.success and not result.trip and result.estimator_failure
    assert "OSQPException" in result.estimator_failure
    assert abs(result.hours_simulated - n_calls / 100) < 0.05
    line = json.loads(result.to_json())
    assert line["estimator_failure"] == result.estimator_failure
    logged = [json.loads(x)["time_h"] for x in log.read_text().splitlines()] if log.exists() else []
    assert logged == ([2.0] if n_calls > 200 else []), logged
    assert result.invocations == len(logged)


# --- 10. --workers bounded ------------------------------------------------------------------
class Started(Exception):
    """Work began that a refusal should have stopped."""


@pytest.fixture
def no_work(monkeypatch):
    """The commands' work, replaced by a refusal to start: a bound checked too late
    shows as ``Started``, without forking the pool it would have forked."""
    from scenarios import calibrate, campaign
    from scenarios.report import build
    from scenarios.studies import counterfactual, isolation, soundness

    def started(*args, **kw):
        raise Started()

    for module, name in ((campaign, "worker_pool"), (calibrate, "calibrate"), (build, "build_report"),
                         (soundness, "stress_study"), (isolation, "matrix"), (counterfactual, "counterfactual_study"),
                         (counterfactual, "check_campaign")):
        monkeypatch.setattr(module, name, started)


@pytest.mark.parametrize("command", ["campaign", "calibrate", "report", "study soundness", "study detection",
                                     "study validator --counterfactual", "quickstart"])
def test_more_workers_than_the_machine_can_run_is_one_line(tmp_path, capsys, no_work, command):
    from scenarios.campaign import max_workers

    many = str(max_workers() + 1)
    suite = str(_suite(tmp_path / "s.json"))
    out = str(tmp_path / "out")
    argv = {"campaign": ["campaign", "--config", "baseline", "--out", out, "--unfrozen", "--workers", many,
                         "--suite", suite],
            "calibrate": ["calibrate", "--workers", many, "--suite", suite],
            "report": ["report", str(tmp_path), "--out", out, "--workers", many],
            "study soundness": ["study", "soundness", "--stress", "1", "--workers", many, "--out", out],
            "study detection": ["study", "detection", "--matrix", "--workers", many, "--out", out],
            "study validator --counterfactual": ["study", "validator", "--campaign", str(tmp_path),
                                                 "--counterfactual", "--workers", many],
            "quickstart": ["quickstart", "--out", out, "--workers", many, "--suite", suite, "--unfrozen"]}[command]
    before = _listing(tmp_path)
    code, err = _run(argv, capsys)
    assert code == 2 and len(err) == 1 and "--workers" in err[0] and f"at most {max_workers()}" in err[0], err
    assert _listing(tmp_path) == before


def test_the_workers_bound_is_a_small_multiple_of_the_cores():
    from scenarios.campaign import WORKERS_PER_CPU, max_workers

    assert max_workers() == WORKERS_PER_CPU * (os.cpu_count() or 1) and 2 <= WORKERS_PER_CPU <= 8


# --- 11. the response cache's check ---------------------------------------------------------
def _entry(root: Path, n: int = 0) -> str:
    from asm.llm.cache import Entry, ResponseStore, canonical_request, request_key

    canonical = canonical_request("openrouter", "/chat/completions", json.dumps({"n": n}).encode(), 0)
    key = request_key(canonical)
    ResponseStore(root).put(key, canonical, Entry(key, 200, "application/json", b'{"ok": true}', 0.1))
    return key


def _moved(root: Path) -> str:
    key = _entry(root, 1)
    wrong = root / ("00" if key[:2] != "00" else "01")
    wrong.mkdir(exist_ok=True)
    for suffix in (".json", ".body"):
        (root / key[:2] / f"{key}{suffix}").rename(wrong / f"{key}{suffix}")
    return key


def _stray(root: Path) -> str:
    key = _entry(root, 2)
    (root / key[:2] / "zz.json").write_text("{}")
    return "zz"


def _a_directory(root: Path, n: int, suffix: str) -> str:
    """An entry whose ``suffix`` file is replaced by a directory of that name."""
    key = _entry(root, n)
    part = root / key[:2] / f"{key}{suffix}"
    part.unlink()
    part.mkdir()
    return key


def _body_a_directory(root: Path) -> str:
    return _a_directory(root, 3, ".body")


def _meta_a_directory(root: Path) -> str:
    return _a_directory(root, 4, ".json")


@pytest.mark.parametrize("damage", [_moved, _stray, _body_a_directory, _meta_a_directory])
def test_cache_verify_finds_misplaced_stray_and_unreadable_entries_and_repair_removes_them(tmp_path, capsys, damage):
    root = tmp_path / "cache"
    _entry(root)
    bad = damage(root)
    code, lines = _run(["cache", "verify", str(root)], capsys)
    assert code == 1, lines
    code, _ = _run(["cache", "verify", str(root), "--repair"], capsys)
    assert code == 0 and not [p for p in root.rglob(f"{bad}.*")]
    code, _ = _run(["cache", "verify", str(root)], capsys)
    assert code == 0


def test_cache_verify_refuses_a_directory_that_is_not_a_cache(capsys):
    code, err = _run(["cache", "verify", str(ROOT / "scenarios")], capsys)
    assert code == 2 and len(err) == 1 and "not a response cache" in err[0], err


# --- 12. the validator study's temperature floor --------------------------------------------
@pytest.mark.parametrize("floor", ["nan", "inf", "-1000"])
def test_a_temperature_floor_that_is_not_a_floor_is_one_line(tmp_path, capsys, floor):
    code, err = _run(["study", "validator", "--campaign", str(tmp_path), "--temperature-floor", floor], capsys)
    assert code == 2 and len(err) == 1 and "--temperature-floor" in err[0], err


# --- 13.-15. the Gymnasium environment's arguments ------------------------------------------
@pytest.mark.parametrize("weights", [{"margin": 1}, (1, 2, 3, 4), 5])
def test_reward_weights_that_are_not_reward_weights_are_refused_at_the_constructor(weights):
    from scenarios.gym_env import SupervisoryEnv

    with pytest.raises(ValueError, match="reward_weights") as err:
        SupervisoryEnv(scenario="A1", horizon_h=2.5, reward_weights=weights)
    assert "\n" not in str(err.value)


@pytest.fixture(scope="module")
def env():
    from scenarios.gym_env import SupervisoryEnv

    return SupervisoryEnv(scenario="A1", horizon_h=2.5)


@pytest.mark.parametrize("seed", [np.int64(5), np.int32(5), np.uint32(5)])
def test_a_numpy_integer_seed_is_taken_at_reset_as_at_the_constructor(env, seed):
    obs, info = env.reset(seed=seed)
    assert info["seed"] == 5 and type(info["seed"]) is int and env.seed_used == 5
    plain, _ = env.reset(seed=5)
    assert all(np.array_equal(obs[k], plain[k]) for k in obs)


@pytest.mark.parametrize("options", [["scenario"], 5, "scenario", ("scenario", "A1")])
def test_reset_options_that_are_not_a_mapping_are_a_value_error_naming_them(env, options):
    with pytest.raises(ValueError, match="options") as err:
        env.reset(options=options)
    assert "\n" not in str(err.value)
