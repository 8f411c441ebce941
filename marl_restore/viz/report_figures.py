"""The report's figures (task=report), like the paper's: training curves over seeds and the restored
load per step of execution. Plain data in, PNG out (matplotlib's Agg backend, no display)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

MASK_COLOURS = {True: "tab:blue", False: "tab:orange"}
SERIES = [("tab:blue", "-"), ("tab:orange", "--"), ("tab:green", "-."), ("tab:purple", (0, (1, 1))),
          ("tab:brown", (0, (5, 1, 1, 1, 1, 1))), ("tab:olive", (0, (3, 3)))]  # red: the generation line


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (the first points average what exists so far)."""
    if window <= 1:
        return values
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def seed_band(curves: list[list[float]], window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(episodes, mean, min, max) over seeds, each seed's curve smoothed first; episodes every seed has."""
    length = min(len(c) for c in curves)
    stacked = np.array([smooth(np.asarray(c[:length], dtype=float), window) for c in curves])
    return np.arange(1, length + 1), stacked.mean(0), stacked.min(0), stacked.max(0)


def training_curves(panels: dict[str, dict[bool, list[list[float]]]], path: Path, title: str) -> Path:
    """One panel per agent set-up ("multi-agent", "single agent"), a line per mask (True: masked) with
    the mean cumulative reward per episode over seeds and a band from the lowest to the highest seed."""
    longest = max((len(c) for p in panels.values() for cs in p.values() for c in cs), default=1)
    window = max(1, longest // 100)
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 3.8), sharey=True, squeeze=False)
    for ax, (name, lines) in zip(axes[0], panels.items()):
        for masked, curves in sorted(lines.items(), reverse=True):
            if not curves:
                continue
            x, mean, low, high = seed_band(curves, window)
            colour = MASK_COLOURS[masked]
            label = f"{'with' if masked else 'without'} mask ({len(curves)} seed{'s' if len(curves) > 1 else ''})"
            ax.plot(x, mean, color=colour, lw=1.2, label=label)
            ax.fill_between(x, low, high, color=colour, alpha=0.25, lw=0)
        ax.set_title(name)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(loc="lower right", fontsize=8)
        else:
            ax.text(0.5, 0.5, "no runs", ha="center", va="center", transform=ax.transAxes)
    axes[0][0].set_ylabel("cumulative reward per episode")
    smoothing = f"; moving average over {window} episodes" if window > 1 else ""
    fig.suptitle(f"{title} (mean over seeds, band: min to max{smoothing})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def execution_plot(series: dict[str, tuple[int, list[float]]], available_kw: float, optimum_rated_kw: float | None,
                   path: Path, title: str, optimum_label: str = "optimum") -> Path:
    """Restored kW (OpenDSS) per execution step, step 0 the post-outage state, one line per policy (a dot
    where its sequence ends; ``series``: label -> (style index, values), so a policy keeps its colour from
    feeder to feeder), against the available generation (and the optimum's rated load)."""
    fig, ax = plt.subplots(figsize=(7.5, 4))
    steps = max(len(v) for _, v in series.values())
    for label, (i, values) in series.items():  # each level held to the last step, and one beyond
        held = list(values) + [values[-1]] * (steps + 1 - len(values))
        colour, style = SERIES[i % len(SERIES)]
        ax.step(range(steps + 1), held, where="post", color=colour, ls=style, lw=1.5, label=label)
        ax.plot(len(values) - 1, values[-1], "o", ms=4, color=colour)
    ax.axhline(available_kw, color="tab:red", ls=":", lw=1.2, label=f"available generation {available_kw:.0f} kW")
    if optimum_rated_kw is not None:
        ax.axhline(optimum_rated_kw, color="k", ls="--", lw=0.8, label=f"{optimum_label}, rated {optimum_rated_kw:.0f} kW")
    ax.set_xlabel("step")
    ax.set_ylabel("restored load (kW)")
    ax.set_ylim(bottom=0)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
