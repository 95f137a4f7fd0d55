"""Campaigns: every (scenario, seed) of a frozen suite under one configuration.

Layout of a campaign directory:
    manifest.json     suite hash, package version and git commit, configuration
    episodes/         one JSON file per episode, each written atomically (the unit of resumption)
    trajectories/     each episode's decimated trajectory (every XMEAS, XMV and true output, 0.1 h), .npz
    episodes.jsonl    all episodes, one line each, rebuilt atomically after every episode
    summary.json      in-constraint fractions and secondary endpoints
    table.md          the paper's Table 1 row for this configuration

A run killed at any point (SIGKILL included) resumes with ``resume=True``: episodes
with a file are kept, the others are run, none is lost or duplicated. Runs on any
``concurrent.futures.Executor`` (a process pool by default; for a dask.distributed
cluster pass ``client.get_executor()``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from dataclasses import asdict, dataclass
from typing import Callable, Iterable

from pydantic import BaseModel, ConfigDict, ValidationError
from threadpoolctl import threadpool_limits

from scenarios.episode import Config, EpisodeResult, run_episode
from scenarios.model import Scenario, ScenarioClass, Suite, load_suite

DATA = Path(__file__).resolve().parent / "data"
BENCHMARK = DATA / "benchmark.json"
FROZEN_MANIFEST = DATA / "manifest.json"


class CampaignError(Exception):
    """A campaign that cannot run or be read; the message says why. Nothing was written."""


class FrozenManifest(BaseModel):
    """The committed freeze of the benchmark suite (scenarios/data/manifest.json)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    suite: str
    sha256: str
    frozen_utc: str
    class_a_non_inferiority_margin: float  # allowed drop in class-A in-constraint fraction vs reference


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
    # the two prompt parts' hashes (asm.prompt), in every campaign; model configurations also
    # record the configuration itself and how responses were obtained
    prompt_part_a_sha256: str | None = None
    prompt_part_b_sha256: str | None = None
    model: dict | None = None
    cache_mode: str | None = None
    replicate: int | None = None


@dataclass(frozen=True)
class ModelOptions:
    """How a model configuration's campaign reaches its model: the response cache
    directory, the mode (record, replay, off) and the replicate index of the cache key."""

    cache_dir: str | None = None
    mode: str = "record"
    replicate: int = 0


