"""Pictures of a field and of a plan (matplotlib, the ``plot`` extra).

- :func:`plot_field`: the focal plane: bases, patrol discs, start poses (grey),
  end poses (beta-arm capsules to scale), targets, fiducials, and unreached
  positioners (red) with their reason.
- :func:`animate_plan`: the motion as a GIF (Pillow) or MP4 (ffmpeg), capsules
  turning orange / red as a pair's clearance drops below ``warn_mm`` / 0, with a
  strip of the field's minimum clearance over time and its critical moments.
- :func:`clearance_over_time` and :func:`motion_times`: the numbers behind them
  (also plotted by ``analysis/plot_plan.py``).

Figures are built on ``matplotlib.figure.Figure`` (no pyplot, no global state) and
written atomically.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_open
from ..io.export import CommandTable
from ..model.errors import DependencyError, OutputError, SettingsError
from ..model.geometry import forward_kinematics, pair_clearance
from ..model.neighbours import NeighbourGraph, neighbour_graph
from ..model.scenario import Scenario

#: Points per half circle of a capsule outline.
_ARC = 7
#: Reasons drawn for unreached positioners, with their colours.
REASON_COLOURS = {"unreachable": "#d62728", "end_collision": "#ff7f0e", "no_path": "#9467bd",
                  "start_collision": "#8c564b", "disabled": "#7f7f7f",
                  "fiducial_collision": "#e377c2"}


@dataclass(frozen=True)
class PlotSettings:
    """size_in: figure size, inches; dpi; label_limit: unreached positioners
    labelled with id and reason at most; warn_mm: clearance under which the
    animation colours a pair; fps and max_frames of the animation (frames are
    spread evenly over the makespan)."""

    size_in: tuple[float, float] = (8.0, 8.0)
    dpi: int = 100
    label_limit: int = 30
    warn_mm: float = 0.5
    fps: int = 10
    max_frames: int = 60
    #: Dots per inch of an animation's frames (a GIF grows with their area).
    animate_dpi: int = 60
    #: Label every positioner with its id (the plot).
    label_ids: bool = False
    #: Mark the closest approach of two end-pose capsules (the plot).
    closest: bool = True

    def __post_init__(self) -> None:
        for name in ("dpi", "fps", "max_frames", "animate_dpi", "label_limit"):
            if getattr(self, name) < 1:
                raise SettingsError(name, getattr(self, name), "must be at least 1")


#: Image formats :func:`plot_field` writes, by file suffix.
IMAGE_FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}


def image_format(path: str | Path) -> str:
    """The format a plot file's suffix asks for; an unknown suffix raises OutputError."""
    suffix = Path(path).suffix.lower()
    if suffix not in IMAGE_FORMATS:
        raise OutputError(str(path), f"unknown image format {suffix or '(no suffix)'!r}: "
                          f"use {', '.join(IMAGE_FORMATS)}")
    return IMAGE_FORMATS[suffix]


def _matplotlib():
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise DependencyError("matplotlib", "plot") from exc
    return Figure


def capsule_outlines(scenario: Scenario, q: np.ndarray) -> np.ndarray:
    """(N, 2 * _ARC, 2) mm: outline of every beta-arm capsule (segment elbow-tip
    widened by the buffer) at poses q (N, 2) deg."""
    pos = scenario.positioners
    elbow, tip = forward_kinematics(pos, q)
    d = tip - elbow
    heading = np.arctan2(d[:, 1], d[:, 0])[:, None]
    phi = np.linspace(-np.pi / 2, np.pi / 2, _ARC)[None]
    r = pos.buffer[:, None]
    front = tip[:, None] + r[..., None] * np.stack(
        [np.cos(heading + phi), np.sin(heading + phi)], axis=-1)
    back = elbow[:, None] + r[..., None] * np.stack(
        [np.cos(heading + phi + np.pi), np.sin(heading + phi + np.pi)], axis=-1)
    return np.concatenate([front, back], axis=1)


