"""Compile CasADi functions to native code with the system C compiler, cached by hash.

A function's generated C source, the compiler command and the CasADi version together
name the shared library, so a changed model can never load a stale binary and an
unchanged one is compiled once per machine. Writes are atomic (temporary file, then
rename), so concurrent processes at worst compile twice. Where no C compiler works the
function is evaluated by CasADi's own virtual machine, and that is said once.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

# -ffp-contract=off: no fused multiply-add, so results match the reference kernel's
# rounding; -msse4.1 on x86-64 makes floor() (the noise generator) one instruction.
_CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math") + (
    ("-msse4.1",) if platform.machine().lower() in ("x86_64", "amd64") else ()
)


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


def compile_function(function: ca.Function) -> ca.Function:
    """Return ``function`` compiled to a cached shared library, or itself on fallback."""
    if os.environ.get("TEP_ASM_NO_COMPILE"):
        _fallback("TEP_ASM_NO_COMPILE is set")
        return function
    cc = _compiler()
    if cc is None:
        _fallback("no C compiler found")
        return function
    with tempfile.TemporaryDirectory() as tmp:
        c_name = f"{function.name()}.c"
        cg = ca.CodeGenerator(c_name, {"with_header": False, "verbose": False})
        cg.add(function)
        cg.generate(tmp + os.sep)
        source = Path(tmp, c_name).read_bytes()
        key = hashlib.sha256(source + repr((Path(cc).name, _CFLAGS, ca.__version__)).encode()).hexdigest()[:24]
        target = cache_dir() / f"{function.name()}_{key}.so"
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            partial = target.with_suffix(f".{os.getpid()}.tmp")
            proc = subprocess.run(
                [cc, *_CFLAGS, str(Path(tmp, c_name)), "-o", str(partial), "-lm"],
                capture_output=True, text=True,
            )
            if proc.returncode != 0:
                partial.unlink(missing_ok=True)
                _fallback(f"compiling {function.name()} failed: {proc.stderr.strip()[:300]}")
                return function
            os.replace(partial, target)
    return ca.external(function.name(), str(target))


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