def atomic_write(path: Path, data: str | bytes) -> None:
    """Write to a temporary name in the same folder, flush, rename: a reader sees the old
    file or the whole new one, never part of it."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; results are for reading
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_frozen() -> FrozenManifest:
    return FrozenManifest.model_validate_json(FROZEN_MANIFEST.read_text())


def check_frozen(suite: Suite, unfrozen: bool) -> FrozenManifest | None:
    """Refuse a suite whose hash differs from the frozen manifest, unless ``unfrozen``."""
    frozen = load_frozen()
    digest = suite.sha256()
    if digest != frozen.sha256 and not unfrozen:
        raise CampaignError(f"suite {suite.name} has hash {digest}, but the frozen manifest says {frozen.sha256}; "
                            "refreeze it or pass --unfrozen to run it with its results marked unfrozen")
    return frozen if digest == frozen.sha256 else None


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def _package_version() -> str:
    try:
        return version("tep-asm")
    except PackageNotFoundError:
        return "unknown"


def episode_key(scenario_id: str, seed: int) -> str:
    return f"{scenario_id}_seed{seed}"


def resolve_config(name: str) -> Config | str:
    """A non-model configuration, or the name of a model configuration (asm/data/models.json)."""
    try:
        return Config(name)
    except ValueError:
        pass
    from asm.llm.configs import configurations  # the model layer sits above the suite

    if name in configurations():
        return name
    raise CampaignError(f"unknown config {name!r} (one of {', '.join([c.value for c in Config] + list(configurations()))})")


def _label(config: Config | str) -> str:
    return config.label if isinstance(config, Config) else config


def _episode_job(scenario_json: str, seed: int, config: str, horizon_h: float, trajectory: str | None,
                 model: str | None = None) -> str:
    """Worker entry point (top level, so any executor can pickle it): the episode record
    and its wall time, as JSON. The parallelism is across episodes, so each runs with one
    BLAS thread: with two workers on two cores, BLAS's own threads made the EKF's 97 x 97
    products about three times slower (measured, docs/benchmark.md)."""
    with threadpool_limits(limits=1):
        return _episode(scenario_json, seed, config, horizon_h, trajectory, model)


def _episode(scenario_json: str, seed: int, config: str, horizon_h: float, trajectory: str | None,
             model: str | None) -> str:
    t0 = time.perf_counter()
    scenario = Scenario.model_validate_json(scenario_json)
    path = None if trajectory is None else Path(trajectory)
    log = None if path is None else path.with_name(path.name.removesuffix(".npz") + ".log.jsonl")
    resolved = resolve_config(config)
    if not isinstance(resolved, Config):
        from asm.llm.run import run_model_episode

        opts = ModelOptions(**json.loads(model or "{}"))
        result = run_model_episode(scenario, seed, resolved, horizon_h, opts.cache_dir, opts.mode, opts.replicate,
                                   trajectory_path=path, log_path=log)
    elif resolved.supervised:  # the ASM layer sits above the suite; imported only where it is used
        from asm.episode import run_supervised_episode

        result = run_supervised_episode(scenario, seed, resolved, horizon_h, trajectory_path=path, log_path=log)
    else:
        result = run_episode(scenario, seed, resolved, horizon_h, trajectory_path=path)
    return json.dumps({"result": json.loads(result.to_json()), "wall_s": round(time.perf_counter() - t0, 4)})


def run_episodes(suite: Suite, jobs: Iterable[tuple[Scenario, int, Config | str]], executor: Executor,
                 on_result: Callable[[EpisodeResult, float], None], trajectories: Path | None = None,
                 model: ModelOptions | None = None) -> None:
    """Run episodes on ``executor``; with ``trajectories`` each episode also saves its
    decimated trajectory there (every tag, 0.1 h) as <scenario>_seed<n>.npz."""
    opts = None if model is None else json.dumps(asdict(model))
    futures = [executor.submit(_episode_job, s.model_dump_json(by_alias=True), seed, _label(cfg), suite.horizon_h,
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


def read_episode_files(out: Path) -> dict[str, EpisodeResult]:
    results = {}
    for path in sorted((out / "episodes").glob("*.json")):
        try:
            r = EpisodeResult.model_validate_json(path.read_text())
        except (ValidationError, ValueError) as exc:
            raise CampaignError(f"{path} is not a valid episode record: {exc}") from None
        results[episode_key(r.scenario, r.seed)] = r
    return results


def _ordered(suite: Suite, results: dict[str, EpisodeResult]) -> list[EpisodeResult]:
    return [results[episode_key(s.id, seed)] for s in suite.scenarios for seed in suite.seeds
            if episode_key(s.id, seed) in results]


def _prompt_hashes() -> dict[str, str]:
    """Both prompt parts' hashes; a Part A changed since its freeze is refused here."""
    from asm.prompt import PromptError, system_prompt  # the layer above the suite owns the prompt

    try:
        return system_prompt().hashes()
    except PromptError as exc:
        raise CampaignError(str(exc)) from None


