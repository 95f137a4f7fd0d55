"""Self-test of the fake provider: raw HTTP behaviour via urllib, then one SDK round trip each."""

from __future__ import annotations

import http.client
import json
import time
import urllib.error
import urllib.request

import pytest
from fake_provider import (
    FakeProvider,
    Reply,
    anthropic_error,
    anthropic_message,
    anthropic_text,
    anthropic_thinking,
    anthropic_tool_use,
    openai_completion,
    openai_error,
    openai_tool_call,
)


def _post(url: str, body: dict | None = None, timeout: float = 2.0, **headers: str) -> tuple[int, bytes]:
    data = json.dumps(body or {}).encode()
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json", **headers})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_queue_order_and_seen() -> None:
    with FakeProvider([Reply(200, {"n": 1})]) as fp:
        fp.push(Reply(201, b"raw", headers=(("X-Extra", "yes"),)))
        assert fp.url.startswith("http://127.0.0.1:") and not fp.url.endswith("/")
        assert _post(fp.url + "/v1/messages", {"a": 1}, X_Api_Key="k") == (200, b'{"n": 1}')
        assert _post(fp.url + "/api/v1/chat/completions", {"b": 2}) == (201, b"raw")
    first, second = fp.seen
    assert (first.method, first.path, first.json()) == ("POST", "/v1/messages", {"a": 1})
    assert first.headers["x_api_key"] == "k" and first.headers["content-type"] == "application/json"
    assert second.path == "/api/v1/chat/completions" and second.body == b'{"b": 2}'


def test_exhausted_and_responder() -> None:
    with FakeProvider() as fp:
        status, body = _post(fp.url + "/v1/messages")
    assert status == 500 and json.loads(body)["error"]["type"] == "fake_provider_exhausted"
    with FakeProvider(responder=lambda s: Reply(200, {"echo": s.json()})) as fp:
        assert _post(fp.url + "/x", {"q": 3}) == (200, b'{"echo": {"q": 3}}')


def test_delay() -> None:
    with FakeProvider([Reply(200, {}, delay_s=0.15), Reply(200, {}, delay_s=5.0)]) as fp:
        t0 = time.monotonic()
        assert _post(fp.url)[0] == 200
        assert time.monotonic() - t0 >= 0.15
        with pytest.raises((TimeoutError, urllib.error.URLError)):
            _post(fp.url, timeout=0.1)
        t0 = time.monotonic()
    assert time.monotonic() - t0 < 1.0  # exit does not wait for the sleeping handler


def test_reset_is_a_connection_error() -> None:
    with FakeProvider([Reply(reset=True), Reply(200, {"ok": True})]) as fp:
        with pytest.raises((ConnectionError, http.client.RemoteDisconnected, urllib.error.URLError)):
            _post(fp.url)
        assert _post(fp.url) == (200, b'{"ok": true}')  # the server itself survives


def test_truncate_is_an_incomplete_read() -> None:
    with FakeProvider([Reply(200, b"0123456789", truncate_to=4)]) as fp:
        req = urllib.request.Request(fp.url, data=b"{}")
        with urllib.request.urlopen(req, timeout=2) as r:
            assert r.headers["Content-Length"] == "10"
            with pytest.raises(http.client.IncompleteRead) as e:
                r.read()
    assert e.value.partial == b"0123"


def test_builders_parse_strictly_in_sdks() -> None:
    """Strict response validation proves the builders carry every required field."""
    anthropic = pytest.importorskip("anthropic")
    openai = pytest.importorskip("openai")
    blocks = [anthropic_thinking("hmm", "sig"), anthropic_text("hi"), anthropic_tool_use("tu_1", "f", {"x": 1})]
    tool_call = openai_tool_call("call_1", "f", {"x": 1})
    with FakeProvider([Reply(200, anthropic_message(blocks, stop_reason="tool_use")),
                       Reply(200, openai_completion(None, [tool_call], "tool_calls", reasoning="r",
                                                    reasoning_details=[{"type": "reasoning.text", "text": "r"}],
                                                    usage={"cost": 0.01}))]) as fp:
        m = anthropic.Anthropic(api_key="k", base_url=fp.url, max_retries=0, _strict_response_validation=True)\
            .messages.create(model="claude-sonnet-5", max_tokens=10, messages=[{"role": "user", "content": "hi"}])
        c = openai.OpenAI(api_key="k", base_url=fp.url + "/v1", max_retries=0, _strict_response_validation=True)\
            .chat.completions.create(model="m", messages=[{"role": "user", "content": "hi"}])
    assert [b.type for b in m.content] == ["thinking", "text", "tool_use"]
    assert m.content[0].signature == "sig" and m.content[2].input == {"x": 1} and m.usage.input_tokens == 100
    msg = c.choices[0].message
    assert msg.tool_calls[0].function.arguments == '{"x": 1}' and msg.reasoning == "r"
    assert c.usage.total_tokens == 120 and c.usage.cost == 0.01


def test_anthropic_sdk_round_trip() -> None:
    anthropic = pytest.importorskip("anthropic")
    with FakeProvider([Reply(200, anthropic_message([anthropic_text("hello")]))]) as fp:
        client = anthropic.Anthropic(api_key="k", base_url=fp.url, max_retries=0)
        m = client.messages.create(model="claude-sonnet-5", max_tokens=10, messages=[{"role": "user", "content": "hi"}])
    assert m.content[0].text == "hello"
    assert fp.seen[0].path == "/v1/messages" and fp.seen[0].headers["authorization"] == "Bearer k"
    assert fp.seen[0].headers["anthropic-version"]  # this SDK sends the key as a Bearer token
    assert fp.seen[0].json()["messages"] == [{"role": "user", "content": "hi"}]


def test_openai_sdk_round_trip() -> None:
    openai = pytest.importorskip("openai")
    with FakeProvider([Reply(200, openai_completion("hello"))]) as fp:
        client = openai.OpenAI(api_key="k", base_url=fp.url + "/v1", max_retries=0)
        c = client.chat.completions.create(model="m", messages=[{"role": "user", "content": "hi"}])
    assert c.choices[0].message.content == "hello"
    assert fp.seen[0].path == "/v1/chat/completions" and fp.seen[0].headers["authorization"] == "Bearer k"


def test_anthropic_sdk_retries_429() -> None:
    anthropic = pytest.importorskip("anthropic")
    with FakeProvider([anthropic_error(429, "rate_limit_error", "slow down", ("retry-after-ms", "5")),
                       Reply(200, anthropic_message([anthropic_text("ok")]))]) as fp:
        client = anthropic.Anthropic(api_key="k", base_url=fp.url, max_retries=2)
        t0 = time.monotonic()
        m = client.messages.create(model="claude-sonnet-5", max_tokens=10, messages=[{"role": "user", "content": "hi"}])
    assert m.content[0].text == "ok" and len(fp.seen) == 2
    assert time.monotonic() - t0 < 0.5  # retry-after-ms was honoured, not the default backoff


def test_openai_error_shape() -> None:
    r = openai_error(429, "busy", (("retry-after", "1"),))
    assert r.status == 429 and r.headers == (("retry-after", "1"),)
    assert r.body == {"error": {"message": "busy", "type": "rate_limit_error", "code": 429}}
