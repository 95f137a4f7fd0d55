"""Campaign results as typed data, for the reports, the viewer and the studies.

One loader for everything that reads a campaign directory (``scenarios/campaign.py``
writes it): the manifest, the suite it ran, the episode records, each episode's decimated
trajectory (.npz) and its invocation log (.log.jsonl). Bad input (an empty or foreign
directory, campaigns of different suites) is a ``CampaignError`` naming what is wrong.

The suite is identified once, here, by hash and never assumed: the campaign's own copy
(``suite.json``, written since the fault layer), else a committed suite (or one rebuilt
from a committed suite's scenarios) that hashes to the manifest's. An episode carries its
scenario's I/O faults from it, since the figures draw the faulted signals.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asm.interface import Proposal, parse_proposal
from asm.invocation import InvocationPolicy
from scenarios.campaign import BENCHMARK, DATA, SUITE_COPY, CampaignManifest, episode_key, load_campaign
from scenarios.inspect_log import is_inspect_log, load_inspect_log
from scenarios.model import CampaignError, FaultSpec, Suite, load_suite
from scenarios.episode import EpisodeResult

LATENCY_H = InvocationPolicy().latency_h  # an accepted action takes effect this long after its invocation
SCENARIO_SOURCES = (BENCHMARK, DATA / "pilot.json", DATA / "benchmark_v2.json", DATA / "pilot_v2.json",
                    DATA / "benchmark_v3.json", DATA / "pilot_v3.json")  # committed suites a campaign without its own copy can match


@dataclass(frozen=True)
class Attempt:
    proposal_text: str
    accepted: bool
    reasons: tuple[dict, ...]  # {code, field, detail}
    held: bool  # the supervisor could not decide (a fault) and the layer held
    transcript: dict | None

    @property
    def proposal(self) -> Proposal | None:
        p = parse_proposal(self.proposal_text)
        return p if isinstance(p, Proposal) else None


@dataclass(frozen=True)
class Invocation:
    time_h: float
    trigger: str
    summary: dict
    summary_tokens: int
    attempts: tuple[Attempt, ...]
    shadow: dict | None  # asm.episode.ShadowContext.as_dict(), where logged

    @property
    def accepted(self) -> Proposal | None:
        """The proposal that was accepted at this invocation, if any."""
        for a in self.attempts:
            if a.accepted:
                return a.proposal
        return None


@dataclass(frozen=True)
class Trajectory:
    """The decimated trajectory (0.1 h) of every tag."""

    time_h: np.ndarray
    xmeas: np.ndarray
    xmv: np.ndarray
    true: np.ndarray
    xmeas_names: tuple[str, ...]
    xmv_names: tuple[str, ...]
    true_names: tuple[str, ...]

    def measured(self, name: str) -> np.ndarray:
        return self.xmeas[:, self.xmeas_names.index(name)]

    def true_output(self, name: str) -> np.ndarray:
        return self.true[:, self.true_names.index(name)]

    def valve(self, name: str) -> np.ndarray:
        return self.xmv[:, self.xmv_names.index(name)]


@dataclass(frozen=True)
class EpisodeRun:
    result: EpisodeResult
    trajectory: Trajectory | None
    invocations: tuple[Invocation, ...]
    faults: tuple[FaultSpec, ...] = ()  # the scenario's I/O faults (none where the suite is unknown)

    @property
    def key(self) -> str:
        return episode_key(self.result.scenario, self.result.seed)

    def accepted_actions(self) -> list[tuple[float, Proposal]]:
        """(time the action takes effect, proposal) for every accepted action other than none."""
        out = []
        for inv in self.invocations:
            p = inv.accepted
            if p is not None and p.action.kind != "none":
                out.append((inv.time_h + LATENCY_H, p))
        return out


@dataclass(frozen=True)
class Campaign:
    path: Path
    manifest: CampaignManifest
    episodes: tuple[EpisodeRun, ...]
    suite: Suite | None = None  # the suite it ran, where it can be proven (``identify_suite``)

    @property
    def config(self) -> str:
        return self.manifest.config

    def episode(self, scenario: str, seed: int) -> EpisodeRun | None:
        for e in self.episodes:
            if e.result.scenario == scenario and e.result.seed == seed:
                return e
        return None


def _trajectory(path: Path) -> Trajectory | None:
    if not path.exists():
        return None
    with np.load(path) as z:
        return _trajectory_of(z)


def _trajectory_of(arrays) -> Trajectory:
    """A trajectory from ``scenarios.episode.decimated``'s arrays (an .npz's, or their JSON lists)."""
    return Trajectory(*(np.asarray(arrays[k], float) for k in ("time_h", "xmeas", "xmv", "true")),
                      *(tuple(str(n) for n in arrays[k]) for k in ("xmeas_names", "xmv_names", "true_names")))


def _invocations(path: Path) -> tuple[Invocation, ...]:
    if not path.exists():
        return ()
    entries = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        try:
            entries.append(json.loads(line))
        except ValueError as exc:
            raise CampaignError(f"{path} line {i} is not an invocation record: {exc}") from None
    return _parse_invocations(entries, str(path))


def _parse_invocations(entries, where: str) -> tuple[Invocation, ...]:
    """Invocation records from a log's entries (a .log.jsonl's lines, an inspect sample's store)."""
    out = []
    for i, e in enumerate(entries, 1):
        try:
            attempts = tuple(Attempt(a["proposal"], bool(a["accepted"]), tuple(a["reasons"]), bool(a.get("held", False)),
                                     a.get("transcript")) for a in e["attempts"])
            out.append(Invocation(float(e["time_h"]), e["trigger"], e["summary"], int(e.get("summary_tokens", 0)),
                                  attempts, e.get("shadow")))
        except (ValueError, KeyError, TypeError) as exc:
            raise CampaignError(f"{where} line {i} is not an invocation record: {exc}") from None
    return tuple(out)


