"""Episode figures from campaign results: one episode, one episode under several
configurations (the paper's Figure 3), two configurations side by side (Figure 4).

Every figure is drawn on its own ``matplotlib.figure.Figure`` with an Agg canvas, so no
pyplot state is shared between calls or threads, and is written as PNG (for the viewer)
and SVG (for the paper), each atomically: a reader never sees half a file. Limits come
from the plant schema (interlock limits, ``tep_casadi.tags``) and the alarm table
(``asm.alarms``), never from numbers written here. SVG text is kept as text so that the
numbered actions can be found (and tested) in the file.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from asm.alarms import ALARMS
from asm.interface import Proposal
from scenarios.report.faults import FaultPanel, fault_panels, signal, true_value
from scenarios.report.load import EpisodeRun, Trajectory
from scenarios.model import CampaignError
from tep_casadi.files import atomic_write
from tep_casadi import tags

PNG_DPI = 120
HARD_STYLE = {"color": "tab:red", "linestyle": "--", "linewidth": 1.0}
ALARM_STYLE = {"color": "tab:orange", "linestyle": ":", "linewidth": 1.2}
SPAN_STYLE = {"color": "0.55", "linestyle": ":", "linewidth": 0.9}  # the 0 % and 100 % of a level
ACTION_LINE_STYLE = {"color": "0.45", "linewidth": 0.6, "alpha": 0.8}
TRIP_LINE_STYLE = {"color": "black", "linewidth": 1.0}
MEASURED_STYLE = {"color": "tab:blue", "linestyle": "-", "linewidth": 1.0}
TRUE_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.1}  # distinct from the reading in print too
FAULT_ON_STYLE = {"color": "tab:purple", "linestyle": "-.", "linewidth": 1.1}
FAULT_CLEARED_STYLE = {"color": "tab:green", "linestyle": "-.", "linewidth": 1.1}
FAULT_PANEL_IN = 2.0  # figure height added per fault panel, about an episode panel's own
PRESSURE = "reactor_pressure"
LEVEL_TAGS = ("stripper_level", "separator_level")


@dataclass(frozen=True)
class Panel:
    tag: str  # XMEAS name
    label: str  # what the axis shows; the unit comes from the schema


EPISODE_PANELS = (
    Panel(PRESSURE, "Reactor pressure"),
    Panel("stripper_level", "Stripper level"),
    Panel("separator_level", "Separator level"),
    Panel("reactor_feed_a", "Reactor feed A"),
    Panel("a_feed", "Reactant (A) feed"),
    Panel("product_g", "Product grade (G)"),
)
_PANEL = {p.tag: p for p in EPISODE_PANELS}
OVERLAY_PANELS = tuple(_PANEL[t] for t in (PRESSURE, "reactor_feed_a", "a_feed"))  # the paper's Figure 3
COMPARISON_PANELS = tuple(_PANEL[t] for t in (PRESSURE, "stripper_level"))  # the paper's Figure 4


def action_label(proposal: Proposal) -> str:
    """A few words for an action, for the figure's legend."""
    a = proposal.action
    if a.kind == "setpoint":
        return f"{a.setpoint} -> {a.value:g}"
    if a.kind == "activate":
        return f"activate {a.component}"
    if a.kind == "procedure":
        return a.procedure.value
    return a.kind


def _trajectory(run: EpisodeRun) -> Trajectory:
    if run.trajectory is None:
        raise CampaignError(f"episode {run.key} of {run.result.config} has no trajectory (a campaign from before "
                            "trajectories were saved): re-run it to draw it")
    return run.trajectory


def _ylabel(panel: Panel) -> str:
    return f"{panel.label} [{tags.XMEAS[panel.tag].unit}]"


def _limits(ax: Axes, tag: str, level_span: bool = False) -> None:
    """Interlock limits red dashed, alarm limits orange dotted (a level's 0/100 % grey dotted)."""
    t = tags.XMEAS[tag]
    for hard in (t.hard_low, t.hard_high):
        if hard is not None:
            ax.axhline(hard, **HARD_STYLE, zorder=1)
    for alarm in ALARMS:
        if alarm.tag == tag:
            ax.axhline(alarm.limit, **ALARM_STYLE, zorder=1)
    if level_span and tag in LEVEL_TAGS:
        for pct in (0.0, 100.0):
            ax.axhline(pct, **SPAN_STYLE, zorder=1)


