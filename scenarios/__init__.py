"""scenarios: the benchmark, the only layer that touches the true plant's state.

Suites and scenarios (``model``, ``data``), configurations (``configs``), one episode
(``episode``) and campaigns of them (``campaign``), ground truth (``truth``), statistics
(``stats``, ``compare``, ``results``), the report drawn from what a campaign wrote
(``report``), the studies that run the plant again, and the ways in: the CLI
(``cli``), the MCP server (``mcp_server``) and the Gymnasium environment (``gym_env``).
It may import every layer below. Start with ``episode.run_episode``; docs/benchmark.md.
"""
