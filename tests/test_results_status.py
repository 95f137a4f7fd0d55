"""The results listing (docs/scripts/results_status.py): every measured page names its
commit, and a result measured before a change to what it depends on is flagged."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("results_status", ROOT / "docs" / "scripts" / "results_status.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up by name
    spec.loader.exec_module(mod)
    return mod


def _git(root: Path, *args: str) -> str:
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t", "PATH": "/usr/bin:/bin:/usr/local/bin"}
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True,
                          env=env).stdout.strip()


def test_a_result_measured_before_a_change_to_its_code_is_flagged(tmp_path):
    tool = _tool()
    _git(tmp_path, "init", "-q")
    (tmp_path / "pkg").mkdir()
    (tmp_path / "other").mkdir()
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "other" / "b.py").write_text("y = 1\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "one")
    measured = _git(tmp_path, "rev-parse", "--short", "HEAD")
    results = tmp_path / "docs" / "results"
    results.mkdir(parents=True)
    (results / "stale.md").write_text(
        f"| a |\n| --- |\n| 1 |\n\nMeasured at `{measured}` on 2026-01-01 by `python run.py`; depends on `pkg/`.\n")
    (results / "fresh.md").write_text(
        f"Measured at `{measured}` on 2026-01-01 by `python run.py`; depends on `other/b.py`.\n")
    (results / "bare.md").write_text("| a |\n| --- |\n| 1 |\n")
    (results / "typo.md").write_text("Measured at `deadbeef` on 2026-01-01 by `x`; depends on `pkg/`.\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "results")
    (tmp_path / "pkg" / "a.py").write_text("x = 2\n")
    _git(tmp_path, "commit", "-qam", "change the code the result depends on")
    change = _git(tmp_path, "rev-parse", "--short", "HEAD")

    by_page = {r.page: r for r in tool.scan(tmp_path)}
    assert by_page["docs/results/stale.md"].state is tool.State.STALE
    assert by_page["docs/results/stale.md"].changed_by == (change,)
    assert by_page["docs/results/stale.md"].line == 5
    assert by_page["docs/results/fresh.md"].state is tool.State.CURRENT
    assert by_page["docs/results/bare.md"].state is tool.State.MISSING
    assert by_page["docs/results/typo.md"].state is tool.State.UNKNOWN
    assert tool.main(["--root", str(tmp_path), "--check"]) == 1
    assert tool.main(["--root", str(tmp_path)]) == 0

    # a change undone leaves the code as it was measured: current again, whatever touched it
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    _git(tmp_path, "commit", "-qam", "put it back")
    assert {r.page: r for r in tool.scan(tmp_path)}["docs/results/stale.md"].state is tool.State.CURRENT


def test_not_a_repository_is_one_line_and_exit_2(tmp_path, capsys):
    assert _tool().main(["--root", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a git repository" in err[0]


def test_the_repositorys_own_results_name_their_commit_and_existing_dependencies():
    tool = _tool()
    results = tool.scan(ROOT)
    assert results, "no provenance line anywhere in the docs"
    missing = [r.page for r in results if r.state is tool.State.MISSING and r.page.startswith(tool.RESULTS + "/")]
    assert missing == [], f"results pages without a provenance line: {missing}"
    unknown = [f"{r.page}:{r.line} {r.commit}" for r in results if r.state is tool.State.UNKNOWN]
    assert unknown == [], f"provenance lines naming a commit this history does not have: {unknown}"
    absent = [f"{r.page}:{r.line} {dep}" for r in results for dep in r.depends if not (ROOT / dep).exists()]
    assert absent == [], f"dependencies that are not in the repository: {absent}"
