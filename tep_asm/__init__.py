"""The benchmark as inspect_ai tasks: ``inspect eval tep_asm/benchmark_v2 --model PROVIDER/MODEL``.

A face on top of the benchmark, as the command line is: it imports ``scenarios`` and
``asm`` and nothing imports it. The package is named for the distribution so that
inspect's registry names its tasks ``tep_asm/<task>`` (``docs/plugging-in.md``).
"""
