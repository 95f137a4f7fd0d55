"""The response cache: content addressing, record and replay, atomic and parallel-safe,
a replay miss names its key and episode and touches no network."""

from __future__ import annotations

import json
import threading

import pytest

from asm.llm.cache import MARKER, CacheMiss, CacheMode, Entry, ResponseStore, canonical_request, request_key
from fake_provider import FakeProvider, Reply, anthropic_message, anthropic_text, openai_completion, openai_error
from llm_support import decision_text, request, supervisor


@pytest.fixture(autouse=True)
def keys(monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", "sk-ant-test")
    monkeypatch.setenv("OPENROUTER_API_KEY", "sk-or-test")


def test_key_is_canonical_and_replicate_counts():
    a = canonical_request("anthropic", "/v1/messages", b'{"b": 1, "a": [1, 2]}', 0)
    b = canonical_request("anthropic", "/v1/messages", b'{"a":[1,2],"b":1}', 0)
    assert a == b and request_key(a) == request_key(b)  # formatting and key order do not matter
    assert request_key(canonical_request("anthropic", "/v1/messages", b'{"a":[1,2],"b":1}', 1)) != request_key(a)
    assert request_key(canonical_request("openrouter", "/v1/messages", b'{"a":[1,2],"b":1}', 0)) != request_key(a)
    assert json.loads(a) == {"provider": "anthropic", "endpoint": "/v1/messages", "body": {"a": [1, 2], "b": 1},
                             "replicate": 0}


def test_record_then_replay_without_network(tmp_path):
    body = anthropic_message([anthropic_text(decision_text())])
    with FakeProvider([Reply(body=body)]) as fp:
        recorded = supervisor("sonnet5-high", fp.url, tmp_path, CacheMode.RECORD, max_tokens=2000).propose(request())
    assert len(fp.seen) == 1
    bodies = list(tmp_path.glob("*/*.body"))
    assert len(bodies) == 1 and json.loads(bodies[0].read_bytes()) == body  # the raw response bytes
    meta = json.loads(bodies[0].with_suffix(".json").read_text())
    assert meta["key"] == bodies[0].stem and meta["request"]["endpoint"] == "/v1/messages"
    # the server is gone: replay serves the stored bytes
    replayed = supervisor("sonnet5-high", fp.url, tmp_path, CacheMode.REPLAY, max_tokens=2000).propose(request())
    assert replayed.text == recorded.text
    assert replayed.transcript.turns[0].cached and not recorded.transcript.turns[0].cached
    assert replayed.transcript.turns[0].request_key == recorded.transcript.turns[0].request_key
    # record mode with a hit does not go to the network either
    with FakeProvider() as fp2:
        again = supervisor("sonnet5-high", fp2.url, tmp_path, CacheMode.RECORD, max_tokens=2000).propose(request())
    assert again.text == recorded.text and fp2.seen == []


def test_replay_miss_is_an_error_naming_key_and_episode(tmp_path):
    with FakeProvider([Reply(body=openai_completion(decision_text()))]) as fp:
        with pytest.raises(CacheMiss) as err:
            supervisor("glm-5.2", fp.url, tmp_path, CacheMode.REPLAY).propose(request())
    assert fp.seen == []  # no network touched
    assert "T1_seed1" in str(err.value) and "request key" in str(err.value)
    key = str(err.value).split("request key ")[1].split()[0]
    assert len(key) == 64


def _faults(reply):
    return (reply.fault.code, reply.fault.detail) if reply.fault is not None else None


def test_a_recorded_error_replays_as_the_same_fault_and_recording_asks_again(tmp_path):
    refusal = Reply(status=400, body={"type": "error", "error": {"type": "invalid_request_error", "message": "no"}})
    with FakeProvider([refusal]) as fp:
        recorded = supervisor("sonnet5-high", fp.url, tmp_path, CacheMode.RECORD, max_tokens=2000).propose(request())
    assert recorded.fault is not None and recorded.fault.code == "provider_http_400"
    assert [json.loads(p.read_text())["status"] for p in tmp_path.glob("*/*.json")] == [400]
    # the server is gone: the replay meets the fault the recording held on, not a miss
    replayed = supervisor("sonnet5-high", fp.url, tmp_path, CacheMode.REPLAY, max_tokens=2000).propose(request())
    assert _faults(replayed) == _faults(recorded) and replayed.transcript == recorded.transcript
    # recording again does not serve the stored failure: it asks, and the answer replaces it
    with FakeProvider([Reply(body=anthropic_message([anthropic_text(decision_text())]))]) as fp2:
        again = supervisor("sonnet5-high", fp2.url, tmp_path, CacheMode.RECORD, max_tokens=2000).propose(request())
    assert len(fp2.seen) == 1 and again.fault is None
    assert supervisor("sonnet5-high", fp2.url, tmp_path, CacheMode.REPLAY,
                      max_tokens=2000).propose(request()).text == again.text


def test_a_recorded_timeout_replays_as_the_same_timeout(tmp_path):
    with FakeProvider(responder=lambda s: Reply(delay_s=2.0, body={})) as fp:
        recorded = supervisor("glm-5.2", fp.url, tmp_path, CacheMode.RECORD, timeout_s=0.3,
                              max_retries=1).propose(request())
    assert recorded.fault is not None and recorded.fault.code == "provider_timeout" and len(fp.seen) == 2
    replayed = supervisor("glm-5.2", fp.url, tmp_path, CacheMode.REPLAY, timeout_s=0.3).propose(request())
    assert _faults(replayed) == _faults(recorded) and replayed.transcript == recorded.transcript


def test_a_retry_that_succeeds_while_recording_replays_the_success(tmp_path):
    with FakeProvider([openai_error(500, "busy", ("retry-after-ms", "5")),
                       Reply(body=openai_completion(decision_text()))]) as fp:
        recorded = supervisor("glm-5.2", fp.url, tmp_path, CacheMode.RECORD, max_retries=1).propose(request())
    assert recorded.fault is None and len(fp.seen) == 2
    replayed = supervisor("glm-5.2", fp.url, tmp_path, CacheMode.REPLAY).propose(request())
    assert replayed.fault is None and replayed.text == recorded.text


def test_off_mode_stores_nothing(tmp_path):
    with FakeProvider([Reply(body=openai_completion(decision_text()))]) as fp:
        supervisor("glm-5.2", fp.url, tmp_path, CacheMode.OFF).propose(request())
    assert list(tmp_path.glob("**/*")) == []


def test_parallel_writers_leave_one_whole_entry(tmp_path):
    store = ResponseStore(tmp_path)
    canonical = canonical_request("local", "/v1/chat/completions", b'{"x": 1}', 0)
    key = request_key(canonical)
    payloads = [json.dumps({"n": i, "pad": "x" * 200_000}).encode() for i in range(8)]

    def write(i):
        for _ in range(5):
            store.put(key, canonical, Entry(key, 200, "application/json", payloads[i], 0.1))

    threads = [threading.Thread(target=write, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    got = store.get(key)
    assert got.body in payloads  # one writer's whole body, never a mix
    leftovers = [p for p in tmp_path.glob("**/.*") if p.name not in (".lock", MARKER)]  # lock and root marker stay
    assert leftovers == []  # no temporary files left behind


def test_key_is_relative_to_the_api_root(tmp_path, monkeypatch):
    """Recorded through a proxy at another host and path, replayed against the provider's
    own URL: the same key (the endpoint below the API root)."""
    with FakeProvider([Reply(body=openai_completion(decision_text()))]) as fp:
        recorded = supervisor("glm-5.2", fp.url + "/proxy/v1", tmp_path, CacheMode.RECORD).propose(request())
    assert fp.seen[0].path == "/proxy/v1/chat/completions"
    replayed = supervisor("glm-5.2", "https://openrouter.ai/api/v1", tmp_path, CacheMode.REPLAY).propose(request())
    assert replayed.transcript.turns[0].request_key == recorded.transcript.turns[0].request_key
    meta = json.loads(next(tmp_path.glob("*/*.json")).read_text())
    assert meta["request"]["endpoint"] == "/chat/completions"