def identify_suite(path: Path, manifest: CampaignManifest, ids: list[str]) -> Suite | None:
    """The suite the campaign ran, when it can be proven: its own ``suite.json`` (which must
    hash to the manifest's suite), else a committed suite with the manifest's hash, or one
    rebuilt from a committed suite's scenarios ``ids`` (in the campaign's order) under the
    manifest's name, horizon and seeds that hashes to it. None otherwise."""
    copy = Path(path) / SUITE_COPY
    if copy.exists():
        try:
            suite = Suite.model_validate_json(copy.read_text())
        except ValueError as exc:
            raise CampaignError(f"{copy} is not a suite: {exc}") from None
        if suite.sha256() != manifest.suite_sha256:
            raise CampaignError(f"{copy} hashes to {suite.sha256()}, not the manifest's {manifest.suite_sha256}")
        return suite
    for source in SCENARIO_SOURCES:
        full = load_suite(source)
        if full.sha256() == manifest.suite_sha256:
            return full
        pool = {s.id: s for s in full.scenarios}
        if all(i in pool for i in ids):
            rebuilt = Suite(name=manifest.suite, horizon_h=manifest.horizon_h, seeds=manifest.seeds,
                            scenarios=tuple(pool[i] for i in ids))
            if rebuilt.sha256() == manifest.suite_sha256:
                return rebuilt
    return None


def load(path: Path) -> Campaign:
    """A finished campaign directory, or an inspect log read as one; refuses an empty or
    foreign one."""
    path = Path(path)
    if is_inspect_log(path):
        return _load_inspect_log(path)
    if not path.is_dir():
        raise CampaignError(f"{path} is not a directory")
    if not any(path.iterdir()):
        raise CampaignError(f"{path} is empty: not a campaign directory")
    manifest, results = load_campaign(path)
    if not results:
        raise CampaignError(f"{path} holds a campaign with no episodes")
    suite = identify_suite(path, manifest, list(dict.fromkeys(r.scenario for r in results)))  # jsonl: suite order
    faults = {s.id: s.faults for s in suite.scenarios} if suite is not None else {}
    runs = []
    for r in results:
        key = episode_key(r.scenario, r.seed)
        traj = path / "trajectories"
        runs.append(EpisodeRun(r, _trajectory(traj / f"{key}.npz"), _invocations(traj / f"{key}.log.jsonl"),
                               faults.get(r.scenario, ())))
    return Campaign(path, manifest, tuple(runs), suite)


def _stored_trajectory(record: dict | None) -> Trajectory | None:
    return None if record is None else _trajectory_of(record)


def _load_inspect_log(path: Path) -> Campaign:
    """An inspect log's episodes, invocation logs and trajectories, as a campaign's."""
    log = load_inspect_log(path)
    if not log.episodes:
        raise CampaignError(f"{path} holds no finished episode")
    suite = identify_suite(path, log.manifest, list(dict.fromkeys(e.scenario for e in log.episodes)))
    faults = {s.id: s.faults for s in suite.scenarios} if suite is not None else {}
    runs = tuple(EpisodeRun(e, _stored_trajectory(log.trajectories.get(episode_key(e.scenario, e.seed))),
                            _parse_invocations(log.invocations.get(episode_key(e.scenario, e.seed), ()),
                                                        f"{path} sample {episode_key(e.scenario, e.seed)}"),
                            faults.get(e.scenario, ())) for e in log.episodes)
    return Campaign(path, log.manifest, runs, suite)


def load_all(paths: list[Path]) -> list[Campaign]:
    """Several campaigns of one suite (paired by scenario and seed)."""
    if not paths:
        raise CampaignError("no campaign directory given")
    campaigns = [load(p) for p in paths]
    suites = {(c.manifest.suite, c.manifest.suite_sha256) for c in campaigns}
    if len(suites) > 1:
        listed = "; ".join(f"{c.path}: {c.manifest.suite} {c.manifest.suite_sha256[:12]}" for c in campaigns)
        raise CampaignError(f"the campaigns are of different suites ({listed}); a report pairs one suite's episodes")
    configs = [c.config for c in campaigns]
    if len(set(configs)) != len(configs):
        raise CampaignError(f"two campaigns of the same configuration: {', '.join(configs)}")
    return campaigns
