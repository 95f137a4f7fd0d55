"""Compile CasADi functions to native code with the system C compiler, cached by hash.

A function's generated C source, the compiler command and the CasADi version together
name the shared library, so a changed model can never load a stale binary and an
unchanged one is compiled once per machine. Beside each library is its sha256, checked
before every load, so a damaged or truncated file is recompiled, never run. Writes are
atomic (temporary file, then rename), so concurrent processes at worst compile twice.
Where no C compiler works the function is evaluated by CasADi's own virtual machine, and
that is said once.

``cached_function`` also finds the library without building the function: its key is
the content of the Python sources that define it (the whole ``tep_casadi`` package and
the caller's files), its name and arguments, the compiler flags and the CasADi version.
That key names an index entry pointing at the content-keyed library, so a warm cache
skips the symbolic build and the code generation; any source change misses the index,
rebuilds, and reuses the library if the generated C is unchanged.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable, Iterable
from functools import cache, lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from tep_casadi.files import atomic_write

# -ffp-contract=off: no fused multiply-add, so results match the reference kernel's
# rounding; -msse4.1 on x86-64 makes floor() (the noise generator) one instruction.
# Without -ffast-math every optimization level computes the same IEEE results, so the
# level is a compile-time/run-time trade only (huge Jacobian sources use -O0).
_FLAGS = ("-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math") + (
    ("-msse4.1",) if platform.machine().lower() in ("x86_64", "amd64") else ()
)
_CFLAGS = ("-O2",) + _FLAGS  # the default (the key of existing libraries)
_PACKAGE = Path(__file__).resolve().parent


class CompilerFallbackWarning(RuntimeWarning):
    """Emitted once when compiled evaluation is unavailable."""


def cache_dir() -> Path:
    """``$TEP_ASM_CACHE`` or the user cache folder."""
    root = os.environ.get("TEP_ASM_CACHE")
    if root:
        return Path(root)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "tep-asm" / "casadi"


@lru_cache(maxsize=1)
def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


_warned = False


def _fallback(reason: str) -> None:
    global _warned  # a once-only notice, not model state
    if not _warned:
        warnings.warn(f"tep-asm: {reason}; using CasADi's interpreter (slower)", CompilerFallbackWarning, stacklevel=3)
        _warned = True


def _cflags(optimize: str) -> tuple[str, ...]:
    if optimize not in ("-O0", "-O1", "-O2", "-O3", "-Os"):
        raise ValueError(f"optimize must be one of -O0..-O3, -Os, not {optimize!r}")
    return (optimize,) + _FLAGS


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _verified(library: Path) -> bool:
    """The library exists and matches the sha256 recorded beside it when it was built."""
    try:
        recorded = library.with_name(library.name + ".sha256").read_text().strip()
        return recorded == _sha256_file(library)
    except OSError:
        return False


def _library(function: ca.Function, cc: str, flags: tuple[str, ...]) -> Path | None:
    """The content-keyed, verified library of ``function`` (compiled if missing or
    damaged), or None after a failed compile (already reported)."""
    with tempfile.TemporaryDirectory() as tmp:
        c_name = f"{function.name()}.c"
        cg = ca.CodeGenerator(c_name, {"with_header": False, "verbose": False})
        cg.add(function)
        cg.generate(tmp + os.sep)
        source = Path(tmp, c_name).read_bytes()
        key = hashlib.sha256(source + repr((Path(cc).name, flags, ca.__version__)).encode()).hexdigest()[:24]
        target = cache_dir() / f"{function.name()}_{key}.so"
        if not _verified(target):
            target.parent.mkdir(parents=True, exist_ok=True)
            # a name no other process on any host sharing the cache can take (a pid alone
            # repeats across hosts)
            fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
            os.close(fd)
            partial = Path(name)
            proc = subprocess.run(
                [cc, *flags, str(Path(tmp, c_name)), "-o", str(partial), "-lm"],
                capture_output=True, text=True, check=False,
            )
            if proc.returncode != 0:
                partial.unlink(missing_ok=True)
                _fallback(f"compiling {function.name()} failed: {proc.stderr.strip()[:300]}")
                return None
            digest = _sha256_file(partial)
            os.replace(partial, target)
            atomic_write(target.with_name(target.name + ".sha256"), digest + "\n")
    return target


def compile_function(function: ca.Function, *, optimize: str = "-O2") -> ca.Function:
    """Return ``function`` compiled to a cached shared library, or itself on fallback.
    ``optimize`` is gcc's level: the results are the same at every level."""
    flags = _cflags(optimize)
    if os.environ.get("TEP_ASM_NO_COMPILE"):
        _fallback("TEP_ASM_NO_COMPILE is set")
        return function
    cc = _compiler()
    if cc is None:
        _fallback("no C compiler found")
        return function
    target = _library(function, cc, flags)
    return function if target is None else ca.external(function.name(), str(target))


