"""Campaigns: every (scenario, seed) of a frozen suite under one configuration.

Layout of a campaign directory:
    manifest.json     suite hash, package version and git commit, configuration
    suite.json        the suite run, as the canonical JSON its hash covers (the report reads its faults)
    episodes/         one JSON file per episode, each written atomically (the unit of resumption)
    trajectories/     each episode's decimated trajectory (every XMEAS, XMV and true output, 0.1 h), .npz
    episodes.jsonl    all episodes, one line each, rebuilt atomically after every episode
    summary.json      in-constraint fractions and secondary endpoints
    table.md          the paper's Table 1 row for this configuration

A run killed at any point (SIGKILL included) resumes with ``resume=True``: episodes
with a file are kept, the others are run, none is lost or duplicated. Runs on any
``concurrent.futures.Executor``: a process pool by default, a dask.distributed cluster
with ``scheduler`` (an address, or ``local:N`` for a LocalCluster of N processes).
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import CancelledError, Executor, ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, replace
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import NamedTuple

from pydantic import BaseModel, ConfigDict, ValidationError
from threadpoolctl import threadpool_limits

from tep_casadi.files import DirectoryLock, atomic_write, remove_stale_temporaries

from scenarios.configs import Config, ModelOptions, Supervision, config
from scenarios.episode import EpisodeResult, run_episode
from scenarios.model import CampaignError, Scenario, Suite, load_suite
from scenarios.results import CampaignSummary, ladder_markdown, summarize, table_row_markdown

DATA = Path(__file__).resolve().parent / "data"
BENCHMARK = DATA / "benchmark.json"
FROZEN_MANIFEST = DATA / "manifest.json"
BENCHMARK_V2 = DATA / "benchmark_v2.json"
BENCHMARK_V3 = DATA / "benchmark_v3.json"
# each frozen suite's manifest, by the suite's name: the first suite's file is as it always was
FROZEN_MANIFESTS = {"tep-asm-benchmark-v1": FROZEN_MANIFEST, "tep-asm-benchmark-v2": DATA / "manifest_v2.json",
                    "tep-asm-benchmark-v3": DATA / "manifest_v3.json"}


class FrozenManifest(BaseModel):
    """The committed freeze of the benchmark suite (scenarios/data/manifest.json)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    suite: str
    sha256: str
    frozen_utc: str
    class_a_non_inferiority_margin: float  # allowed drop in class-A in-constraint fraction vs reference


