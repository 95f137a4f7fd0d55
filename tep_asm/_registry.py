"""inspect_ai's entry point (``[project.entry-points.inspect_ai]``): importing the tasks
registers them under ``tep_asm/``."""

from tep_asm.tasks import benchmark_v1, benchmark_v2, benchmark_v3  # noqa: F401