def _number_actions(ax: Axes, traj: Trajectory, run: EpisodeRun, color: str, prefix: str = "") -> list[str]:
    """Circled numbers on the pressure trace where each accepted action takes effect; the legend lines."""
    time_h, pressure_kpa = traj.time_h, traj.measured(PRESSURE)
    legend = []
    for n, (t_h, proposal) in enumerate(run.accepted_actions(), 1):
        y = float(np.interp(t_h, time_h, pressure_kpa))
        ann = ax.annotate(str(n), (t_h, y), xytext=(0, 12), textcoords="offset points", ha="center", va="bottom",
                          fontsize=8, fontweight="bold", color=color, zorder=5,
                          bbox={"boxstyle": "circle,pad=0.2", "fc": "white", "ec": color, "lw": 0.8},
                          arrowprops={"arrowstyle": "-", "color": color, "lw": 0.6})
        ann.set_gid(f"action-{prefix.strip().replace(' ', '-')}{n}")
        legend.append(f"{prefix}{n}: {action_label(proposal)} ({t_h:.2f} h)")
    return legend


def _action_lines(axes: list[Axes], run: EpisodeRun, color: str = ACTION_LINE_STYLE["color"]) -> None:
    style = {**ACTION_LINE_STYLE, "color": color}
    for t_h, _ in run.accepted_actions():
        for ax in axes:
            ax.axvline(t_h, **style, zorder=2)


def _mark_trip(axes: list[Axes], traj: Trajectory, run: EpisodeRun, color: str = "black") -> None:
    """A cross at the last pressure where the episode tripped, a vertical line on every panel."""
    r = run.result
    if not r.trip or r.time_to_trip_h is None:
        return
    for ax in axes:
        ax.axvline(r.time_to_trip_h, **{**TRIP_LINE_STYLE, "color": color}, zorder=3)
    cross = axes[0].plot([r.time_to_trip_h], [traj.measured(PRESSURE)[-1]], marker="x", markersize=10,
                         markeredgewidth=2.2, color=color, linestyle="none", zorder=6)[0]
    cross.set_gid("trip")


def _style_legend() -> list[Line2D]:
    return [Line2D([], [], **HARD_STYLE, label="interlock (trip) limit"),
            Line2D([], [], **ALARM_STYLE, label="alarm limit"),
            Line2D([], [], **ACTION_LINE_STYLE, label="accepted action takes effect"),
            Line2D([], [], marker="x", color="black", linestyle="none", markeredgewidth=2, label="trip")]


def _heading(fig: Figure, title: str, handles: list) -> None:
    """The title over the key to the line styles (and configurations), above the panels where no
    trace can hide under them; one artist, so that the layout cannot make them overlap."""
    fig.legend(handles=handles, loc="outside upper center", ncols=min(4, len(handles)), fontsize=8, frameon=False,
               title=title, title_fontsize=11)


def _action_box(fig: Figure, lines: list[str], title: str = "accepted actions") -> None:
    """The numbered actions listed in a box under the panels (the legend of the numbers)."""
    if lines:
        handles = [Line2D([], [], linestyle="none", label=s) for s in lines]
        fig.legend(handles=handles, loc="outside lower center", ncols=min(3, len(lines)), title=title,
                   fontsize=8, title_fontsize=8, handlelength=0, handletextpad=0, frameon=True)


def _default_title(run: EpisodeRun) -> str:
    r = run.result
    return f"{r.scenario} seed {r.seed}, {r.config}"


def _trip_note(run: EpisodeRun) -> str:
    r = run.result
    return f" (trip: {r.trip_reason} at {r.time_to_trip_h:.2f} h)" if r.trip and r.time_to_trip_h is not None else ""


def _padded_end_h(end_h: float) -> float:
    """The time axis runs a little past the end so that a trip's cross is not cut in half."""
    return max(end_h, 1e-3) * 1.015


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


FORMATS = ("png", "svg")  # the order of the bytes ``render`` returns and of the paths written


def render(fig: Figure) -> dict[str, bytes]:
    """The figure as PNG and SVG bytes. Neither embeds a date or a path (the SVG's ids are
    salted by a constant), so the same figure drawn in any process gives the same bytes,
    which is what lets a figure be drawn in a worker and served from the cache."""
    out = {}
    for fmt, extra in (("png", {"dpi": PNG_DPI}), ("svg", {"metadata": {"Date": None}})):
        buf = io.BytesIO()
        with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "tep-asm"}):
            fig.savefig(buf, format=fmt, **extra)
        out[fmt] = buf.getvalue()
        # the layout is solved once, for the PNG, and the SVG keeps it: constrained layout
        # was 39 % of a cold report when each format solved it again (docs/reports.md)
        fig.set_layout_engine("none")
    return out


