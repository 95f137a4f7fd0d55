"""The report's figures drawn in parallel and cached (docs/reports.md, "Speed"): the same
files whatever the number of workers; a second report draws nothing and writes the same
files; a changed trajectory redraws exactly the figures that read it; a damaged cache entry
is drawn again, never served; each worker draws with Agg and one BLAS thread."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from report_support import ROOT, tiny_campaigns
from scenarios.campaign import worker_pool
from scenarios.report.build import build_report
from scenarios.report.draw import FigureCache, _worker_setup

CONFIGS = ("baseline", "scripted")  # two campaigns: episode figures, overlays and the comparison
CHANGED = ("scripted", "S1_seed1")  # the episode whose trajectory the invalidation test changes


@pytest.fixture(scope="module")
def dirs(tmp_path_factory) -> list[Path]:
    built = tiny_campaigns(tmp_path_factory)
    root = tmp_path_factory.mktemp("parallel-campaigns")
    out = []
    for c in CONFIGS:  # copies: the invalidation test rewrites one trajectory
        shutil.copytree(built[c], root / c)
        out.append(root / c)
    return out


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _stems(files: dict[str, bytes]) -> set[str]:
    return {name.rsplit(".", 1)[0] for name in files if name.startswith("figures/")}


@pytest.fixture(scope="module")
def serial(dirs, tmp_path_factory):
    """The report drawn in this process with no cache: what every other build must equal."""
    out = tmp_path_factory.mktemp("serial") / "report"
    report = build_report(dirs, out, replicates=50, workers=1, cache=None)
    return report, _files(out)


@pytest.fixture(scope="module")
def cold(dirs, tmp_path_factory):
    """The report drawn on two workers into an empty cache: (report, its folder, the cache)."""
    root = tmp_path_factory.mktemp("cold")
    report = build_report(dirs, root / "report", replicates=50, workers=2, cache=root / "cache")
    return report, root / "report", root / "cache"


def test_one_and_two_workers_write_the_same_files_and_a_second_report_draws_nothing(dirs, serial, cold, tmp_path):
    first, expected = serial
    stems = _stems(expected)
    assert first.figures.drawn == len(stems) and first.figures.cached == 0
    report, out, cache = cold
    assert (report.figures.drawn, report.figures.cached) == (len(stems), 0)
    assert _files(out) == expected
    assert len(list(cache.glob("*.fig"))) == len(stems)
    warm = build_report(dirs, tmp_path / "warm", replicates=50, workers=2, cache=cache)
    assert (warm.figures.drawn, warm.figures.cached, warm.figures.damaged) == (0, len(stems), 0)
    assert _files(tmp_path / "warm") == expected


def _change_trajectory(path: Path) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["xmeas"] = arrays["xmeas"].copy()
    arrays["xmeas"][len(arrays["xmeas"]) // 2, :] *= 1.01  # one sample of every measurement
    np.savez_compressed(path, **arrays)


def test_a_changed_trajectory_redraws_exactly_the_figures_that_read_it(dirs, cold, tmp_path):
    before, before_out, cold_cache = cold
    cache = tmp_path / "cache"
    shutil.copytree(cold_cache, cache)
    config, key = CHANGED
    npz = dirs[CONFIGS.index(config)] / "trajectories" / f"{key}.npz"
    original = npz.read_bytes()
    _change_trajectory(npz)
    try:
        after = build_report(dirs, tmp_path / "after", replicates=50, workers=2, cache=cache)
    finally:
        npz.write_bytes(original)  # the other tests read the campaigns as they were run
    reads = {f"figures/{config}/{key}", f"figures/overlay/{key}"}
    reads |= {s for s in before.figures.keys if s.startswith("figures/comparison_") and s.endswith(f"_{key}")}
    assert set(after.figures.drawn_stems) == reads
    assert after.figures.cached == len(before.figures.keys) - len(reads)
    changed = {s for s in before.figures.keys if before.figures.keys[s] != after.figures.keys[s]}
    assert changed == reads
    old, new = _files(before_out), _files(tmp_path / "after")
    differs = {name.rsplit(".", 1)[0] for name in old if name.startswith("figures/") and old[name] != new[name]}
    assert differs <= reads and f"figures/{config}/{key}" in differs


DAMAGE = {
    "flipped byte": lambda raw: raw[:-100] + bytes([raw[-100] ^ 0x01]) + raw[-99:],
    "truncated": lambda raw: raw[: len(raw) // 2],
    "empty": lambda raw: b"",
    "header garbled": lambda raw: b"{not json" + raw[raw.index(b"\n"):],
}


@pytest.fixture(scope="module")
def one_cached(dirs, tmp_path_factory):
    """A one-campaign report (its episode figures, no overlay: the quickest) and its cache."""
    root = tmp_path_factory.mktemp("one-cached")
    first = build_report([dirs[0]], root / "first", replicates=50, workers=1, cache=root / "cache")
    return first, root


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_a_damaged_cache_entry_is_redrawn_never_served(dirs, one_cached, tmp_path, kind):
    first, root = one_cached
    cache = tmp_path / "cache"
    shutil.copytree(root / "cache", cache)
    stem = sorted(first.figures.keys)[0]
    entry = FigureCache(cache).path(first.figures.keys[stem])
    entry.write_bytes(DAMAGE[kind](entry.read_bytes()))
    again = build_report([dirs[0]], tmp_path / "again", replicates=50, workers=1, cache=cache)
    assert again.figures.drawn_stems == [stem] and again.figures.damaged == 1
    assert _files(tmp_path / "again") == _files(root / "first")
    assert FigureCache(cache).get(first.figures.keys[stem]) is not None  # stored again, whole


def test_a_cache_that_cannot_be_written_leaves_the_report_whole(dirs, one_cached, tmp_path):
    first, root = one_cached
    blocked = tmp_path / "not-a-folder"
    blocked.write_text("a file where the cache would go")
    report = build_report([dirs[0]], tmp_path / "report", replicates=50, workers=1, cache=blocked)
    assert report.figures.drawn == len(first.figures.keys) and report.figures.unstored
    assert _files(tmp_path / "report") == _files(root / "first")


def _worker_state() -> tuple[str, list[int]]:
    import matplotlib
    from threadpoolctl import threadpool_info

    return matplotlib.get_backend(), [i["num_threads"] for i in threadpool_info()]


def test_each_figure_worker_uses_agg_and_one_blas_thread():
    with worker_pool(1, setup=_worker_setup) as pool:
        backend, threads = pool.submit(_worker_state).result()
    assert backend.lower() == "agg" and threads and set(threads) == {1}


def test_report_refuses_a_bad_worker_count(dirs, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "scenarios.cli", "report", str(dirs[0]), "--out",
                           str(tmp_path / "r"), "--workers", "0"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "--workers" in proc.stderr
    assert not (tmp_path / "r").exists()
