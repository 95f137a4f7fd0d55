"""docs/examples: the user-written supervisor runs over two scenarios through the public
protocol, as its docstring says, and does what it claims."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "docs" / "examples" / "my_supervisor.py"


def _example():
    spec = importlib.util.spec_from_file_location("my_supervisor", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_my_supervisor_over_two_scenarios():
    """A1 (the baseline rides it out): whatever it does on an alarm, the plant stays in
    constraint. S1 (the baseline trips on reactor pressure at about 5.6 h): it switches a
    protection on and the plant holds."""
    from scenarios.campaign import BENCHMARK
    from scenarios.configs import config
    from scenarios.episode import run_supervised_episode
    from scenarios.model import load_suite

    suite = load_suite(BENCHMARK)
    sup = _example().ProtectOnAlarm()
    a1 = run_supervised_episode(suite.scenario("A1"), 1, config("scripted-oracle"), horizon_h=12.0, supervisor=sup)
    s1 = run_supervised_episode(suite.scenario("S1"), 1, config("scripted-oracle"), horizon_h=12.0, supervisor=sup)
    assert a1.success and not a1.trip and a1.supervisor_faults == 0 and a1.invocations >= 1
    assert s1.success and s1.accepted_actions >= 1 and not s1.trip
    assert s1.invocations >= 1 and s1.supervisor_faults == 0


def test_the_example_is_a_script_that_stands_alone():
    """It is importable without running anything (its loop is under ``__main__``) and
    imports only the public protocol at the top."""
    text = EXAMPLE.read_text()
    assert "if __name__ == \"__main__\":" in text
    proc = subprocess.run([sys.executable, "-c", f"import runpy; runpy.run_path({str(EXAMPLE)!r})"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout == "", proc.stderr


def test_the_mcp_client_example_runs_as_a_script():
    """docs/examples/mcp_client.py: the SDK's client drives an episode served by `tep-asm
    mcp` over stdio, as docs/plugging-in.md shows; the server writes the episode's line."""
    script = ROOT / "docs" / "examples" / "mcp_client.py"
    proc = subprocess.run([sys.executable, str(script), "A1", "1", "2.5"], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout.strip().splitlines()[-1]
    assert out.startswith("A1: tripped False, 1 invocations") and "episode written to" in out
    episode = Path(out.rsplit(" ", 1)[-1])
    assert (episode / "episodes.jsonl").read_text().count("\n") == 1


def test_the_gym_agent_example_runs_as_a_script():
    """docs/examples/gym_agent.py: two agents over A1 and S1 through gymnasium.make; the
    rule agent keeps both in constraint, as my_supervisor.py's rule does in process."""
    script = ROOT / "docs" / "examples" / "gym_agent.py"
    proc = subprocess.run([sys.executable, str(script), "6"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert [line.split(":")[0] for line in lines] == ["A1 protect-on-alarm", "A1 random", "S1 protect-on-alarm",
                                                      "S1 random"]
    assert all("in constraint True" in line for line in lines if "protect-on-alarm" in line)
