"""The report's figures drawn across worker processes and kept in a content-addressed cache.

A figure is a ``FigureJob``: what to draw (episode, overlay or comparison), from which
episodes, under which title, and where in the report it goes. Its cache key is the
sha256 of everything its bytes depend on: the episodes' records, trajectories, accepted
actions and scenario faults, the title, the figure code (the source of the modules that
draw it), the matplotlib, numpy and Pillow versions, the font and rcParams in force, and
the plant limits drawn. The same key means the same bytes, so a second report over the same
campaigns draws nothing and changing one trajectory redraws exactly the figures that read
it (``tests/test_report_parallel.py``).

Drawing runs on ``scenarios.campaign.worker_pool`` (workers die with the report); each
worker uses Agg and one BLAS thread. A worker returns the bytes; only this process writes
them, into the report and the cache, each atomically. A cache entry holds its own sha256
per part and is checked on every read: a damaged one is drawn again, never served.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import sys
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from scenarios.model import CampaignError
from scenarios.report import faults, figures, load
from scenarios.report.load import Attempt, EpisodeRun, Invocation
from tep_casadi.files import DiskFull, atomic_write

KINDS = ("episode", "overlay", "comparison")
CACHE_FORMAT = 1


@dataclass(frozen=True)
class FigureJob:
    kind: str  # one of KINDS
    runs: tuple[EpisodeRun, ...]  # episode: one; overlay: one or more; comparison: (a, b)
    title: str | None  # None: the episode figure's own default title
    stem: str  # the report-relative path without suffix, e.g. "figures/overlay/S1_seed1"


@dataclass
class DrawStats:
    """How many figures were drawn and how many served from the cache (and of the cache
    misses, how many were damaged entries)."""

    drawn: int = 0
    cached: int = 0
    damaged: int = 0
    keys: dict[str, str] = field(default_factory=dict)  # stem -> cache key
    drawn_stems: list[str] = field(default_factory=list)  # the figures drawn, in the report's order
    unstored: str | None = None  # why drawn figures could not be stored in the cache (the report is still whole)


def figure_cache_dir() -> Path:
    """Beside the compiled-model cache (``$TEP_ASM_CACHE`` moves both), as the
    sensitivity tables are."""
    from tep_casadi.codegen import cache_dir

    return cache_dir().parent / "figures"


def _worker_setup() -> None:
    """Worker initializer: Agg (no display is ever opened) and one BLAS thread, since the
    parallelism is across figures (as a campaign's episodes run)."""
    import matplotlib
    from threadpoolctl import threadpool_limits

    matplotlib.use("Agg")
    threadpool_limits(limits=1)


@lru_cache(maxsize=1)
def code_digest() -> str:
    """What a figure's bytes depend on besides its episodes: the drawing code, the library
    versions, the font and rcParams in force, and the plant limits the panels draw (a fault
    panel can draw any reading or valve, its description and a level's volume-to-% formula)."""
    import matplotlib
    import PIL
    from matplotlib import font_manager

    from asm.alarms import ALARMS
    from tep_casadi import constants, tags

    schema = [[t.name, t.unit, t.description, t.hard_low, t.hard_high] for t in tags.XMEAS]
    schema += [[t.name, t.unit, t.description] for t in tags.XMV]
    alarms = [[a.tag, a.limit] for a in ALARMS]
    rc = {k: repr(v) for k, v in sorted(dict.items(matplotlib.rcParams)) if not k.startswith("backend")}
    font = font_manager.findfont(font_manager.FontProperties(family=matplotlib.rcParams["font.family"]))
    h = hashlib.sha256()
    for module in (figures, faults, load, constants, sys.modules[__name__]):
        h.update(inspect.getsource(module).encode())
    h.update(json.dumps([CACHE_FORMAT, matplotlib.__version__, np.__version__, PIL.__version__, font,
                         schema, alarms, load.LATENCY_H, rc], default=str).encode())
    return h.hexdigest()


def _array(h, a: np.ndarray) -> None:
    a = np.ascontiguousarray(a)
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def figure_key(job: FigureJob) -> str:
    """The job's cache key. The episodes' trajectories are hashed as the arrays the figure
    reads (not the .npz bytes, which zip timestamps could vary without a value changing)."""
    h = hashlib.sha256(code_digest().encode())
    h.update(json.dumps([job.kind, job.title]).encode())
    for run in job.runs:
        traj = figures._trajectory(run)  # a missing trajectory is refused here, naming the episode
        h.update(run.result.to_json().encode())
        for a in (traj.time_h, traj.xmeas, traj.xmv, traj.true):
            _array(h, a)
        h.update(json.dumps([traj.xmeas_names, traj.xmv_names, traj.true_names]).encode())
        h.update(json.dumps([[t, figures.action_label(p), p.model_dump_json()] for t, p in run.accepted_actions()],
                            default=str).encode())
        h.update(json.dumps([f.model_dump(mode="json") for f in run.faults]).encode())  # the fault panels
    return h.hexdigest()


def _slim(run: EpisodeRun) -> EpisodeRun:
    """The run as a figure reads it (result, trajectory, accepted attempts, faults), so that
    a model campaign's transcripts are not pickled to the workers."""
    kept = []
    for inv in run.invocations:
        accepted = next((a for a in inv.attempts if a.accepted), None)
        if accepted is not None:
            kept.append(Invocation(inv.time_h, inv.trigger, {}, 0,
                                   (Attempt(accepted.proposal_text, True, (), accepted.held, None),), None))
    return EpisodeRun(run.result, run.trajectory, tuple(kept), run.faults)


def draw(kind: str, runs: tuple[EpisodeRun, ...], title: str | None) -> dict[str, bytes]:
    """One figure's PNG and SVG bytes (the worker's entry point: top level, picklable)."""
    if kind == "episode":
        return figures.draw_episode(runs[0], title)
    if kind == "overlay":
        return figures.draw_overlay(list(runs), title)
    if kind == "comparison":
        return figures.draw_comparison(runs[0], runs[1], title)
    raise ValueError(f"unknown figure kind {kind!r}")


def _draw_job(payload: tuple[str, tuple[EpisodeRun, ...], str | None]) -> dict[str, bytes]:
    return draw(*payload)


class FigureCache:
    """One file per figure, ``<key>.fig``: a JSON header line (the key, then each part's
    format, size and sha256) followed by the parts' bytes, written in one atomic write."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def path(self, key: str) -> Path:
        return self.root / f"{key}.fig"

    def get(self, key: str) -> dict[str, bytes] | None:
        """The parts, or None when absent. Raises ``Damaged`` when the entry does not verify."""
        path = self.path(key)
        try:
            raw = path.read_bytes()
        except (FileNotFoundError, NotADirectoryError):
            return None
        except OSError as exc:
            raise Damaged(f"unreadable: {exc}") from None
        head, sep, body = raw.partition(b"\n")
        try:
            header = json.loads(head)
            parts_meta = header["parts"]
            if header.get("format") != CACHE_FORMAT or header.get("key") != key or not sep:
                raise ValueError("header does not match")
            parts, at = {}, 0
            for meta in parts_meta:
                data = body[at:at + int(meta["size"])]
                at += int(meta["size"])
                if len(data) != int(meta["size"]) or hashlib.sha256(data).hexdigest() != meta["sha256"]:
                    raise ValueError(f"{meta['format']} part fails its sha256")
                parts[str(meta["format"])] = data
            if at != len(body) or set(parts) != set(figures.FORMATS):
                raise ValueError("parts do not add up")
        except (ValueError, KeyError, TypeError) as exc:
            raise Damaged(str(exc)) from None
        return parts

    def put(self, key: str, parts: dict[str, bytes]) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        meta = [{"format": fmt, "size": len(parts[fmt]), "sha256": hashlib.sha256(parts[fmt]).hexdigest()}
                for fmt in figures.FORMATS]
        header = json.dumps({"format": CACHE_FORMAT, "key": key, "parts": meta}).encode()
        atomic_write(self.path(key), header + b"\n" + b"".join(parts[fmt] for fmt in figures.FORMATS))


class Damaged(Exception):
    """A cache entry that does not verify (internal: it is redrawn)."""


def draw_figures(jobs: list[FigureJob], out_dir: Path, workers: int = 1, cache: Path | None = None) -> DrawStats:
    """Write every job's PNG and SVG under ``out_dir``: from ``cache`` where it holds the
    figure, else drawn (in this process with one worker, on ``workers`` processes
    otherwise) and then stored there. ``cache=None`` draws everything and stores nothing."""
    from scenarios.campaign import worker_pool

    if workers < 1:
        raise CampaignError(f"--workers must be at least 1, not {workers}")
    stems = [j.stem for j in jobs]
    if len(set(stems)) != len(stems):
        raise ValueError("two figures of the report would have the same name")  # a bug, not bad input
    out_dir = Path(out_dir)
    store = None if cache is None else FigureCache(cache)
    stats = DrawStats()
    todo: list[tuple[FigureJob, str]] = []
    for job in jobs:
        key = figure_key(job)
        stats.keys[job.stem] = key
        parts = None
        if store is not None:
            try:
                parts = store.get(key)
            except Damaged:
                stats.damaged += 1
        if parts is None:
            todo.append((job, key))
        else:
            figures.write_rendered(parts, out_dir / job.stem)
            stats.cached += 1
    payloads = [(job.kind, tuple(_slim(r) for r in job.runs), job.title) for job, _ in todo]
    if workers == 1 or len(todo) <= 1:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1):
            results = map(_draw_job, payloads)
            _keep(todo, results, out_dir, store, stats)
    else:
        pool = worker_pool(min(workers, len(todo)), setup=_worker_setup)
        try:
            _keep(todo, pool.map(_draw_job, payloads), out_dir, store, stats)
        except BrokenProcessPool:
            raise CampaignError("a figure worker died (killed, or out of memory) before every figure was drawn; "
                                "run the report again (the figures drawn are in the cache)") from None
        finally:
            pool.shutdown(cancel_futures=True)
    return stats


def _keep(todo: list[tuple[FigureJob, str]], results, out_dir: Path, store: FigureCache | None,
          stats: DrawStats) -> None:
    for (job, key), parts in zip(todo, results):
        if store is not None and stats.unstored is None:
            try:
                store.put(key, parts)
            except (OSError, DiskFull) as exc:  # a cache is a saving, not a reason to fail the report
                stats.unstored = f"{store.root}: {exc}"
        figures.write_rendered(parts, out_dir / job.stem)
        stats.drawn += 1
        stats.drawn_stems.append(job.stem)