def write_rendered(parts: dict[str, bytes], out_stem: Path) -> list[Path]:
    """PNG and SVG beside each other, each written to a temporary name and renamed."""
    out_stem = Path(out_stem)
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in FORMATS:
        target = out_stem.with_name(f"{out_stem.name}.{fmt}")
        atomic_write(target, parts[fmt])
        written.append(target)
    return written


def episode_figure(run: EpisodeRun, out_stem: Path, title: str | None = None) -> list[Path]:
    """Six panels of one episode against time, actions numbered, limits and trip drawn;
    below them a panel per faulted signal where the scenario has I/O faults."""
    return write_rendered(draw_episode(run, title), out_stem)


def draw_episode(run: EpisodeRun, title: str | None = None) -> dict[str, bytes]:
    """``episode_figure``'s PNG and SVG bytes."""
    return render(build_episode(run, title))


def build_episode(run: EpisodeRun, title: str | None = None) -> Figure:
    """``episode_figure``'s figure, undrawn, so that what it plots can be read back. Without
    faults it is exactly the six panels, so a fault-free episode's bytes are what they were."""
    traj = _trajectory(run)
    extra = fault_panels(run.faults)
    end_h = max(float(traj.time_h[-1]), run.result.hours_simulated)
    fig = _new_figure(8.5, 13.0 + FAULT_PANEL_IN * len(extra))
    axes = list(fig.subplots(len(EPISODE_PANELS) + len(extra), 1, sharex=True))
    for ax, panel in zip(axes, EPISODE_PANELS):
        ax.plot(traj.time_h, traj.measured(panel.tag), color="tab:blue", linewidth=1.0, zorder=4)
        _limits(ax, panel.tag)
        ax.set_ylabel(_ylabel(panel), fontsize=9)
        ax.grid(True, alpha=0.25)
    for ax, fp in zip(axes[len(EPISODE_PANELS):], extra):
        _fault_panel(ax, traj, fp, end_h)
    _action_lines(axes, run)
    actions = _number_actions(axes[0], traj, run, color="tab:blue")
    _mark_trip(axes, traj, run)
    _heading(fig, (title or _default_title(run)) + _trip_note(run), _style_legend())
    axes[-1].set_xlabel("time [h]")
    axes[-1].set_xlim(0.0, _padded_end_h(end_h))
    _action_box(fig, actions)
    return fig


def _fault_panel(ax: Axes, traj: Trajectory, fp: FaultPanel, end_h: float) -> None:
    """A faulted signal: the reading (or a stuck valve's command) and, where the plant
    records it, the true value, with each fault's onset and clearing as vertical lines (those
    the episode reached: a trip can end it first). The fault's kind is left to the caption:
    the figure shows what happened, not its name."""
    s = signal(fp.tag, fp.on_valve)
    if fp.on_valve:
        ax.plot(traj.time_h, traj.valve(fp.tag), **MEASURED_STYLE, zorder=4, label="command", gid=f"command-{fp.tag}")
        ax.set_title(f"{s.description}: command (its position is not recorded)", fontsize=9)
    else:
        ax.plot(traj.time_h, traj.measured(fp.tag), **MEASURED_STYLE, zorder=4, label="measured",
                gid=f"measured-{fp.tag}")
        true = true_value(traj, fp.tag)
        if true is not None:
            ax.plot(traj.time_h, true, **TRUE_STYLE, zorder=5, label="true", gid=f"true-{fp.tag}")
            ax.set_title(f"{s.description}: measured and true", fontsize=9)
        else:
            ax.set_title(f"{s.description}: measured (no true value recorded)", fontsize=9)
        _limits(ax, fp.tag)
    labelled: set[str] = set()
    for n, f in enumerate(fp.faults, 1):
        for what, t_h, style in (("fault on", f.onset_h, FAULT_ON_STYLE), ("cleared", f.clear_h, FAULT_CLEARED_STYLE)):
            if t_h is None or t_h > end_h:
                continue
            label = "_nolegend_" if what in labelled else what
            labelled.add(what)
            ax.axvline(t_h, **style, zorder=3, label=label, gid=f"{what.replace(' ', '-')}-{fp.tag}-{n}")
    ax.set_ylabel(f"[{s.unit}]", fontsize=9)
    ax.grid(True, alpha=0.25)
    ax.legend(loc="best", fontsize=7, ncols=4, framealpha=0.85)