def _process_start() -> float:
    """When this process started (epoch s): source files older than that are the ones it
    imported. Linux /proc; elsewhere the import time of this module (later, so safe only
    for files not edited while the process imports)."""
    try:
        with open("/proc/self/stat") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/stat") as f:
            btime = next(int(line.split()[1]) for line in f if line.startswith("btime"))
        return btime + ticks / os.sysconf("SC_CLK_TCK") - 1.0  # btime is whole seconds
    except (OSError, ValueError, StopIteration):
        return _IMPORTED


_IMPORTED = time.time()


@cache
def _source_digest(extra: tuple[str, ...]) -> tuple[str, bool]:
    """(sha256 over the model's sources, whether every one predates this process). The
    sources are every .py and .json file of the tep_casadi package plus ``extra``."""
    files = sorted({*_PACKAGE.rglob("*.py"), *_PACKAGE.rglob("*.json"), *(Path(e).resolve() for e in extra)})
    h = hashlib.sha256()
    start, unchanged = _process_start(), True
    for path in files:
        if "__pycache__" in path.parts:
            continue
        data = path.read_bytes()
        unchanged = unchanged and path.stat().st_mtime < start
        h.update(f"{path.name}\0{len(data)}\0".encode() + hashlib.sha256(data).digest())
    return h.hexdigest(), unchanged


def source_key(name: str, args: object = (), sources: Iterable[str | os.PathLike] = (),
               optimize: str = "-O2") -> str:
    """The key ``cached_function`` files ``name`` under: sources, arguments, compiler,
    flags and CasADi version - everything the generated library depends on."""
    cc = _compiler()
    digest, _ = _source_digest(tuple(sorted(str(Path(s).resolve()) for s in sources)))
    payload = repr((name, args, digest, Path(cc).name if cc else None, _cflags(optimize), ca.__version__))
    return hashlib.sha256(payload.encode()).hexdigest()[:24]


def cached_function(name: str, build: Callable[[], ca.Function], *, args: object = (),
                    sources: Iterable[str | os.PathLike] = (), optimize: str = "-O2") -> ca.Function:
    """``compile_function(build())`` without calling ``build`` when the index already
    names a verified library for (name, args, sources, flags): the warm-cache start-up.

    ``build`` must be a pure function of the sources (the tep_casadi package and the
    files in ``sources``, e.g. the caller's ``__file__``) and of ``args`` (its repr is
    part of the key), and must return a function called ``name``.
    """
    sources = tuple(sorted(str(Path(s).resolve()) for s in sources))
    cc = _compiler()
    if os.environ.get("TEP_ASM_NO_COMPILE") or cc is None:
        return compile_function(build(), optimize=optimize)  # says why, once
    key = source_key(name, args, sources, optimize)
    index = cache_dir() / "index" / f"{name}_{key}.json"
    try:
        entry = json.loads(index.read_text())
        library = cache_dir() / entry["library"]
        if Path(entry["library"]).name == entry["library"] and _verified(library):
            return ca.external(name, str(library))
    except (OSError, ValueError, KeyError, TypeError):
        pass
    function = build()
    if function.name() != name:
        raise ValueError(f"cached_function: build() returned {function.name()!r}, not {name!r}")
    target = _library(function, cc, _cflags(optimize))
    if target is None:
        return function
    if _source_digest(sources)[1]:  # a source edited since start-up may not be what was built
        index.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(index, json.dumps({"library": target.name}) + "\n")
    return ca.external(name, str(target))


class BufferedFunction:
    """Evaluate a CasADi function on persistent NumPy buffers, without DM conversion.

    Each input and output of shape (n, m) is held as a C-ordered (m, n) array - CasADi
    stores column-major - so a per-step matrix input or output has one row per step.
    Outputs are overwritten by the next call; copy what must outlive it. One instance
    per owner: the buffers are that owner's state.
    """

    def __init__(self, function: ca.Function) -> None:
        for i in range(function.n_in()):
            if not function.sparsity_in(i).is_dense():
                raise ValueError(f"{function.name()}: input {function.name_in(i)} is sparse; densify it")
        for i in range(function.n_out()):
            if not function.sparsity_out(i).is_dense():
                raise ValueError(f"{function.name()}: output {function.name_out(i)} is sparse; densify it")
        self.function = function
        self._buffer, self._eval = function.buffer()
        self._in = [np.zeros((function.size2_in(i), function.size1_in(i))) for i in range(function.n_in())]
        self._out = [np.zeros((function.size2_out(i), function.size1_out(i))) for i in range(function.n_out())]
        for i, a in enumerate(self._in):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buffer.set_res(i, memoryview(a))

    def __call__(self, *args) -> list[np.ndarray]:
        for dst, src in zip(self._in, args, strict=True):
            dst[...] = src
        self._eval()
        return self._out
