"""The response cache: every provider response stored by its canonical request.

Content-addressed: the key is the sha256 of the sorted-key JSON of the provider name,
the endpoint (its path below the API root, so a proxy or a moved server keys the same),
the request body and a replicate index (which is never sent), so the
same request in a re-run finds the same response and a campaign replays offline byte for
byte. Headers, and with them every key, never enter the key or the store. The raw
response bytes are kept, no expiry; each entry is written atomically (temporary file then
rename), so parallel workers can share one cache directory. The metadata carries the
sha256 of the body and is written after it, and every read checks both: a damaged or
half-present entry stops a replay naming the key, the episode and what is wrong, and is
fetched again (once, said on stderr) when recording. ``tep-asm cache verify`` checks a
whole cache.

It sits in the SDKs' HTTP stack as a transport, so the official SDK parses the replayed
bytes exactly as it parsed the live ones. Modes: ``record`` (hit: stored bytes; miss: the
network, and the response is stored), ``replay`` (hit or ``CacheMiss``; no network is
touched), ``off`` (the network, nothing stored).

A request that failed when recorded (an error status, a timeout, a connection lost) is
stored too, as what happened: the recorded episode held on that fault, so its replay must
meet the same fault, or it asks for a request the recording never made. Recording again
does not serve a stored failure; it asks the provider again (the SDK's retry of the same
request included), and a success replaces it.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from enum import Enum
from pathlib import Path

import httpx2 as httpx

from tep_casadi.errors import TepAsmError
from tep_casadi.files import atomic_write


class CacheMode(str, Enum):
    RECORD = "record"
    REPLAY = "replay"
    OFF = "off"


class CacheMiss(TepAsmError):
    """A replayed request that was never recorded: names the key and the episode (it stops
    the campaign; it is never taken for a provider fault)."""


class CacheDamaged(CacheMiss):
    """A replayed request whose stored entry is damaged or half-present: it cannot be
    served, so the replay stops like a miss, saying what is wrong."""


class Damaged(Exception):
    """A stored entry that does not verify; the message says how."""


class NotACache(TepAsmError):
    """A directory ``cache verify`` was pointed at that is no response cache."""


MARKER = ".tep-asm-response-cache"  # written at a cache's root with its first entry
_KEY = re.compile(r"[0-9a-f]{64}")
_SHARD = re.compile(r"[0-9a-f]{2}")


# A failure below HTTP is stored as a body naming the httpx exception; only these are
# replayed (raised again with the recorded message), so a stored entry never names code.
TRANSPORT_FAILURE = "application/x-tep-asm-transport-failure"
_REPLAYABLE: dict[str, type[httpx.TransportError]] = {
    cls.__name__: cls for cls in (httpx.ConnectTimeout, httpx.ReadTimeout, httpx.WriteTimeout, httpx.PoolTimeout,
                                  httpx.ConnectError, httpx.ReadError, httpx.WriteError, httpx.RemoteProtocolError)}


def canonical_request(provider: str, path: str, body: bytes, replicate: int) -> str:
    """The sorted-key JSON the key is taken from (body parsed, so formatting cannot matter)."""
    try:
        parsed = json.loads(body.decode("utf-8")) if body else None
    except (UnicodeDecodeError, json.JSONDecodeError):
        parsed = {"raw_sha256": hashlib.sha256(body).hexdigest()}
    return json.dumps({"provider": provider, "endpoint": path, "body": parsed, "replicate": replicate},
                      sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def request_key(canonical: str) -> str:
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class Entry:
    """One stored response."""

    key: str
    status: int
    content_type: str
    body: bytes
    latency_s: float  # provider latency when it was recorded


@dataclass(frozen=True)
class ResponseStore:
    """The directory: <root>/<key[:2]>/<key>.body (raw bytes) and <key>.json (metadata,
    with the canonical request for audit). The body is written last, so an entry exists
    exactly when its body file does."""

    root: Path

    def _paths(self, key: str) -> tuple[Path, Path]:
        d = self.root / key[:2]
        return d / f"{key}.json", d / f"{key}.body"

    def get(self, key: str) -> Entry | None:
        """The entry, None when there is none, or ``Damaged`` when what is there does not
        verify (a body without metadata or the reverse, unreadable metadata, a body whose
        sha256 is not the one recorded)."""
        meta_path, body_path = self._paths(key)
        has_meta, has_body = meta_path.exists(), body_path.exists()
        for path in (meta_path, body_path):
            if path.exists() and not path.is_file():
                raise Damaged(f"its {path.suffix[1:]} is not a file (a directory or a special file in its place)")
        if not has_meta and not has_body:
            return None
        if not has_meta:
            raise Damaged("its body has no metadata (a write cut short, or the metadata deleted)")
        if not has_body:
            raise Damaged("its metadata has no body (the body deleted)")
        try:
            meta = json.loads(meta_path.read_bytes().decode("utf-8"))
            recorded = (meta["key"], int(meta["status"]), str(meta["content_type"]), float(meta["latency_s"]),
                        str(meta["body_sha256"]))
        except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
            raise Damaged(f"its metadata is unreadable or incomplete ({type(exc).__name__}: {str(exc)[:80]})") from None
        if recorded[0] != key:
            raise Damaged(f"its metadata names another key ({str(recorded[0])[:16]}...)")
        try:
            body = body_path.read_bytes()
        except OSError as exc:
            raise Damaged(f"its body is unreadable ({type(exc).__name__})") from None
        digest = hashlib.sha256(body).hexdigest()
        if digest != recorded[4]:
            raise Damaged(f"its body's sha256 {digest[:16]}... is not the recorded {recorded[4][:16]}... "
                          f"({len(body)} bytes)")
        return Entry(key, recorded[1], recorded[2], body, recorded[3])

    def put(self, key: str, canonical: str, entry: Entry) -> None:
        """Body first, then the metadata with the body's digest: an entry exists exactly
        when its metadata does, and the metadata vouches for the body."""
        import fcntl

        meta_path, body_path = self._paths(key)
        meta_path.parent.mkdir(parents=True, exist_ok=True)
        if not (self.root / MARKER).exists():  # what ``verify`` recognizes a cache by
            atomic_write(self.root / MARKER, "tep-asm response cache: <key[:2]>/<key>.body and <key>.json\n")
        meta = {"key": key, "status": entry.status, "content_type": entry.content_type,
                "latency_s": round(entry.latency_s, 4), "recorded_utc": datetime.now(timezone.utc).isoformat(
                    timespec="seconds"), "body_sha256": hashlib.sha256(entry.body).hexdigest(),
                "request": json.loads(canonical)}
        # two workers recording one key (a model need not answer the same twice) must not
        # pair one's body with the other's metadata: the pair is written under the shard's lock
        fd = os.open(meta_path.parent / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            atomic_write(body_path, entry.body)
            atomic_write(meta_path, json.dumps(meta, sort_keys=True, indent=1).encode())
        finally:
            os.close(fd)

    def keys(self) -> list[str]:
        """Every key with a file in the store (whole or not)."""
        return sorted({p.name.split(".")[0] for p in self.root.glob("*/*") if p.suffix in (".json", ".body")
                       and not p.name.startswith(".")})

    def check_is_cache(self) -> None:
        """Refuse a directory that is no response cache: without the marker its first
        entry writes, a cache from before the marker is recognized by its shape alone
        (nothing but two-hex-digit shard directories, none empty of entries)."""
        if (self.root / MARKER).is_file():
            return
        children = [p for p in self.root.iterdir() if not p.name.startswith(".")]
        odd = [p.name for p in children if not (p.is_dir() and _SHARD.fullmatch(p.name))]
        if odd or not children:
            why = f"{odd[0]!r} is not a shard" if odd else "it is empty"
            raise NotACache(f"{self.root} is not a response cache (no {MARKER}, and {why})")

    def _misplaced(self) -> list[tuple[str, Path, str]]:
        """Files in a shard that are no entry where they are: a name that is not a key,
        or a key in another key's shard. (label, path, what is wrong)"""
        out = []
        for p in sorted(self.root.glob("*/*")):
            if p.name.startswith(".") or p.suffix not in (".json", ".body"):
                continue
            stem = p.name.split(".")[0]
            if not _KEY.fullmatch(stem):
                out.append((stem, p, f"{p.relative_to(self.root)} is not named by a request key"))
            elif p.parent.name != stem[:2]:
                out.append((stem, p, f"{p.relative_to(self.root)} sits in shard {p.parent.name}, not {stem[:2]}"))
        return out

    def verify(self, repair: bool = False) -> "Verification":
        """Check every entry, and that each is where its key says; with ``repair``,
        remove the damaged ones, the misplaced files and leftover temporaries."""
        self.check_is_cache()
        misplaced = self._misplaced()
        wrong = {p for _, p, _ in misplaced}
        damaged = [(label, what) for label, _, what in misplaced]
        keys = sorted({p.name.split(".")[0] for p in self.root.glob("*/*") if p.suffix in (".json", ".body")
                       and not p.name.startswith(".") and p not in wrong})
        whole = 0
        for key in keys:
            try:
                self.get(key)
                whole += 1
            except Damaged as exc:
                damaged.append((key, str(exc)))
                if repair:
                    for p in self._paths(key):
                        _remove(p)
        if repair:
            for p in wrong:
                _remove(p)
        leftovers = sorted(str(p) for p in self.root.glob("*/.*.tmp"))
        if repair:
            for p in leftovers:
                Path(p).unlink(missing_ok=True)
        return Verification(whole, tuple(damaged), tuple(leftovers), repair)