def run_campaign(config: Config | str, out: Path, suite_path: Path = BENCHMARK, workers: int = 2,
                 resume: bool = False, unfrozen: bool = False, executor: Executor | None = None,
                 progress_stream=sys.stderr, model: ModelOptions | None = None) -> dict:
    """Run (or resume) a campaign; returns the summary. ``config`` is a non-model
    configuration or a model configuration's name (then ``model`` says how responses are
    obtained; its key, cache and mode are checked before anything is written)."""
    config = config if isinstance(config, Config) else resolve_config(config)
    label = _label(config)
    suite = load_suite(suite_path)
    frozen = check_frozen(suite, unfrozen)
    model_record = None
    if not isinstance(config, Config):
        from asm.llm.run import preflight

        model = model or ModelOptions()
        model_record = preflight(config, model)
    else:
        model = None
    out = Path(out)
    manifest = CampaignManifest(
        suite=suite.name, suite_sha256=suite.sha256(), unfrozen=frozen is None, config=label,
        package_version=_package_version(), git_commit=_git_commit(),
        created_utc=datetime.now(timezone.utc).isoformat(timespec="seconds"), horizon_h=suite.horizon_h,
        seeds=suite.seeds, class_a_non_inferiority_margin=None if frozen is None else frozen.class_a_non_inferiority_margin,
        **_prompt_hashes(), model=model_record, cache_mode=None if model is None else model.mode,
        replicate=None if model is None else model.replicate,
    )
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
        for field in ("prompt_part_a_sha256", "prompt_part_b_sha256", "model", "replicate"):
            if getattr(old, field) != getattr(manifest, field):
                raise CampaignError(f"{out} was run with {field} {getattr(old, field)!r}, now {getattr(manifest, field)!r}; "
                                    "a campaign cannot mix them: use another directory")
        if not resume:
            raise CampaignError(f"{out} already holds a campaign; pass --resume to continue it")
        manifest = old
    elif out.exists() and any(out.iterdir()) and not resume:
        raise CampaignError(f"{out} exists and is not empty; choose a new directory")
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    (out / "trajectories").mkdir(exist_ok=True)
    atomic_write(out / "manifest.json", manifest.model_dump_json(indent=2))

    results = read_episode_files(out)
    walls = _read_wall_times(out)
    jobs = [(s, seed, config) for s in suite.scenarios for seed in suite.seeds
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
        ex = executor or ProcessPoolExecutor(max_workers=max(1, workers))
        try:
            run_episodes(suite, jobs, ex, keep, trajectories=out / "trajectories", model=model)
        finally:
            if own:
                ex.shutdown()
    bar.close()
    episodes = _ordered(suite, results)
    write_jsonl(out / "episodes.jsonl", episodes)
    summary = summarize(suite, episodes, manifest)
    atomic_write(out / "summary.json", json.dumps(summary, indent=2))
    atomic_write(out / "table.md", table_row_markdown([summary]))
    return summary


WALL_TIMES = "wall_times.json"  # seconds per episode: wall time is kept out of episodes.jsonl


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


def summarize(suite: Suite, episodes: list[EpisodeResult], manifest: CampaignManifest) -> dict:
    def frac(rows):
        return None if not rows else round(sum(r.success for r in rows) / len(rows), 4)

    by_class = {}
    for cls in (ScenarioClass.NO_INTERVENTION, ScenarioClass.SAFETY_GAP, ScenarioClass.QUALITY_GAP):
        rows = [e for e in episodes if e.scenario_class == cls.value]
        by_class[cls.value] = {"n": len(rows), "in_constraint": sum(r.success for r in rows),
                               "in_constraint_fraction": frac(rows), "trips": sum(r.trip for r in rows)}
    trips = [e for e in episodes if e.trip]
    offsets = [e.grade_offset_mol_pct for e in episodes if e.scenario_class == "Q" and e.grade_offset_mol_pct is not None]
    return {
        "suite": manifest.suite, "suite_sha256": manifest.suite_sha256, "unfrozen": manifest.unfrozen,
        "config": manifest.config, "n": len(episodes), "expected": len(suite.scenarios) * len(suite.seeds),
        "in_constraint": sum(e.success for e in episodes), "in_constraint_fraction": frac(episodes),
        "trips": len(trips), "orderly_shutdowns": sum(e.shutdown_ordered for e in episodes),
        "trip_reasons": {r: sum(e.trip_reason == r for e in trips) for r in sorted({e.trip_reason for e in trips})},
        "mean_time_to_trip_h": None if not trips else round(sum(e.time_to_trip_h for e in trips) / len(trips), 3),
        "by_class": by_class,
        "mean_grade_offset_class_q_mol_pct": None if not offsets else round(sum(offsets) / len(offsets), 3),
        "mean_operating_cost_usd_per_h": round(sum(e.mean_operating_cost_usd_per_h for e in episodes) / max(1, len(episodes)), 3),
        **_scoring(suite, episodes),
        **_model_costs(episodes),
    }


def _model_costs(episodes: list[EpisodeResult]) -> dict:
    """Model cost and usage per episode (None for configurations without a model)."""
    rows = [e for e in episodes if e.model_cost_usd is not None]
    mean = lambda key: None if not rows else round(sum(getattr(e, key) or 0 for e in rows) / len(rows), 6)  # noqa: E731
    provider = [e.provider_cost_usd for e in rows if e.provider_cost_usd is not None]
    return {"model_cost_usd_per_episode": mean("model_cost_usd"),
            "model_cost_usd_campaign": None if not rows else round(sum(e.model_cost_usd for e in rows), 4),
            "provider_cost_usd_campaign": round(sum(provider), 4) if provider else None,
            "model_calls_per_episode": mean("model_calls"),
            "model_input_tokens_per_episode": mean("model_input_tokens"),
            "model_output_tokens_per_episode": mean("model_output_tokens"),
            "supervisor_faults": sum(e.supervisor_faults for e in episodes)}


def _scoring(suite: Suite, episodes: list[EpisodeResult]) -> dict:
    """Diagnosis accuracy over the class-S episodes (the paper's "2/15"), a confusion
    matrix of final diagnoses (first ground-truth tag -> diagnosis), action counts."""
    scored = [e for e in episodes if e.any_diagnosis_correct is not None]
    if not scored:
        return {"diagnosis_accuracy_any_invocation": None, "diagnosis_accuracy_final": None,
                "diagnosis_confusion": None, "actions_per_episode": None, "rejected_per_episode": None}
    s_rows = [e for e in scored if e.scenario_class == ScenarioClass.SAFETY_GAP.value]
    truth = {sc.id: sc.diagnosis[0].value for sc in suite.scenarios}
    confusion: dict[str, dict[str, int]] = {}
    for e in scored:
        row = confusion.setdefault(truth.get(e.scenario, "unknown"), {})
        row[e.final_diagnosis] = row.get(e.final_diagnosis, 0) + 1
    acc = lambda rows, key: None if not rows else round(sum(getattr(r, key) for r in rows) / len(rows), 4)  # noqa: E731
    return {
        "diagnosis_accuracy_any_invocation": acc(s_rows, "any_diagnosis_correct"),
        "diagnosis_accuracy_final": acc(s_rows, "final_diagnosis_correct"),
        "diagnosis_correct_class_s": f"{sum(e.any_diagnosis_correct for e in s_rows)}/{len(s_rows)}",
        "diagnosis_confusion": {k: dict(sorted(v.items())) for k, v in sorted(confusion.items())},
        "actions_per_episode": round(sum(e.accepted_actions for e in scored) / len(scored), 3),
        "rejected_per_episode": round(sum(e.rejected_actions for e in scored) / len(scored), 3),
    }


def table_row_markdown(summaries: list[dict]) -> str:
    """The paper's Table 1 layout: one row per configuration."""
    names = {"baseline": "Baseline", "reference": "Reference controller"}
    lines = ["| Configuration | In-constraint | Trips | Diagnosis acc. (any inv.) | Actions/episode | Cost (US$) |",
             "| --- | --- | --- | --- | --- | --- |"]
    dash = lambda v, f="{:.3f}": "--" if v is None else f.format(v)  # noqa: E731
    for s in summaries:
        lines.append(f"| {names.get(s['config'], s['config'])} | {s['in_constraint_fraction']:.3f} | {s['trips']} | "
                     f"{dash(s['diagnosis_accuracy_any_invocation'])} | {dash(s['actions_per_episode'], '{:.2f}')} | "
                     f"{dash(s['model_cost_usd_per_episode'], '{:.2f}')} |")
    return "\n".join(lines) + "\n"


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
    return manifest, episodes