def overlay_figure(runs: list[EpisodeRun], out_stem: Path, title: str) -> list[Path]:
    """One scenario and seed under several configurations, one colour each (Figure 3)."""
    if not runs:
        raise CampaignError(f"no episode to overlay for {Path(out_stem).name}")
    return write_rendered(draw_overlay(runs, title), out_stem)


def draw_overlay(runs: list[EpisodeRun], title: str) -> dict[str, bytes]:
    """``overlay_figure``'s PNG and SVG bytes."""
    if not runs:
        raise CampaignError(f"no episode to overlay for {title}")
    fig = _new_figure(8.5, 8.0)
    axes = list(fig.subplots(len(OVERLAY_PANELS), 1, sharex=True))
    colors = matplotlib.colormaps["tab10"].colors
    actions: list[str] = []
    end_h = 0.0
    for i, run in enumerate(runs):
        traj = _trajectory(run)
        color = colors[i % len(colors)]
        label = run.result.config + (f" (trip {run.result.time_to_trip_h:.2f} h)" if run.result.trip else "")
        width = 1.0 + 0.7 * (len(runs) - 1 - i)  # earlier runs wider, so that identical stretches stay visible
        for ax, panel in zip(axes, OVERLAY_PANELS):
            ax.plot(traj.time_h, traj.measured(panel.tag), color=color, linewidth=width, label=label, zorder=4)
        _action_lines(axes, run, color=color)
        prefix = f"{run.result.config} " if sum(bool(r.accepted_actions()) for r in runs) > 1 else ""
        actions += _number_actions(axes[0], traj, run, color=color, prefix=prefix)
        _mark_trip(axes, traj, run, color=color)
        end_h = max(end_h, float(traj.time_h[-1]), run.result.hours_simulated)
    for ax, panel in zip(axes, OVERLAY_PANELS):
        _limits(ax, panel.tag)
        ax.set_ylabel(_ylabel(panel), fontsize=9)
        ax.grid(True, alpha=0.25)
    _heading(fig, title, axes[0].get_legend_handles_labels()[0] + _style_legend())
    axes[-1].set_xlabel("time [h]")
    axes[-1].set_xlim(0.0, _padded_end_h(end_h))
    supervised = [r.result.config for r in runs if r.accepted_actions()]
    _action_box(fig, actions, title=f"accepted actions ({', '.join(supervised)})")
    return render(fig)


def comparison_figure(a: EpisodeRun, b: EpisodeRun, out_stem: Path, title: str) -> list[Path]:
    """Two configurations side by side, pressure over stripper level, each on its own time axis (Figure 4)."""
    return write_rendered(draw_comparison(a, b, title), out_stem)


def draw_comparison(a: EpisodeRun, b: EpisodeRun, title: str) -> dict[str, bytes]:
    """``comparison_figure``'s PNG and SVG bytes."""
    fig = _new_figure(11.0, 6.5)
    grid = fig.subplots(len(COMPARISON_PANELS), 2, sharex="col", squeeze=False)
    actions: list[str] = []
    for col, (letter, run) in enumerate((("a", a), ("b", b))):
        traj = _trajectory(run)
        axes = list(grid[:, col])
        for ax, panel in zip(axes, COMPARISON_PANELS):
            ax.plot(traj.time_h, traj.measured(panel.tag), color="tab:blue", linewidth=1.0, zorder=4)
            _limits(ax, panel.tag, level_span=True)
            ax.set_ylabel(_ylabel(panel), fontsize=9)
            ax.grid(True, alpha=0.25)
        _action_lines(axes, run)
        actions += _number_actions(axes[0], traj, run, color="tab:blue", prefix=letter)
        _mark_trip(axes, traj, run)
        axes[0].set_title(f"{run.result.config}{_trip_note(run)}", fontsize=9)
        axes[0].text(-0.02, 1.04, letter, transform=axes[0].transAxes, fontsize=14, fontweight="bold",
                     ha="right", va="bottom")
        axes[-1].set_xlabel("time [h]")
        axes[-1].set_xlim(0.0, _padded_end_h(float(traj.time_h[-1])))
    _heading(fig, title, _style_legend())
    _action_box(fig, actions)
    return render(fig)