class BlasRecord(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    library: str  # threadpoolctl's internal_api: openblas, mkl, blis
    version: str | None
    architecture: str | None  # the kernel family in use (OpenBLAS: Haswell, SkylakeX, Zen, ...)
    threads: int


class CampaignManifest(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", protected_namespaces=())
    suite: str
    suite_sha256: str
    unfrozen: bool
    config: str
    package_version: str
    git_commit: str | None
    created_utc: str
    horizon_h: float
    seeds: tuple[int, ...]
    class_a_non_inferiority_margin: float | None
    # model configurations only: the two prompt parts' hashes (asm.prompt), the model
    # configuration itself and how responses were obtained
    prompt_part_a_sha256: str | None = None
    prompt_part_b_sha256: str | None = None
    model: dict | None = None
    cache_mode: str | None = None
    replicate: int | None = None
    # the BLAS the episodes computed with: its kernels are chosen per processor family (or by
    # OPENBLAS_CORETYPE), and two families round differently, so two runs' bytes compare only
    # under the same one (None: a campaign from before it was recorded)
    blas: BlasRecord | None = None


def _kernels(b: BlasRecord) -> tuple[str, str | None, str | None]:
    """What decides the rounding; the thread count does not enter (one campaign's episodes
    are byte-identical on one worker or two)."""
    return b.library, b.version, b.architecture


def _blas_line(b: BlasRecord) -> str:
    return f"{b.library} {b.version or '?'} {b.architecture or '?'} kernels, {b.threads} threads"


def blas_record() -> BlasRecord | None:
    """The first BLAS numpy's process has loaded, as threadpoolctl reads it."""
    from threadpoolctl import threadpool_info

    for lib in threadpool_info():
        if lib.get("user_api") == "blas":
            return BlasRecord(library=lib.get("internal_api", "unknown"), version=lib.get("version"),
                              architecture=lib.get("architecture"), threads=int(lib.get("num_threads", 1)))
    return None


def load_frozen(suite_name: str = "tep-asm-benchmark-v1") -> FrozenManifest | None:
    """The committed freeze of the suite called ``suite_name`` (None: never frozen)."""
    path = FROZEN_MANIFESTS.get(suite_name)
    if path is None or not path.exists():
        return None
    return FrozenManifest.model_validate_json(path.read_text())


def check_frozen(suite: Suite, unfrozen: bool) -> FrozenManifest | None:
    """Refuse a suite whose hash differs from its frozen manifest (or that has none),
    unless ``unfrozen``."""
    frozen = load_frozen(suite.name)
    digest = suite.sha256()
    if frozen is None:
        if not unfrozen:
            raise CampaignError(f"suite {suite.name} has no frozen manifest; pass --unfrozen to run it with its "
                                "results marked unfrozen")
        return None
    if digest != frozen.sha256 and not unfrozen:
        raise CampaignError(f"suite {suite.name} has hash {digest}, but the frozen manifest says {frozen.sha256}; "
                            "refreeze it or pass --unfrozen to run it with its results marked unfrozen")
    return frozen if digest == frozen.sha256 else None


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def package_version() -> str:
    try:
        return version("tep-asm")
    except PackageNotFoundError:
        return "unknown"


def episode_key(scenario_id: str, seed: int) -> str:
    return f"{scenario_id}_seed{seed}"


def _episode_job(scenario_json: str, seed: int, name: str, horizon_h: float, trajectory: str | None,
                 model: str | None = None) -> str:
    """Worker entry point (top level, so any executor can pickle it): the episode record
    and its wall time, as JSON. The parallelism is across episodes, so each runs with one
    BLAS thread: with two workers on two cores, BLAS's own threads made the EKF's 97 x 97
    products about three times slower (measured, docs/benchmark.md)."""
    with threadpool_limits(limits=1):
        t0 = time.perf_counter()
        scenario = Scenario.model_validate_json(scenario_json)
        path = None if trajectory is None else Path(trajectory)
        log = None if path is None else path.with_name(path.name.removesuffix(".npz") + ".log.jsonl")
        opts = None if model is None else ModelOptions(**json.loads(model))
        result = run_episode(scenario, seed, config(name), horizon_h, trajectory_path=path, log_path=log, model=opts)
        return json.dumps({"result": json.loads(result.to_json()), "wall_s": round(time.perf_counter() - t0, 4)})


def run_episodes(suite: Suite, jobs: Iterable[tuple[Scenario, int, Config]], executor: Executor,
                 on_result: Callable[[EpisodeResult, float], None], trajectories: Path | None = None,
                 model: ModelOptions | None = None) -> None:
    """Run episodes on ``executor``; with ``trajectories`` each episode also saves its
    decimated trajectory there (every tag, 0.1 h) as <scenario>_seed<n>.npz."""
    opts = None if model is None else json.dumps(asdict(model))
    futures = [executor.submit(_episode_job, s.model_dump_json(by_alias=True), seed, cfg.label, suite.horizon_h,
                               None if trajectories is None else str(trajectories / f"{episode_key(s.id, seed)}.npz"),
                               opts)
               for s, seed, cfg in jobs]
    for fut in as_completed(futures):
        out = json.loads(fut.result())
        on_result(EpisodeResult.model_validate(out["result"]), out["wall_s"])


class Progress:
    """A one-line progress bar on a terminal, one line per episode otherwise."""

    def __init__(self, total: int, done: int, stream=sys.stderr) -> None:
        self.total, self.done, self.stream = total, done, stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()

    def update(self, result: EpisodeResult) -> None:
        self.done += 1
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        status = "ok" if result.success else f"trip {result.trip_reason} at {result.time_to_trip_h} h"
        line = (f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} "
                f"{result.scenario} seed {result.seed}: {status}")
        self.stream.write(("\r" + line.ljust(100)) if self.tty else line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")


def read_episode_files(out: Path, config: str) -> dict[str, EpisodeResult]:
    """The finished episodes of the campaign in ``out``; one of another configuration is
    an error (a directory two campaigns wrote into)."""
    results = {}
    for path in sorted((out / "episodes").glob("*.json")):
        try:
            r = EpisodeResult.model_validate_json(path.read_text())
        except (ValidationError, ValueError) as exc:
            raise CampaignError(f"{path} is not a valid episode record: {exc}") from None
        _one_config(path, [r], config)
        results[episode_key(r.scenario, r.seed)] = r
    return results


def _one_config(path: Path, episodes: list[EpisodeResult], config: str) -> None:
    """Refuse episodes of another configuration than the campaign's (a directory two
    campaigns wrote into)."""
    mixed = sorted({e.config for e in episodes} - {config})
    if mixed:
        raise CampaignError(f"{path} holds episodes of config {', '.join(mixed)} in a campaign of {config!r}: "
                            "the directory mixes two campaigns")


def _ordered(suite: Suite, results: dict[str, EpisodeResult]) -> list[EpisodeResult]:
    return [results[episode_key(s.id, seed)] for s in suite.scenarios for seed in suite.seeds
            if episode_key(s.id, seed) in results]


def preflight(cfg: Config, opts: ModelOptions) -> dict[str, str]:
    """Refuse a model campaign before anything runs: a cache directory missing for record
    or replay, a negative replicate, a missing key (unless replaying), a Part A changed
    since its freeze. Returns both prompt parts' hashes for the manifest."""
    from asm.llm.cache import CacheMode
    from asm.llm.configs import KeyMissing
    from asm.prompt import PromptError, system_prompt

    mode = opts.cache_mode()
    if mode is not CacheMode.OFF and not opts.cache_dir:
        raise CampaignError(f"configuration {cfg.name} in mode {mode.value} needs --cache DIR")
    if mode is CacheMode.REPLAY and not Path(opts.cache_dir).is_dir():
        raise CampaignError(f"--cache {opts.cache_dir} does not exist: nothing to replay")
    if opts.replicate < 0:
        raise CampaignError(f"--replicate must be >= 0, not {opts.replicate}")
    if mode is not CacheMode.REPLAY:
        try:
            cfg.model.api_key()
        except KeyMissing as exc:
            raise CampaignError(str(exc)) from None
    try:
        return system_prompt().hashes()
    except PromptError as exc:
        raise CampaignError(str(exc)) from None


def run_campaign(cfg: Config | str, out: Path, suite_path: Path = BENCHMARK, workers: int = 2,
                 resume: bool = False, unfrozen: bool = False, executor: Executor | None = None,
                 progress_stream=None, model: ModelOptions | None = None,
                 scheduler: str | None = None) -> CampaignSummary:
    """Run (or resume) a campaign; returns its summary. ``cfg`` is a row of the
    configuration table or its name; for a model configuration ``model`` says how
    responses are obtained (its key, cache and mode are checked before anything is
    written). Only a model campaign computes anything of the prompt. ``scheduler`` runs
    it on a dask cluster (``workers`` is then unused): an address is connected to, and
    ``local:N`` started, before anything is written."""
    cfg = cfg if isinstance(cfg, Config) else config(cfg)
    progress_stream = progress_stream or sys.stderr  # looked up now: a caller may have replaced it
    suite = load_suite(suite_path)
    frozen = check_frozen(suite, unfrozen)
    model_record, hashes = None, {}
    if cfg.supervision is Supervision.MODEL:
        model = model or ModelOptions()
        hashes = preflight(cfg, model)
        model_record = cfg.model.model_dump(mode="json")
    else:
        model = None
    if workers < 1:
        raise CampaignError(f"--workers must be at least 1, not {workers}")
    check_workers(workers)
    if scheduler is not None and executor is not None:
        raise CampaignError("give a scheduler or an executor, not both")
    n_local = None if scheduler is None else _local_workers(scheduler)
    if scheduler is not None and model is not None and model.cache_dir:
        model = replace(model, cache_dir=str(Path(model.cache_dir).absolute()))  # a worker's cwd is its own
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CampaignError(f"--out {out} exists and is not a directory")
    manifest = CampaignManifest(
        suite=suite.name, suite_sha256=suite.sha256(), unfrozen=frozen is None, config=cfg.label,
        package_version=package_version(), git_commit=git_commit(),
        created_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"), horizon_h=suite.horizon_h,
        seeds=suite.seeds, class_a_non_inferiority_margin=None if frozen is None else frozen.class_a_non_inferiority_margin,
        **hashes, model=model_record, cache_mode=None if model is None else model.mode,
        replicate=None if model is None else model.replicate, blas=blas_record(),
    )
    with ExitStack() as stack:
        lost = NO_LOSS
        if scheduler is not None:  # connected (or started) before --out is created: a bad address writes nothing
            executor, lost = stack.enter_context(dask_executor(scheduler, n_local))
        created = not out.exists()
        make_out(out)
        try:
            with DirectoryLock(out, "campaign") as lock:
                if lock.took_over:
                    progress_stream.write(f"{out}: taking over the lock its last holder left ({lock.took_over})\n")
                return _run_locked(cfg, suite, manifest, out, workers, resume, executor, progress_stream, model, lost)
        except CampaignError:
            if created and not any(out.iterdir()):
                out.rmdir()  # a refused new campaign leaves nothing behind
            raise


WORKERS_PER_CPU = 4  # a pool of more processes than this per core only thrashes: episodes are CPU-bound


def max_workers() -> int:
    """The most worker processes a command's pool may have on this machine."""
    return WORKERS_PER_CPU * (os.cpu_count() or 1)


def check_workers(workers: int, flag: str = "--workers") -> None:
    """Refuse a pool larger than the machine can run (each worker is a whole process)."""
    if workers > max_workers():
        raise CampaignError(f"argument {flag}: {workers} worker processes; at most {max_workers()} here "
                            f"({WORKERS_PER_CPU} per core, {os.cpu_count() or 1} cores)")


def make_out(out: Path, flag: str = "--out") -> None:
    """Create an output directory (and its parents), or one line saying why it cannot be."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CampaignError(f"argument {flag}: cannot create {out}: {exc.strerror or exc}") from None


CONNECT_TIMEOUT_S = 10  # how long a --scheduler address has to answer, its handshake included
LOCAL = "local:"


class ClusterLoss(NamedTuple):
    """The exceptions by which a dask cluster says it lost a campaign's work (none for a
    process pool, whose BrokenProcessPool is caught on its own)."""

    killed: tuple[type[BaseException], ...] = ()  # an episode's workers died on every try
    disconnected: tuple[type[BaseException], ...] = ()  # the scheduler is gone


NO_LOSS = ClusterLoss()


def _local_workers(scheduler: str) -> int | None:
    """N of ``local:N``, refused unless a positive integer; None for an address."""
    if not scheduler.startswith(LOCAL):
        return None
    n = scheduler[len(LOCAL):]
    if not re.fullmatch(r"[0-9]+", n) or int(n) < 1:
        raise CampaignError(f"--scheduler {scheduler}: local:N needs N, the number of worker processes, "
                            "as a positive integer")
    return int(n)


@contextmanager
def dask_executor(scheduler: str, n_local: int | None = None
                  ) -> Iterator[tuple[Executor, ClusterLoss]]:
    """A ``concurrent.futures`` executor on a dask cluster, and the exceptions that mean
    the cluster lost the campaign's work; closed (and a local cluster stopped) on exit.
    One task per worker process (threads_per_worker=1), as a process pool runs them.
    ``distributed`` is imported here only: a campaign without a scheduler never needs it."""
    try:
        from distributed import Client, KilledWorker, LocalCluster
        from distributed.comm import CommClosedError
    except ImportError:
        raise CampaignError(f"--scheduler {scheduler}: needs the distributed extra "
                            "(pip install -e \".[distributed]\")") from None
    with ExitStack() as stack:
        if n_local is not None:
            cluster = stack.enter_context(LocalCluster(n_workers=n_local, threads_per_worker=1, processes=True,
                                                       dashboard_address=None))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                _handshake(scheduler)
                client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
            except OSError:  # refused, unresolvable or timed out: dask's message says only the last
                raise CampaignError(f"--scheduler {scheduler}: no dask scheduler answered there within "
                                    f"{CONNECT_TIMEOUT_S} s") from None
            except (ValueError, TypeError) as exc:
                why = (str(exc).splitlines() or [type(exc).__name__])[0]
                raise CampaignError(f"--scheduler {scheduler}: not a dask scheduler address ({why}); give "
                                    "tcp://HOST:PORT or local:N") from None
            stack.callback(_close_quietly, client)
        executor = client.get_executor(pure=False)  # each submission a task of its own, never a cached one
        stack.callback(executor.shutdown, wait=False)  # cancels what is queued (a running task runs to its end)
        # a lost scheduler cancels the client's futures (CancelledError) or closes its comm
        yield executor, ClusterLoss(killed=(KilledWorker,), disconnected=(CommClosedError, CancelledError))


def _handshake(scheduler: str) -> None:
    """Connect to ``scheduler`` and take its handshake within CONNECT_TIMEOUT_S, then hang
    up. dask's own ``connect`` bounds the TCP connection by its timeout but then waits for
    the peer's handshake without one, so a listener that accepts and never answers held a
    campaign for as long as it stayed up; the Client's later steps are bounded. A
    timeout is an OSError (TimeoutError), as dask's own connect failure is."""
    import asyncio

    from distributed.comm import connect

    async def once() -> None:
        comm = await asyncio.wait_for(connect(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s"), CONNECT_TIMEOUT_S)
        await comm.close()

    try:
        asyncio.run(once())
    except asyncio.TimeoutError:  # an OSError itself only from Python 3.11 on
        raise TimeoutError(f"no handshake from {scheduler} within {CONNECT_TIMEOUT_S} s") from None


def _close_quietly(client) -> None:
    """Close a dask client without dask's own log: after a lost scheduler, the close
    cancels the client's reconnection, which logs a traceback that repeats the one line
    the campaign already said."""
    loggers = [logging.getLogger(name) for name in ("distributed", "distributed.client")]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL + 1)
    try:
        client.close()
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


def _run_locked(cfg: Config, suite: Suite, manifest: CampaignManifest, out: Path, workers: int, resume: bool,
                executor: Executor | None, progress_stream, model: ModelOptions | None,
                lost: ClusterLoss = NO_LOSS) -> CampaignSummary:
    """The campaign under its directory's lock: the manifest read and written, stale
    temporaries removed, the missing episodes run, the summary written. ``lost``: the
    exceptions by which ``executor`` (a dask cluster's) says it lost the work."""
    label = cfg.label
    if (out / "manifest.json").exists():
        try:
            old = CampaignManifest.model_validate_json((out / "manifest.json").read_text())
        except (ValidationError, ValueError) as exc:
            raise CampaignError(f"{out}/manifest.json is not a campaign manifest: {exc}") from None
        if old.suite_sha256 != manifest.suite_sha256:
            raise CampaignError(f"{out} holds a campaign of suite hash {old.suite_sha256}, not {manifest.suite_sha256}; "
                                "use another directory")
        if old.config != label:
            raise CampaignError(f"{out} holds a campaign of config {old.config!r}, not {label!r}")
        # a non-model campaign records no prompt (campaigns from before that rule carry its
        # hashes, which no supervisor read): only a model campaign's prompt must match
        kept = ("model", "replicate") + (("prompt_part_a_sha256", "prompt_part_b_sha256") if model else ())
        for field in kept:
            if getattr(old, field) != getattr(manifest, field):
                raise CampaignError(f"{out} was run with {field} {getattr(old, field)!r}, now {getattr(manifest, field)!r}; "
                                    "a campaign cannot mix them: use another directory")
        if not resume:
            raise CampaignError(f"{out} already holds a campaign; pass --resume to continue it")
        if old.blas is not None and manifest.blas is not None and _kernels(old.blas) != _kernels(manifest.blas):
            # not refused: the outcomes stand, but the bytes then match neither run's BLAS alone
            progress_stream.write(f"{out}: resumed under another BLAS ({_blas_line(manifest.blas)}; "
                                  f"begun under {_blas_line(old.blas)}): its bytes will match neither\n")
        manifest = old
    elif any(p.name != DirectoryLock.NAME for p in out.iterdir()) and not resume:
        raise CampaignError(f"{out} exists and is not empty; choose a new directory")
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    (out / "trajectories").mkdir(exist_ok=True)
    remove_stale_temporaries(out, out / "episodes", out / "trajectories")
    atomic_write(out / "manifest.json", manifest.model_dump_json(indent=2))
    atomic_write(out / SUITE_COPY, suite.canonical_json())  # hashes to the manifest's suite_sha256

    results = read_episode_files(out, label)
    walls = _read_wall_times(out)
    jobs = [(s, seed, cfg) for s in suite.scenarios for seed in suite.seeds
            if episode_key(s.id, seed) not in results]
    bar = Progress(len(suite.scenarios) * len(suite.seeds), len(results), progress_stream)

    def keep(result: EpisodeResult, wall_s: float) -> None:
        key = episode_key(result.scenario, result.seed)
        atomic_write(out / "episodes" / f"{key}.json", result.to_json())
        results[key] = result
        walls[key] = wall_s
        atomic_write(out / WALL_TIMES, json.dumps(dict(sorted(walls.items())), indent=1))
        write_jsonl(out / "episodes.jsonl", _ordered(suite, results))
        bar.update(result)

    if jobs:
        own = executor is None
        ex = executor or worker_pool(workers)
        try:
            # absolute: a dask worker's working directory need not be the client's
            run_episodes(suite, jobs, ex, keep, trajectories=(out / "trajectories").absolute(), model=model)
        except BrokenProcessPool:
            raise CampaignError(f"a worker of the campaign in {out} died (killed, or out of memory); the episodes it "
                                "finished are kept: --resume continues") from None
        except lost.killed:
            raise CampaignError(f"the campaign in {out} stopped: an episode's dask workers died on every try (killed, "
                                "or out of memory); the episodes it finished are kept: --resume continues") from None
        except lost.disconnected:
            raise CampaignError(f"the campaign in {out} stopped: the connection to the dask scheduler was lost; the "
                                "episodes it finished are kept: --resume continues") from None
        finally:
            if own:
                ex.shutdown(cancel_futures=True)
    bar.close()
    episodes = _ordered(suite, results)
    write_jsonl(out / "episodes.jsonl", episodes)
    summary = summarize(suite, episodes, manifest.suite, manifest.suite_sha256, manifest.unfrozen, manifest.config)
    atomic_write(out / "summary.json", summary.to_json())
    atomic_write(out / "table.md", (table_row_markdown if summary.endpoint_met is None else ladder_markdown)([summary]))
    return summary


def _die_with(parent_pid: int) -> None:
    """Worker initializer: a campaign's worker ends when its campaign's process does,
    however that ends - by the kernel's parent-death signal where there is one (Linux
    prctl), and by a watchdog that exits once the parent is gone - so it never writes
    into the campaign directory after its campaign."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(0.25)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="campaign-watchdog", daemon=True).start()


def worker_pool(workers: int, setup: Callable[[], None] | None = None) -> ProcessPoolExecutor:
    """A process pool whose workers die with this process; ``setup`` (top level, so that
    it pickles) then prepares each worker, e.g. the report's Agg and one BLAS thread."""
    return ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(os.getpid(), setup))


def _init_worker(parent_pid: int, setup: Callable[[], None] | None) -> None:
    _die_with(parent_pid)
    if setup is not None:
        setup()


WALL_TIMES = "wall_times.json"  # seconds per episode: wall time is kept out of episodes.jsonl
SUITE_COPY = "suite.json"  # a campaign's own copy of its suite, so that a report never has to guess it


def _read_wall_times(out: Path) -> dict[str, float]:
    path = out / WALL_TIMES
    if not path.exists():
        return {}
    try:
        return {str(k): float(v) for k, v in json.loads(path.read_text()).items()}
    except (ValueError, AttributeError) as exc:
        raise CampaignError(f"{path} is not a wall-time record: {exc}") from None


def write_jsonl(path: Path, episodes: list[EpisodeResult]) -> None:
    atomic_write(path, "".join(e.to_json() + "\n" for e in episodes))


def load_campaign(out: Path) -> tuple[CampaignManifest, list[EpisodeResult]]:
    """Read a finished campaign; a truncated or invalid line is an error naming it."""
    out = Path(out)
    try:
        manifest = CampaignManifest.model_validate_json((out / "manifest.json").read_text())
    except FileNotFoundError:
        raise CampaignError(f"{out} has no manifest.json: not a campaign directory") from None
    except (ValidationError, ValueError) as exc:
        raise CampaignError(f"{out}/manifest.json is not a campaign manifest: {exc}") from None
    episodes = []
    path = out / "episodes.jsonl"
    if not path.exists():
        raise CampaignError(f"{out} has no episodes.jsonl")
    text = path.read_text()
    for i, line in enumerate(text.splitlines(), 1):
        try:
            episodes.append(EpisodeResult.model_validate_json(line))
        except (ValidationError, ValueError):
            raise CampaignError(f"{path} line {i} is truncated or not a valid episode record") from None
    if text and not text.endswith("\n"):
        raise CampaignError(f"{path} ends in a truncated line ({len(episodes)})")
    _one_config(path, episodes, manifest.config)
    return manifest, episodes
