"""Every measured result in the docs, with the commit it was measured at, and whether the
code it depends on has changed since.

    python docs/scripts/results_status.py [--root .] [--check]

A measured table or figure carries, beside it, one provenance line:

    Measured at `<commit>` on <YYYY-MM-DD> by `<command>`; depends on `<path>`, `<path>`.

The paths are files or directories of the repository (`asm/validator.py`, `estimation/`).
A result is *stale* when one of them differs at HEAD from its commit (``git diff
<commit> HEAD -- <paths>``), listed with the commits since that touched them (``git log
<commit>..HEAD -- <paths>``): its numbers may no longer be what that command gives.
``--check`` exits 1 when any result is stale, unknown, or a results page has none.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

LINE = re.compile(r"Measured at `(?P<commit>[0-9a-f]{7,40})` on (?P<date>\d{4}-\d{2}-\d{2}) by "
                  r"`(?P<command>[^`]+)`; depends on (?P<deps>`[^`]+`(?:, `[^`]+`)*)\.")
DEP = re.compile(r"`([^`]+)`")
RESULTS = "docs/results"  # every page here is a measured result and must carry a provenance line


class State(str, Enum):
    CURRENT = "current"
    STALE = "stale"
    UNKNOWN = "unknown commit"  # not in this clone's history (a shallow clone, or a typo)
    MISSING = "no provenance line"


@dataclass(frozen=True)
class Result:
    page: str
    line: int
    commit: str
    date: str
    command: str
    depends: tuple[str, ...]
    state: State
    changed_by: tuple[str, ...]  # the commits since that touched what it depends on


def _git(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=False)


def _judge(root: Path, commit: str, deps: tuple[str, ...]) -> tuple[State, tuple[str, ...]]:
    if _git(root, "rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}").returncode != 0:
        return State.UNKNOWN, ()
    log = _git(root, "log", "--format=%h", f"{commit}..HEAD", "--", *deps)
    if log.returncode != 0:
        return State.UNKNOWN, ()
    since = tuple(log.stdout.split())
    # commits that touched a file and a later one that put it back leave the code as it
    # was measured: what counts is whether it differs now, not whether it was touched
    if since and _git(root, "diff", "--quiet", commit, "HEAD", "--", *deps).returncode == 0:
        return State.CURRENT, ()
    return (State.STALE if since else State.CURRENT), since


def pages(root: Path) -> list[Path]:
    docs = root / "docs"
    return sorted([*docs.rglob("*.md"), root / "README.md"]) if docs.is_dir() else []


def scan(root: Path) -> list[Result]:
    """Every provenance line in the docs and the README, judged against the history; a
    page under docs/results without one is reported as such."""
    out: list[Result] = []
    for page in pages(root):
        if not page.is_file():
            continue
        rel = page.relative_to(root).as_posix()
        found = False
        for n, text in enumerate(page.read_text(encoding="utf-8").splitlines(), start=1):
            for m in LINE.finditer(text):
                found = True
                deps = tuple(DEP.findall(m["deps"]))
                state, since = _judge(root, m["commit"], deps)
                out.append(Result(rel, n, m["commit"], m["date"], m["command"], deps, state, since))
        if not found and rel.startswith(RESULTS + "/"):
            out.append(Result(rel, 0, "", "", "", (), State.MISSING, ()))
    return out


def table(results: list[Result]) -> str:
    lines = ["| page | line | commit | date | state | changed since | depends on |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in results:
        since = ", ".join(r.changed_by[:5]) + (f" (+{len(r.changed_by) - 5})" if len(r.changed_by) > 5 else "")
        lines.append(f"| {r.page} | {r.line} | {r.commit or '-'} | {r.date or '-'} | {r.state.value} | "
                     f"{since or '-'} | {', '.join(r.depends) or '-'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=".", help="the repository (default: .)")
    ap.add_argument("--check", action="store_true", help="exit 1 if any result is stale, unknown or missing")
    args = ap.parse_args(argv)
    root = Path(args.root)
    if _git(root, "rev-parse", "--git-dir").returncode != 0:
        print(f"results_status: {root} is not a git repository", file=sys.stderr)
        return 2
    results = scan(root)
    print(table(results))
    bad = [r for r in results if r.state is not State.CURRENT]
    print(f"\n{len(results)} results, {len(results) - len(bad)} current, {len(bad)} stale, unknown or missing")
    return 1 if args.check and bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
