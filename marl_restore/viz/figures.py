"""Figures and tables written as run artifacts (matplotlib, no display)."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def training_curve(history: list[dict], optimum_weighted: float, path: Path, title: str) -> Path:
    episodes = [h["episode"] for h in history]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax1.plot(episodes, [h["return"] for h in history], lw=0.8, label="episode return")
    ax1.set_ylabel("cumulative reward")
    ax1.legend(loc="lower right")
    ax2.plot(episodes, [h["restored_weighted"] for h in history], lw=0.8, label="end of episode (exploring)")
    checks = [(h["episode"], h["policy_weighted"]) for h in history if h.get("policy_weighted") is not None]
    if checks:
        ax2.plot(*zip(*checks), "o-", ms=3, label="learned policy, no exploration (check)")
    ax2.axhline(optimum_weighted, color="k", ls="--", lw=1, label="optimum")
    ax2.set_xlabel("episode")
    ax2.set_ylabel("weighted restored load (kW)")
    ax2.legend(loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sequence_csv(sequence: list[dict], path: Path) -> Path:
    groups = sorted({g for row in sequence for g in row["actions"]})
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["step", *groups, "executed", "restored_kw", "restored_weighted", "violations"])
        for row in sequence:
            writer.writerow([row["step"], *(row["actions"].get(g, "") for g in groups), row["executed"],
                             f"{row['restored_kw']:.3f}", f"{row['restored_weighted']:.3f}",
                             ";".join(row["violations"])])
    return path


def sequence_plot(sequence: list[dict], available_kw: float, optimum_rated_kw: float, path: Path,
                  title: str) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    steps = [0] + [r["step"] for r in sequence]
    served = [0.0] + [r["restored_kw"] for r in sequence]
    ax.step(steps, served, where="post", label="restored kW (OpenDSS)")
    ax.axhline(available_kw, color="tab:red", ls=":", label="DER capacity")
    ax.axhline(optimum_rated_kw, color="k", ls="--", lw=1, label="optimum (rated kW)")
    for r in sequence:
        ax.annotate("\n".join(a for a in r["actions"].values() if a not in ("no-op", "stay")), (r["step"], r["restored_kw"]),
                    fontsize=6, textcoords="offset points", xytext=(2, -24))
    ax.set_xlabel("step")
    ax.set_ylabel("kW")
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def gap_distribution(gaps: dict[str, list[float]], path: Path, title: str = "") -> Path:
    """Sorted optimality gaps per policy (one line each), so distributions compare at a glance."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, values in gaps.items():
        values = sorted(100 * g for g in values)
        ax.plot([100 * (i + 1) / len(values) for i in range(len(values))], values, marker=".", lw=1, label=name)
    ax.set_xlabel("share of scenarios (%)")
    ax.set_ylabel("gap to the optimum (%)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
