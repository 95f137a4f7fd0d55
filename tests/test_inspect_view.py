"""The log a user opens in inspect's own viewer shows each invocation's what-if result: an
episode of the inspect task, run through inspect's mock provider (one what-if call, then a
decision), served by ``inspect view`` and opened in headless Chromium at the sample's
messages, whose page must show the outcome the what-if tool returned."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from urllib.parse import quote

import pytest

pytest.importorskip("inspect_ai")

from inspect_ai import eval as inspect_eval  # noqa: E402
from inspect_ai.model import ChatMessageTool, ModelOutput, ModelUsage, get_model  # noqa: E402
from selenium.common.exceptions import TimeoutException  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from scenarios.inspect_log import LOG_STORE_KEY  # noqa: E402
from tep_asm.tasks import benchmark_v2  # noqa: E402
# the report viewer's browser, with its rule: skip without Chromium, fail if CI requires it
from test_report_viewer import _browser  # noqa: E402

# usage on every output, so the mock provider never counts tokens with tiktoken (a download)
USAGE = ModelUsage(input_tokens=10, output_tokens=5, total_tokens=15)


def _policy(input, tools, tool_choice, config):
    if isinstance(input[-1], ChatMessageTool):
        out = ModelOutput.from_content("mockllm", json.dumps({"diagnosis": "sensor_fault", "action": {"kind": "none"}}))
    elif tool_choice != "none":
        out = ModelOutput.for_tool_call("mockllm", "what_if",
                                        {"action": {"kind": "activate", "component": "overrides"}})
    else:
        out = ModelOutput.from_content("mockllm", json.dumps({"diagnosis": "unknown", "action": {"kind": "none"}}))
    out.usage = USAGE
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_until_serving(url: str, server: subprocess.Popen, output: Path, timeout_s: float = 60.0) -> None:
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # loopback, whatever proxy is set
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert server.poll() is None, f"inspect view exited {server.returncode}: {output.read_text()[-2000:]}"
        try:
            with opener.open(url, timeout=5):
                return
        except OSError:
            time.sleep(0.5)
    pytest.fail(f"inspect view did not answer on {url} in {timeout_s:.0f} s: {output.read_text()[-2000:]}")


def test_inspect_view_shows_the_what_if_result(tmp_path):
    # the task object, not its registry name, which the source tree's egg-info hides under pytest
    log = inspect_eval(benchmark_v2(horizon_h=2.5), model=get_model("mockllm/model", custom_outputs=_policy),
                       sample_id="M1_seed1", log_dir=str(tmp_path / "logs"), display="none")[0]
    assert log.status == "success", log.error
    sample = log.samples[0]
    (use,) = [use for entry in sample.store[LOG_STORE_KEY] for attempt in entry["attempts"]
              for turn in attempt["transcript"]["turns"] for use in turn["tool_uses"] if use["name"] == "what_if"]
    assert not use["is_error"], use["result"]
    # the viewer draws the result as a key/value tree, numbers with at most five decimals in
    # the browser's locale; pct_g_end with its value is on the page only as the tool's result
    value = f"{json.loads(use['result'])['pct_g_end']:.5f}".rstrip("0").rstrip(".")
    number = re.escape(value).replace(r"\.", "[.,]")
    shown = re.compile(rf"pct_g_end:\s*{number}\b")

    port = _free_port()
    output = tmp_path / "inspect-view.log"
    with output.open("w") as out:
        server = subprocess.Popen([sys.executable, "-m", "inspect_ai", "view", "start", "--log-dir",
                                   str(tmp_path / "logs"), "--host", "127.0.0.1", "--port", str(port)],
                                  stdout=out, stderr=subprocess.STDOUT)
    try:
        root = f"http://127.0.0.1:{port}/"
        _wait_until_serving(root, server, output)
        driver = _browser(tmp_path)
        try:
            # the viewer's hash route to a sample's messages tab: /logs/<file>/samples/sample/<id>/<epoch>/<tab>
            driver.get(f"{root}#/logs/{quote(Path(log.location).name)}/samples/sample/{quote(str(sample.id))}"
                       f"/{sample.epoch}/messages")

            def page_text() -> str:
                return driver.find_element(By.TAG_NAME, "body").text

            try:
                WebDriverWait(driver, 60, poll_frequency=0.5).until(lambda _: shown.search(page_text()))
            except TimeoutException:
                pass
            text = page_text()
            assert shown.search(text), f"{shown.pattern!r} is not on the page, which ends: {text[-1500:]!r}"
        finally:
            driver.quit()
    finally:
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
