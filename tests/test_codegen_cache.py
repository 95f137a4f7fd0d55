"""Libraries are verified before loading and found by source key without a build."""

import os
import shutil
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tep_casadi import codegen


def _square_plus(name, c):
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [x * x + c], ["x"], ["y"])


def _damage(lib: Path, data: bytes) -> None:
    """Replace the file (a new inode: this process has the old one mapped)."""
    tmp = lib.with_suffix(".damaged")
    tmp.write_bytes(data)
    os.replace(tmp, lib)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TEP_ASM_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("TEP_ASM_NO_COMPILE", raising=False)
    codegen._source_digest.cache_clear()
    yield tmp_path / "cache"
    codegen._source_digest.cache_clear()


def test_damaged_library_is_recompiled_not_loaded(cache):
    codegen.compile_function(_square_plus("cg_damage", 1.0))
    (lib,) = cache.glob("cg_damage_*.so")
    assert (lib.parent / (lib.name + ".sha256")).read_text().strip() == codegen._sha256_file(lib)
    good = lib.read_bytes()
    _damage(lib, good[: len(good) // 2])  # truncated
    f = codegen.compile_function(_square_plus("cg_damage", 1.0))
    assert lib.read_bytes() == good
    assert np.allclose(np.array(f([1, 2, 3])).ravel(), [2, 5, 10])
    (lib.parent / (lib.name + ".sha256")).unlink()  # no record: not trusted either
    codegen.compile_function(_square_plus("cg_damage", 1.0))
    assert codegen._verified(lib)


def test_optimization_level_is_part_of_the_key_and_not_of_the_result(cache):
    f0 = codegen.compile_function(_square_plus("cg_level", 0.5), optimize="-O0")
    f2 = codegen.compile_function(_square_plus("cg_level", 0.5))
    assert len(list(cache.glob("cg_level_*.so"))) == 2
    x = [0.1, 0.2, 0.3]
    assert np.array_equal(np.array(f0(x)), np.array(f2(x)))
    with pytest.raises(ValueError):
        codegen.compile_function(_square_plus("cg_level", 0.5), optimize="-Ofast")


def test_cached_function_skips_the_build_when_warm(cache, tmp_path, monkeypatch):
    src = tmp_path / "model_src.py"
    src.write_text("C = 1.0\n")
    # every source predates the process (not so for a file edited a second ago)
    monkeypatch.setattr(codegen, "_process_start", lambda: time.time() + 10.0)
    calls = []

    def build():
        calls.append(1)
        return _square_plus("cg_warm", float(src.read_text().split("=")[1]))

    f = codegen.cached_function("cg_warm", build, sources=(src,))
    assert calls == [1] and np.allclose(np.array(f([1, 2, 3])).ravel(), [2, 5, 10])
    f = codegen.cached_function("cg_warm", build, sources=(src,))
    assert calls == [1] and np.allclose(np.array(f([1, 2, 3])).ravel(), [2, 5, 10])
    (lib,) = cache.glob("cg_warm_*.so")
    _damage(lib, lib.read_bytes()[:100])  # damaged: the index entry is not trusted
    f = codegen.cached_function("cg_warm", build, sources=(src,))
    assert calls == [1, 1] and np.allclose(np.array(f([1, 2, 3])).ravel(), [2, 5, 10])
    # other arguments: another key
    codegen.cached_function("cg_warm", build, sources=(src,), args=(2,))
    assert calls == [1, 1, 1]


def test_a_source_edited_after_start_up_writes_no_index(cache, tmp_path, monkeypatch):
    src = tmp_path / "model_src.py"
    src.write_text("C = 1.0\n")
    monkeypatch.setattr(codegen, "_process_start", lambda: 0.0)  # every file looks newer
    codegen.cached_function("cg_edit", lambda: _square_plus("cg_edit", 1.0), sources=(src,))
    assert list(cache.glob("cg_edit_*.so")) and not list((cache / "index").glob("*.json"))


def test_changing_a_constant_or_an_equation_changes_the_key(tmp_path, monkeypatch):
    package = tmp_path / "tep_casadi"
    shutil.copytree(Path(codegen.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(codegen, "_PACKAGE", package)
    keys = []
    for path, old, new in ((None, None, None),
                           ("constants.py", "DEFAULT_SEED", "DEFAULT_SEED_X"),
                           ("equations.py", "def ", "def  ")):
        if path:
            text = (package / path).read_text()
            assert old in text
            (package / path).write_text(text.replace(old, new, 1))
        codegen._source_digest.cache_clear()
        keys.append(codegen.source_key("tep_chunk", (200,)))
    codegen._source_digest.cache_clear()
    assert len(set(keys)) == 3
    assert codegen.source_key("tep_chunk", (200,)) != codegen.source_key("tep_chunk", (20,))
    assert codegen.source_key("tep_chunk", (200,)) != codegen.source_key("tep_chunk", (200,), optimize="-O0")
