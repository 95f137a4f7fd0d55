"""The layering rule (docs/architecture.md), read from the source with ``ast``, lazy
imports inside functions included.

    tep_casadi   the plant and its regulatory layer   imports none of the layers above
    estimation   the operator's model                 imports neither asm nor scenarios
    asm          the decision layer                   does not import scenarios
    scenarios    the benchmark: runs supervisors, the only reader of the true plant's state
    face         every ``cli`` module, ``scenarios.report``, ``scenarios.studies`` and ``tep_asm``
                 (the inspect_ai tasks): imported by nothing below it; a study may use the
                 report's drawing, the report (which draws what a campaign wrote) never runs a study

No import cycle between modules anywhere. A concept two layers need lives in the lower one.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("tep_casadi", "estimation", "asm", "scenarios", "tep_asm")
FORBIDDEN = {"tep_casadi": {"estimation", "asm", "scenarios"}, "estimation": {"asm", "scenarios"},
             "asm": {"scenarios"}, "scenarios": set(), "tep_asm": set()}


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules(root: Path = ROOT) -> dict[str, Path]:
    return {_module_name(p, root): p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}


def _resolve(module: str, node: ast.ImportFrom) -> str:
    """The absolute module a ``from ... import`` names (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base[: len(base) - node.level + (1 if _is_package(module) else 0)]
    return ".".join(base + ([node.module] if node.module else []))


def _is_package(module: str) -> bool:
    return (ROOT / Path(*module.split(".")) / "__init__.py").exists()


def imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Project module -> project modules it imports, at any depth of its code."""
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                src = _resolve(name, node)
                # ``from pkg import sub`` imports the submodule when there is one
                targets = [f"{src}.{a.name}" if f"{src}.{a.name}" in modules else src for a in node.names]
            else:
                continue
            for t in targets:
                while t and t not in modules:  # ``import a.b.c`` of a name inside a module
                    t = t.rpartition(".")[0]
                if t and t != name:
                    edges.add(t)
        graph[name] = edges
    return graph


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def is_face(module: str) -> bool:
    return (module.split(".")[-1] == "cli" or _within(module, "scenarios.report") or _within(module, "scenarios.studies")
            or _within(module, "tep_asm"))


def violations(graph: dict[str, set[str]]) -> list[str]:
    """Every import against the rule, as ``a -> b (why)``."""
    out = []
    for a, targets in sorted(graph.items()):
        layer = a.split(".")[0]
        for b in sorted(targets):
            if b.split(".")[0] in FORBIDDEN[layer]:
                out.append(f"{a} -> {b} ({layer} never imports {b.split('.')[0]})")
            elif is_face(b) and not is_face(a):
                out.append(f"{a} -> {b} (the command line and reports are imported by nothing below them)")
            elif _within(a, "scenarios.report") and _within(b, "scenarios.studies"):
                out.append(f"{a} -> {b} (the report draws what a campaign wrote; it never runs a study)")
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The non-trivial strongly connected components (Tarjan), each a list of modules."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


GRAPH = imports(_modules())


def test_every_layer_imports_only_below_itself():
    assert not violations(GRAPH), "imports against the layering:\n" + "\n".join(violations(GRAPH))


def test_no_import_cycle_between_modules():
    assert not cycles(GRAPH), f"import cycles: {cycles(GRAPH)}"


def test_the_reader_catches_what_it_is_meant_to(tmp_path):
    """The checks themselves can fail: a lazy upward import inside a function, a relative
    import into the face, the report running a study, a benchmark module importing a study
    and a two-module cycle are each reported."""
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "tep_casadi" / "plant.py").write_text("def f():\n    from estimation import ekf\n")
    (tmp_path / "estimation" / "ekf.py").write_text("import tep_casadi.plant\n")
    (tmp_path / "asm" / "cli.py").write_text("")
    (tmp_path / "asm" / "loop.py").write_text("from . import cli\n")
    (tmp_path / "scenarios" / "a.py").write_text("from scenarios import b\n")
    for sub in ("report", "studies"):
        (tmp_path / "scenarios" / sub).mkdir()
        (tmp_path / "scenarios" / sub / "__init__.py").write_text("")
    (tmp_path / "scenarios" / "studies" / "soundness.py").write_text("from scenarios.report import draw\n")
    (tmp_path / "scenarios" / "report" / "draw.py").write_text("def f():\n    from scenarios.studies import soundness\n")
    (tmp_path / "scenarios" / "episode.py").write_text("import scenarios.studies.soundness\n")
    (tmp_path / "scenarios" / "b.py").write_text("import scenarios.a\n")
    (tmp_path / "scenarios" / "campaign.py").write_text("def f():\n    import tep_asm.tasks\n")
    (tmp_path / "tep_asm" / "tasks.py").write_text("import scenarios.episode\n")
    global ROOT
    saved, ROOT = ROOT, tmp_path
    try:
        graph = imports(_modules(tmp_path))
    finally:
        ROOT = saved
    found = violations(graph)
    assert any(v.startswith("tep_casadi.plant -> estimation.ekf") for v in found)
    assert any(v.startswith("asm.loop -> asm.cli") for v in found)
    assert any(v.startswith("scenarios.report.draw -> scenarios.studies.soundness (the report") for v in found)
    assert any(v.startswith("scenarios.episode -> scenarios.studies.soundness") for v in found)
    assert not any(v.startswith("scenarios.studies.soundness ->") for v in found)  # a study may draw
    assert any(v.startswith("scenarios.campaign -> tep_asm.tasks") for v in found)  # the inspect tasks are a face
    assert not any(v.startswith("tep_asm.tasks ->") for v in found)
    assert ["scenarios.a", "scenarios.b"] in cycles(graph)
    assert ["estimation.ekf", "tep_casadi.plant"] in cycles(graph)


@pytest.mark.parametrize("module, absent", [
    ("asm.llm.supervisor", "scenarios"),  # loading the model supervisor does not load the benchmark
    ("asm.loop", "scenarios"),
    ("estimation.ekf", "asm"),
    ("tep_casadi.regulatory.closed_loop", "estimation"),
])
def test_importing_a_layer_loads_nothing_above_it(module, absent):
    code = (f"import sys, {module}; bad = sorted(m for m in sys.modules if m == {absent!r} "
            f"or m.startswith({absent + '.'!r})); print(bad); raise SystemExit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.parametrize("config_name", ["scripted", "scripted-oracle"])
def test_only_the_benchmark_reads_the_true_plants_state(monkeypatch, config_name):
    """At run time, not only in the imports: every read of the true plant's state during a
    supervised episode (the closed loop's ``state`` and its plant's ``state``) comes from
    the benchmark (scoring, the oracle's start) or the plant's own layer; none from the
    decision layer or the estimator. Shadow instances are the layer's own and not watched."""
    from scenarios import episode
    from scenarios.campaign import BENCHMARK
    from scenarios.configs import config
    from scenarios.model import load_suite
    from tep_casadi.regulatory.closed_loop import ClosedLoopSimulator
    from tep_casadi.simulator import PlantSimulator

    readers: list[str] = []
    true_ids: set[int] = set()

    class SpyPlant(PlantSimulator):
        def __getattribute__(self, name):
            if name == "state":
                readers.append(sys._getframe(1).f_globals.get("__name__", "?"))
            return super().__getattribute__(name)

    original_state = ClosedLoopSimulator.state

    def state(self):
        if id(self) in true_ids:
            readers.append(sys._getframe(1).f_globals.get("__name__", "?"))
        return original_state.fget(self)

    original_for = episode.simulator_for

    def simulator_for(*args, **kwargs):
        sim = original_for(*args, **kwargs)
        true_ids.add(id(sim))
        sim.plant.__class__ = SpyPlant
        return sim

    monkeypatch.setattr(ClosedLoopSimulator, "state", property(state))
    monkeypatch.setattr(episode, "simulator_for", simulator_for)
    scenario = load_suite(BENCHMARK).scenario("S1")
    result = episode.run_supervised_episode(scenario, 1, config(config_name), horizon_h=3.0)
    assert result.invocations >= 1  # the layer was invoked and judged proposals
    layers = {m.split(".")[0] for m in readers}
    assert "scenarios" in layers  # the spy sees the benchmark's own reads
    assert not layers & {"asm", "estimation"}, sorted({m for m in readers if m.split(".")[0] in ("asm", "estimation")})