def _succeeded(status: int) -> bool:
    return 200 <= status < 300


def _transport_failure(body: bytes, request: httpx.Request) -> httpx.TransportError:
    """The recorded failure below HTTP, raised again as the same httpx exception."""
    try:
        recorded = json.loads(body)
        cls = _REPLAYABLE[recorded["exception"]]
        return cls(str(recorded["message"]), request=request)
    except (ValueError, KeyError, TypeError):
        return httpx.RemoteProtocolError("a recorded transport failure that cannot be read", request=request)


def _remove(path: Path) -> None:
    """An entry's file, or whatever stands in its place."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


@dataclass(frozen=True)
class Verification:
    """What ``ResponseStore.verify`` found."""

    whole: int
    damaged: tuple[tuple[str, str], ...]  # (key, what is wrong)
    leftovers: tuple[str, ...]  # temporaries of writes cut short
    repaired: bool


@dataclass
class Exchange:
    """What the transport saw for the last request (read by the adapter for the transcript)."""

    key: str
    cached: bool
    latency_s: float
    status: int


@dataclass
class CachingTransport(httpx.BaseTransport):
    """An httpx2 transport between the SDK and the network. ``episode`` names the
    episode in a miss; ``last`` is the most recent exchange (one SDK call at a time per
    supervisor, so per-thread state is not needed beyond the lock)."""

    store: ResponseStore | None
    mode: CacheMode
    provider: str
    replicate: int = 0
    episode: str = ""
    base_path: str = ""  # the API root's path ("/api/v1" on OpenRouter): the key's endpoint is relative to it
    inner: httpx.BaseTransport = field(default_factory=lambda: httpx.HTTPTransport())
    last: Exchange | None = None
    miss: CacheMiss | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _reported: set[str] = field(default_factory=set)  # damaged keys already said

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        body = request.read()
        path = request.url.path
        endpoint = path[len(self.base_path):] if self.base_path and path.startswith(self.base_path) else path
        canonical = canonical_request(self.provider, endpoint, body, self.replicate)
        key = request_key(canonical)
        if self.mode is not CacheMode.OFF and self.store is not None:
            try:
                hit = self.store.get(key)
            except Damaged as exc:
                if self.mode is CacheMode.REPLAY:
                    with self._lock:
                        self.miss = CacheDamaged(f"replay: the recorded response for request key {key} (provider "
                                                 f"{self.provider}, {endpoint}) in episode {self.episode or '?'} is "
                                                 f"damaged: {exc}; re-record it, or run tep-asm cache verify")
                    raise self.miss from None
                if key not in self._reported:  # record mode re-fetches it, and says so once
                    self._reported.add(key)
                    print(f"cache: the entry for request key {key} is damaged ({exc}); fetching it again",
                          file=sys.stderr)
                hit = None
            if hit is not None and (self.mode is CacheMode.REPLAY or _succeeded(hit.status)):
                with self._lock:
                    self.last = Exchange(key, True, hit.latency_s, hit.status)
                if hit.content_type == TRANSPORT_FAILURE:
                    raise _transport_failure(hit.body, request)
                return httpx.Response(hit.status, headers={"content-type": hit.content_type}, content=hit.body,
                                      request=request)
        if self.mode is CacheMode.REPLAY:
            with self._lock:
                self.miss = CacheMiss(f"replay: no recorded response for request key {key} "
                                      f"(provider {self.provider}, {endpoint}) in episode {self.episode or '?'}")
            raise self.miss
        t0 = time.perf_counter()
        try:
            response = self.inner.handle_request(request)
            raw = response.read()
        except tuple(_REPLAYABLE.values()) as exc:
            if self.mode is CacheMode.RECORD and self.store is not None:
                body = json.dumps({"exception": type(exc).__name__, "message": str(exc)}, sort_keys=True).encode()
                self.store.put(key, canonical, Entry(key, 0, TRANSPORT_FAILURE, body,
                                                     round(time.perf_counter() - t0, 4)))
            raise
        latency = round(time.perf_counter() - t0, 4)  # as stored, so a replay reports the same figure
        content_type = response.headers.get("content-type", "application/json")
        with self._lock:
            self.last = Exchange(key, False, latency, response.status_code)
        if self.mode is CacheMode.RECORD and self.store is not None:
            self.store.put(key, canonical, Entry(key, response.status_code, content_type, raw, latency))
        # the body is already decoded: drop the headers that describe the wire encoding
        headers = [(k, v) for k, v in response.headers.items()
                   if k.lower() not in ("content-encoding", "content-length", "transfer-encoding")]
        return httpx.Response(response.status_code, headers=headers, content=raw, request=request)

    def close(self) -> None:
        self.inner.close()
