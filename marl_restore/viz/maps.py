"""Feeder maps: buses at their coordinates, coloured by microgrid, breakers, ties and DERs marked,
the energized part of a breaker state drawn bold. PNG via matplotlib's Agg backend (no display)."""

from __future__ import annotations

import logging
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import networkx as nx  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from ..grid import RestorationGrid  # noqa: E402

log = logging.getLogger(__name__)

OUTSIDE = "#b0b0b0"  # buses in no microgrid


def bus_positions(grid: RestorationGrid) -> dict[str, tuple[float, float]]:
    """Coordinates from the feeder files; a bus without one (an inserted breaker's load bus) sits at
    its nearest neighbour that has one."""
    pos = dict(grid.bus_coords)
    missing = [b for b in grid.graph if b not in pos]
    for bus in missing:
        near = next((n for n in nx.bfs_tree(grid.graph, bus) if n in grid.bus_coords), None)
        if near is not None:
            pos[bus] = grid.bus_coords[near]
    return pos


def section_microgrid(grid: RestorationGrid) -> dict[int, int]:
    """Section index -> microgrid index: DER sections and the sections behind each breaker."""
    owner = {}
    for m, mg in enumerate(grid.spec.microgrids):
        for der in mg.ders:
            owner[grid.der_section[grid.der_names.index(der)]] = m
        for b in grid.microgrid_breakers[m]:
            owner[grid.breaker_sections[b][1]] = m
    return owner


def _draw_lines(ax, grid, pos, mg_of_bus, state, big: bool) -> None:
    """Every series element as a segment in its microgrid's colour; the energized part bold."""
    colours = plt.get_cmap("tab10").colors
    energized = grid.energized_sections(state) if state is not None else set()
    segments, seg_colour, seg_width = [], [], []
    for u, v in grid.graph.edges:
        if u not in pos or v not in pos:
            continue
        m = mg_of_bus[u] if mg_of_bus[u] is not None else mg_of_bus[v]
        on = state is not None and grid.section_of.get(u) in energized and grid.section_of.get(v) in energized
        colour = colours[m % 10] if m is not None else OUTSIDE
        segments.append((pos[u], pos[v]))
        seg_colour.append(matplotlib.colors.to_rgba(colour, 1.0 if on or state is None else 0.35))
        seg_width.append((2.6 if big else 3.2) if on else (0.8 if big else 1.2))
    ax.add_collection(LineCollection(segments, colors=seg_colour, linewidths=seg_width, zorder=1))
    if big:  # bus dots and labels only where they stay readable
        return
    shown = [b for b in grid.graph if b in pos and not b.endswith("_load")]
    ax.scatter([pos[b][0] for b in shown], [pos[b][1] for b in shown], s=14, zorder=2,
               c=[colours[mg_of_bus[b] % 10] if mg_of_bus[b] is not None else OUTSIDE for b in shown])
    if len(grid.graph) < 60:
        for b in shown:
            ax.annotate(b, pos[b], fontsize=7, xytext=(3, 3), textcoords="offset points")


def _draw_switches_and_ders(ax, grid, pos, state, big: bool) -> None:
    """Breakers (filled when closed), ties, and DERs with their kW."""
    colours = plt.get_cmap("tab10").colors

    def element_xy(element: str) -> tuple[float, float] | None:
        pts = [pos[b] for b in grid.element_buses(element)[:2] if b in pos]
        if not pts:
            return None
        return (sum(p[0] for p in pts) / len(pts), sum(p[1] for p in pts) / len(pts))

    size = 30 if big else 60
    for m, indices in enumerate(grid.microgrid_breakers):
        for b in indices:
            xy = element_xy(grid.breaker_elements[b])
            if xy is not None:
                closed = state is not None and state[b]
                ax.scatter(*xy, marker="s", s=size, zorder=4, edgecolors="black", linewidths=0.8,
                           facecolors=colours[m % 10] if closed else "white")
    for tie in grid.spec.ties:
        xy = element_xy(tie)
        if xy is not None:
            closed = grid.spec.coupling == "networked"
            ax.scatter(*xy, marker="D", s=size * 1.3, zorder=4, edgecolors="black", linewidths=1.0,
                       facecolors="black" if closed else "white")
    for der in grid.spec.ders:
        xy = pos.get(der.bus.split(".")[0])
        if xy is None:
            continue
        m = next(k for k, mg in enumerate(grid.spec.microgrids) if der.name in mg.ders)
        ax.scatter(*xy, marker="^", s=size * 3, zorder=5, edgecolors="black", linewidths=1.0,
                   facecolors=colours[m % 10])
        ax.annotate(f"{der.name} {der.kw:g} kW", xy, fontsize=7 if big else 8, xytext=(5, -10),
                    textcoords="offset points", zorder=6)


def _legend(ax, grid) -> None:
    colours = plt.get_cmap("tab10").colors
    handles = [Line2D([], [], color=colours[m % 10], lw=3,
                      label=f"{mg.name}: {len(mg.breakers)} breakers") for m, mg in enumerate(grid.spec.microgrids)]
    handles += [Line2D([], [], color=OUTSIDE, lw=3, label="outside every microgrid"),
                Line2D([], [], marker="s", ls="", mfc="white", mec="black", label="breaker (filled: closed)"),
                Line2D([], [], marker="D", ls="", mfc="black", mec="black",
                       label=f"tie ({'closed' if grid.spec.coupling == 'networked' else 'open'})"),
                Line2D([], [], marker="^", ls="", mfc="white", mec="black", ms=10, label="DER (grid-forming)")]
    ax.legend(handles=handles, loc="best", fontsize=7, framealpha=0.85)


def draw_feeder_map(grid: RestorationGrid, state=None, path: str | Path = "feeder_map.png", *,
                    title: str | None = None, dpi: int = 110) -> Path:
    """Write the map of ``grid`` to ``path`` (PNG); with a breaker ``state``, its energized part is bold."""
    pos = bus_positions(grid)
    owner = section_microgrid(grid)
    mg_of_bus = {b: owner.get(grid.section_of.get(b, -1)) for b in grid.graph}
    big = len(grid.graph) > 1000
    fig, ax = plt.subplots(figsize=(11, 9) if big else (9, 7.5))
    _draw_lines(ax, grid, pos, mg_of_bus, state, big)
    _draw_switches_and_ders(ax, grid, pos, state, big)
    _legend(ax, grid)
    if title is None:
        title = f"{grid.spec.name}: {len(grid.microgrid_names)} microgrids, {grid.spec.coupling}"
        if state is not None:
            result = grid.evaluate(state)
            title += (f"; energized (bold): {result.restored_rated_kw:.0f} kW rated of "
                      f"{grid.controllable_kw:.0f} kW, {'feasible' if result.feasible else 'infeasible'}")
    ax.set_title(title, fontsize=10)
    ax.set_aspect("equal")
    ax.autoscale()
    if big:  # frame the microgrids; the rest of the feeder stays as grey context
        inside = [pos[b] for b, m in mg_of_bus.items() if m is not None and b in pos]
        xs, ys = [p[0] for p in inside], [p[1] for p in inside]
        pad = 0.08 * max(max(xs) - min(xs), max(ys) - min(ys))
        ax.set_xlim(min(xs) - pad, max(xs) + pad)
        ax.set_ylim(min(ys) - pad, max(ys) + pad)
    ax.set_axis_off()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path
