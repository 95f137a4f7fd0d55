"""Compiled functions are cached by content hash and equal the interpreted ones."""

import subprocess
import sys

import casadi as ca
import numpy as np

from tep_casadi import codegen


def _square_plus(name, c):
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [x * x + c], ["x"], ["y"])


def test_compile_caches_by_content(tmp_path, monkeypatch):
    monkeypatch.setenv("TEP_ASM_CACHE", str(tmp_path))
    f = codegen.compile_function(_square_plus("cg_test", 1.0))
    assert np.allclose(np.array(f([1, 2, 3])).ravel(), [2, 5, 10])
    libs = list(tmp_path.glob("cg_test_*.so"))
    assert len(libs) == 1
    mtime = libs[0].stat().st_mtime_ns
    codegen.compile_function(_square_plus("cg_test", 1.0))  # same source: reused
    assert libs[0].stat().st_mtime_ns == mtime
    codegen.compile_function(_square_plus("cg_test", 2.0))  # changed model: new library
    assert len(list(tmp_path.glob("cg_test_*.so"))) == 2


def test_fallback_without_compiler_says_so_once():
    code = (
        "import os, warnings; os.environ['TEP_ASM_NO_COMPILE'] = '1'\n"
        "import casadi as ca\n"
        "from tep_casadi import codegen\n"
        "x = ca.SX.sym('x')\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    for _ in range(3): f = codegen.compile_function(ca.Function('g', [x], [2 * x]))\n"
        "    print(len(w), float(f(3)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1", "6.0"]
