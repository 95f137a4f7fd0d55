"""An inspect_ai eval log read as a campaign (``tep-asm compare``, ``tep-asm report``).

The benchmark's inspect tasks (``tep_asm.tasks``) keep, in each sample's store, the
episode's ``episodes.jsonl`` line and its invocation log, and in the task's metadata what a
campaign manifest says (the suite's name and hash, the horizon, the configuration, the
package and commit). Reading a log is then the campaign loader's job done from another
file: the same manifest type and the same episode records, so a comparison or a report
of an inspect log is computed by the same code as a native campaign's.

Its configuration reads as ``CONFIG@PROVIDER:MODEL`` (the task's ``config`` under
inspect's ``--model``): the episode lines in the store keep the layer's configuration alone, as a
native campaign's. A log of several epochs holds several replicates; a campaign is one, so such a log is
named with the epoch: ``LOG.eval#2``. A sample that errored has no episode and is left
out, as an episode not yet run is absent from a resumed campaign.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from scenarios.campaign import CampaignManifest, episode_key, load_campaign
from scenarios.episode import EpisodeResult, decimated
from tep_casadi.regulatory.closed_loop import ScanRecord
from scenarios.model import CampaignError

EPISODE_STORE_KEY = "tep_asm:episode"  # the episode's episodes.jsonl line, as a JSON object
LOG_STORE_KEY = "tep_asm:invocations"  # the episode's .log.jsonl lines, as JSON objects
TRAJECTORY_STORE_KEY = "tep_asm:trajectory"  # its decimated trajectory (``trajectory_record``)
MANIFEST_METADATA_KEY = "tep_asm:manifest"  # the task's metadata: the campaign manifest's fields
LOG_SUFFIXES = (".eval", ".json")  # inspect's two log formats


@dataclass(frozen=True)
class InspectCampaign:
    """One epoch of an inspect log: its manifest, its episodes in sample order, and each
    episode's invocation log by episode key."""

    manifest: CampaignManifest
    episodes: tuple[EpisodeResult, ...]
    invocations: dict[str, tuple[dict, ...]]
    trajectories: dict[str, dict]  # by episode key, as ``trajectory_record`` wrote it


def trajectory_record(rec: ScanRecord) -> dict:
    """An episode's decimated trajectory (``scenarios.episode.decimated``, the arrays a
    campaign's .npz holds) as JSON lists: a float's JSON text is its exact value."""
    return {k: v.tolist() for k, v in decimated(rec).items()}


def split_epoch(path: Path) -> tuple[Path, int | None]:
    """``LOG.eval#2`` -> (``LOG.eval``, 2); a plain path has no epoch."""
    text = str(path)
    base, sep, epoch = text.rpartition("#")
    if not sep or not base:
        return Path(text), None
    if not epoch.isdigit() or int(epoch) < 1:
        raise CampaignError(f"{text}: the epoch after '#' must be a positive integer, not {epoch!r}")
    return Path(base), int(epoch)


def is_inspect_log(path: Path) -> bool:
    """A path that names an inspect log (with or without an epoch), not a campaign directory."""
    base, _ = split_epoch(Path(path))
    return base.suffix in LOG_SUFFIXES and not base.is_dir()


def load_inspect_log(path: Path) -> InspectCampaign:
    """The campaign an inspect log holds; bad input is a CampaignError naming it."""
    base, epoch = split_epoch(Path(path))
    if not base.is_file():
        raise CampaignError(f"{base}: no such inspect log")
    try:
        from inspect_ai.log import read_eval_log
    except ImportError:
        raise CampaignError(f"{base} is an inspect log; reading it needs the inspect extra "
                            '(pip install -e ".[inspect]")') from None
    try:
        log = read_eval_log(str(base))
    except Exception as exc:  # inspect's reader raises its own and the zip or JSON library's errors
        raise CampaignError(f"{base} is not an inspect eval log ({type(exc).__name__}: {str(exc)[:200]})") from None
    meta = (log.eval.metadata or {}).get(MANIFEST_METADATA_KEY)
    if meta is None:
        raise CampaignError(f"{base} is an inspect log of task {log.eval.task!r}, not of a tep-asm benchmark task")
    try:
        manifest = CampaignManifest.model_validate(meta)
    except ValidationError as exc:
        raise CampaignError(f"{base}: its task metadata is not a campaign manifest ({exc.errors()[0]['msg']})") from None
    samples = log.samples or []
    epochs = sorted({s.epoch for s in samples})
    if epoch is None and len(epochs) > 1:
        raise CampaignError(f"{base} holds {len(epochs)} epochs; name one as {base}#N (N in {epochs[0]}..{epochs[-1]})")
    if epoch is not None and epoch not in epochs:
        raise CampaignError(f"{base} has no epoch {epoch} (it has {', '.join(map(str, epochs)) or 'none'})")
    chosen = epoch if epoch is not None else (epochs[0] if epochs else None)
    episodes, invocations, trajectories = [], {}, {}
    for s in samples:
        if s.epoch != chosen or EPISODE_STORE_KEY not in (s.store or {}):
            continue
        try:
            e = EpisodeResult.model_validate_json(json.dumps(s.store[EPISODE_STORE_KEY]))
        except ValidationError:
            raise CampaignError(f"{base}: sample {s.id} epoch {s.epoch} holds no valid episode record") from None
        episodes.append(e)
        invocations[episode_key(e.scenario, e.seed)] = tuple(s.store.get(LOG_STORE_KEY) or ())
        if s.store.get(TRAJECTORY_STORE_KEY) is not None:
            trajectories[episode_key(e.scenario, e.seed)] = s.store[TRAJECTORY_STORE_KEY]
    if any(e.config != manifest.config for e in episodes):
        raise CampaignError(f"{base} mixes configurations: its manifest says {manifest.config}")
    # read as a campaign, the configuration is the layer's settings under the log's model,
    # so that logs of two models under one configuration compare and report side by side;
    # the model's provider/name path as one name, since a configuration names a folder
    label = f"{manifest.config}@{log.eval.model.replace('/', ':')}"
    return InspectCampaign(manifest.model_copy(update={"config": label}),
                           tuple(e.model_copy(update={"config": label}) for e in episodes), invocations, trajectories)


def load_campaign_or_log(path: Path) -> tuple[CampaignManifest, list[EpisodeResult]]:
    """A campaign directory, or an inspect log read as one: what ``compare`` pairs."""
    if is_inspect_log(Path(path)):
        c = load_inspect_log(Path(path))
        return c.manifest, list(c.episodes)
    return load_campaign(Path(path))