def clearance_over_time(scenario: Scenario, table: CommandTable, times: np.ndarray,
                        graph: NeighbourGraph | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per time (T,): the smallest capsule clearance over neighbour pairs, mm, and
    the pairs (T, P) clearances themselves (P neighbour pairs of ``graph``, the
    scenario's when not given)."""
    pos = scenario.positioners
    graph = graph or neighbour_graph(pos, scenario.fiducials)
    q = table.sample(times, table.rows_of(pos.ids))
    elbow, tip = forward_kinematics(pos, q)
    clear = pair_clearance(pos, elbow, tip, graph.pairs)
    return clear.min(axis=1, initial=np.inf), clear


def motion_times(scenario: Scenario, table: CommandTable, tol_deg: float = 1e-6
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(N,) first and last times (s) each positioner moves (NaN for one that never
    moves), in scenario order."""
    rows = table.rows_of(scenario.positioners.ids)
    first, last = table.motion_spans(tol_deg)
    return first[rows], last[rows]


def _draw_static(ax, scenario: Scenario) -> None:
    from matplotlib.collections import PatchCollection, PolyCollection
    from matplotlib.patches import Circle

    pos = scenario.positioners
    discs = [Circle(tuple(b), r) for b, r in zip(pos.base, pos.reach, strict=True)]
    ax.add_collection(PatchCollection(discs, facecolor="#1f77b4", alpha=0.05,
                                      edgecolor="#1f77b4", linewidth=0.2,
                                      label="patrol disc (reach of the tip)"))
    if scenario.fiducials.f:
        fids = [Circle(tuple(c), r) for c, r in
                zip(scenario.fiducials.xy, scenario.fiducials.radius, strict=True)]
        ax.add_collection(PatchCollection(fids, facecolor="black", edgecolor="none",
                                          label="fiducial"))
    ax.plot(pos.base[:, 0], pos.base[:, 1], ".", color="0.3", markersize=2, label="base")
    off = np.flatnonzero(pos.disabled)
    if off.size:
        ax.add_collection(PolyCollection(list(capsule_outlines(scenario, scenario.start)[off]),
                                         facecolors="none", edgecolors="k", hatch="////",
                                         linewidths=0.6, label=f"disabled ({off.size})"))
        ax.plot(pos.base[off, 0], pos.base[off, 1], "s", color="k", markersize=3)
    ax.set_aspect("equal")
    pad = float(pos.reach.max(initial=1.0))
    ax.set_xlim(pos.base[:, 0].min() - pad, pos.base[:, 0].max() + pad)
    ax.set_ylim(pos.base[:, 1].min() - pad, pos.base[:, 1].max() + pad)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")


def _arms(scenario: Scenario, q: np.ndarray) -> np.ndarray:
    """(N, 3, 2) polylines base - elbow - tip."""
    elbow, tip = forward_kinematics(scenario.positioners, q)
    return np.stack([scenario.positioners.base, elbow, tip], axis=1)


def plot_field(scenario: Scenario, path: str | Path, end_pose: np.ndarray,
               unreached: dict[int, str], title: str,
               settings: PlotSettings | None = None) -> None:
    """Write an image of the field (PNG, SVG or PDF by the suffix of ``path``): start
    poses grey, ``end_pose`` (N, 2) deg as capsules, targets as crosses, ``unreached``
    (positioner id -> reason) in the reason's colour with labels, and the closest
    approach of two end-pose capsules."""
    fmt = image_format(path)
    figure = _matplotlib()
    from matplotlib.collections import LineCollection, PolyCollection

    st = settings or PlotSettings()
    fig = figure(figsize=st.size_in, dpi=st.dpi)
    ax = fig.add_subplot()
    _draw_static(ax, scenario)
    ids = scenario.positioners.ids
    colour = np.array(["#1f77b4"] * scenario.n, dtype=object)
    reasons: dict[str, list[int]] = {}
    for i, pid in enumerate(ids):
        if int(pid) in unreached:
            reason = unreached[int(pid)]
            colour[i] = REASON_COLOURS.get(reason, "#d62728")
            reasons.setdefault(reason, []).append(i)
    ax.add_collection(LineCollection(list(_arms(scenario, scenario.start)), colors="0.6",
                                     linewidths=0.5, label="start pose"))
    ax.add_collection(PolyCollection(list(capsule_outlines(scenario, end_pose)), facecolors=colour,
                                     edgecolors="none", alpha=0.6,
                                     label="end pose: beta-arm capsule (buffer to scale)"))
    ax.add_collection(LineCollection(list(_arms(scenario, end_pose)[:, :2]), colors=colour,
                                     linewidths=0.8))
    tg = scenario.targets
    ax.plot(tg.xy[:, 0], tg.xy[:, 1], "x", color="k", markersize=3, markeredgewidth=0.6,
            label=f"targets ({tg.m})")
    for reason, rows in sorted(reasons.items()):
        b = scenario.positioners.base[rows]
        ax.plot(b[:, 0], b[:, 1], "o", mfc="none", color=REASON_COLOURS.get(reason, "#d62728"),
                markersize=8, label=f"{reason} ({len(rows)})")
    labelled = [i for rows in reasons.values() for i in rows][:st.label_limit]
    for i in labelled:
        ax.annotate(f"{int(ids[i])}: {unreached[int(ids[i])]}", scenario.positioners.base[i],
                    fontsize=6, xytext=(4, 4), textcoords="offset points")
    if st.label_ids:
        for i, pid in enumerate(ids):
            ax.annotate(str(int(pid)), scenario.positioners.base[i], fontsize=4,
                        ha="center", va="center", color="0.2")
    if st.closest:
        _mark_closest(ax, scenario, end_pose)
    ax.legend(loc="upper right", fontsize=6)
    ax.set_title(title, fontsize=9)
    _save(fig, path, fmt)


def _mark_closest(ax, scenario: Scenario, q: np.ndarray) -> None:
    """A line between the two end-pose capsules that come closest, labelled with their
    clearance (mm; negative: overlap)."""
    graph = neighbour_graph(scenario.positioners, scenario.fiducials)
    if not len(graph.pairs):
        return
    elbow, tip = forward_kinematics(scenario.positioners, q)
    clear = pair_clearance(scenario.positioners, elbow, tip, graph.pairs)
    i, j = graph.pairs[int(np.argmin(clear))]
    mid = np.array([(elbow[i] + tip[i]) / 2, (elbow[j] + tip[j]) / 2])
    ax.plot(mid[:, 0], mid[:, 1], "-", color="#d62728", linewidth=1.2,
            label=f"closest end poses: {int(scenario.positioners.ids[i])} / "
                  f"{int(scenario.positioners.ids[j])}, clearance {clear.min():.3f} mm")


def animate_plan(scenario: Scenario, table: CommandTable, path: str | Path,
                 settings: PlotSettings | None = None) -> int:
    """Write the motion of ``table`` as a GIF (or MP4 with ffmpeg, by suffix);
    returns the number of frames."""
    figure = _matplotlib()
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
    from matplotlib.collections import LineCollection, PolyCollection

    st = settings or PlotSettings()
    suffix = Path(path).suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise OutputError(str(path), "animation must be .gif or .mp4")
    if suffix == ".mp4" and not FFMpegWriter.isAvailable():
        raise OutputError(str(path), "writing .mp4 needs ffmpeg on PATH; write a .gif instead")
    pos = scenario.positioners
    graph = neighbour_graph(pos, scenario.fiducials)
    makespan = table.makespan_s
    frames = int(min(st.max_frames, max(2, np.ceil(makespan * st.fps) + 1)))
    times = np.linspace(0.0, makespan, frames)
    fine = np.linspace(0.0, makespan, max(4 * frames, 200))
    min_clear, _ = clearance_over_time(scenario, table, fine, graph)
    _, clear = clearance_over_time(scenario, table, times, graph)
    q = table.sample(times, table.rows_of(pos.ids))

    fig = figure(figsize=(st.size_in[0], st.size_in[1] * 1.25), dpi=st.animate_dpi)
    ax = fig.add_axes((0.1, 0.3, 0.85, 0.65))
    strip = fig.add_axes((0.1, 0.07, 0.85, 0.15))
    _draw_static(ax, scenario)
    caps = PolyCollection(list(capsule_outlines(scenario, q[0])), edgecolors="none", alpha=0.6)
    arms = LineCollection(list(_arms(scenario, q[0])[:, :2]), colors="0.3", linewidths=0.6)
    ax.add_collection(caps)
    ax.add_collection(arms)
    tg = scenario.targets
    ax.plot(tg.xy[:, 0], tg.xy[:, 1], "x", color="k", markersize=3, markeredgewidth=0.5)
    label = ax.set_title("", fontsize=9)
    strip.plot(fine, min_clear, color="k", linewidth=0.8)
    strip.axhline(st.warn_mm, color="#ff7f0e", linewidth=0.6, linestyle="--")
    worst = fine[np.argsort(min_clear)[:1]]
    strip.plot(worst, min_clear[np.argsort(min_clear)[:1]], "v", color="#d62728",
               label=f"closest {min_clear.min():.3f} mm")
    strip.legend(fontsize=7, loc="upper right")
    strip.set_xlabel("t (s)")
    strip.set_ylabel("min clearance (mm)", fontsize=7)
    strip.set_ylim(min(0.0, float(min_clear.min())) - 0.1,
                   max(2.0, float(np.nanpercentile(min_clear, 95))))
    cursor = strip.axvline(0.0, color="#1f77b4")
    pairs = graph.pairs

    def draw(f: int):
        colour = np.full(pos.n, "#1f77b4", dtype=object)
        near = pairs[clear[f] < st.warn_mm].ravel()
        hit = pairs[clear[f] < 0].ravel()
        colour[near] = "#ff7f0e"
        colour[hit] = "#d62728"
        caps.set_verts(list(capsule_outlines(scenario, q[f])))
        caps.set_facecolor(list(colour))
        arms.set_segments(list(_arms(scenario, q[f])[:, :2]))
        cursor.set_xdata([times[f], times[f]])
        label.set_text(f"{scenario.name}  t = {times[f]:.2f} / {makespan:.2f} s  "
                       f"min clearance {clear[f].min(initial=np.inf):.3f} mm  "
                       f"({len(set(near.tolist()))} positioners within {st.warn_mm:g} mm)")
        return caps, arms, cursor, label

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    writer = PillowWriter(fps=st.fps) if suffix == ".gif" else FFMpegWriter(fps=st.fps)
    out = Path(path)
    tmp = out.with_name(out.name + ".partial" + suffix)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        anim.save(str(tmp), writer=writer, dpi=st.animate_dpi)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return frames


def _save(fig, path: str | Path, fmt: str) -> None:
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format=fmt)
