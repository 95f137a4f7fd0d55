"""Test helpers (kernel_harness) live beside the tests; compiled model code goes to the
cache named by TEP_ASM_CACHE (CI sets it inside its virtual environment)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
