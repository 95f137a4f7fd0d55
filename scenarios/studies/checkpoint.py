"""A long study's finished pieces, kept so that a run stopped part-way goes on from them.

A study that takes hours (the stress set: every episode of both suites re-run, then
thousands of proposals rolled out on the true plant and from every start) must not lose
what it finished when it is stopped. Each piece (one episode's instants, one episode's
judged proposals) is written, when it is done, to ``DIR/checkpoints/<phase>/<name>.pkl``:
its sha256, a newline and the pickle, atomically, so a reader sees a whole piece or none.

A piece is only ever read back into the study that wrote it: ``key.json`` holds what the
pieces depend on (the study's own arguments, the suites' hashes, and the digest of the
code that computed them: every module of the four packages and the numerical libraries'
versions). A resume under another key is refused with the field that differs, and a piece
whose bytes do not match its hash is computed again. The pieces are the study's own
intermediate objects (what its worker processes already exchange by pickle), read only
from the directory the same user asked the study to write.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import sys
import time
from functools import lru_cache
from pathlib import Path

from tep_casadi.files import atomic_write
from scenarios.model import CampaignError

DIRNAME = "checkpoints"
PACKAGES = ("tep_casadi", "estimation", "asm", "scenarios")


@lru_cache(maxsize=1)
def code_digest() -> str:
    """sha256 over every module of the four packages (path and bytes, in path order) and
    the versions of the libraries whose arithmetic the pieces carry."""
    import casadi
    import numpy
    import scipy

    root = Path(sys.modules[PACKAGES[0]].__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode() + b"\0")
            h.update(path.read_bytes() + b"\0")
    h.update(json.dumps([numpy.__version__, scipy.__version__, casadi.__version__, sys.version_info[:2]]).encode())
    return h.hexdigest()


class Checkpoints:
    """The finished pieces of one study in ``out/checkpoints``, under one key."""

    def __init__(self, out: Path, key: dict, resume: bool) -> None:
        self.dir = Path(out) / DIRNAME
        self.key = {**key, "code_sha256": code_digest()}
        self.corrupt: list[str] = []  # pieces found damaged (computed again)
        key_path = self.dir / "key.json"
        if key_path.exists():
            try:
                old = json.loads(key_path.read_text())
            except ValueError as exc:
                raise CampaignError(f"{key_path} is not a study's key: {exc}") from None
            if not resume:
                raise CampaignError(f"{out} holds a study's finished pieces; pass --resume to go on from them "
                                    "or choose a new directory")
            for field in sorted(set(old) | set(self.key)):
                if old.get(field) != self.key.get(field):
                    what = "the code" if field == "code_sha256" else field
                    raise CampaignError(f"{out} holds pieces computed with another {what} "
                                        f"({json.dumps(old.get(field))[:80]}, now {json.dumps(self.key.get(field))[:80]}); "
                                        "a study cannot mix them: use another directory")
        else:
            self.dir.mkdir(parents=True, exist_ok=True)
            atomic_write(key_path, json.dumps(self.key, indent=1, sort_keys=True))
        self._t0 = time.perf_counter()
        try:
            self._before_s = float(json.loads((self.dir / "wall.json").read_text())["wall_s"])
        except (FileNotFoundError, ValueError, KeyError, TypeError):
            self._before_s = 0.0

    def _path(self, phase: str, name: str) -> Path:
        return self.dir / phase / f"{name.replace('/', '__')}.pkl"

    def get(self, phase: str, name: str):
        """The piece, or None when it was never finished or its bytes fail their hash."""
        path = self._path(phase, name)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            return None
        digest, _, body = data.partition(b"\n")
        if hashlib.sha256(body).hexdigest().encode() != digest:
            self.corrupt.append(f"{phase}/{name}")
            return None
        return pickle.loads(body)

    def put(self, phase: str, name: str, piece) -> None:
        path = self._path(phase, name)
        path.parent.mkdir(parents=True, exist_ok=True)
        body = pickle.dumps(piece, protocol=pickle.HIGHEST_PROTOCOL)
        atomic_write(path, hashlib.sha256(body).hexdigest().encode() + b"\n" + body)

    def wall_s(self) -> float:
        """Wall seconds the earlier runs of this study spent (0 for a new one)."""
        return self._before_s

    def tick(self) -> None:
        """Record the wall time spent so far, earlier runs' included (after each piece)."""
        atomic_write(self.dir / "wall.json",
                     json.dumps({"wall_s": round(self._before_s + time.perf_counter() - self._t0, 3)}))
