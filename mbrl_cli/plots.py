"""PNG figures logged as artifacts (matplotlib without a screen)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# One summarized cell on a plot: its x (a number, or a label for bars), mean, low, high,
# and each seed's own value.
Point = tuple[Any, float, float, float, list[float]]


def open_loop_error_plot(
    errors: np.ndarray, reward_errors: np.ndarray, what: str, path: Path
) -> Path:
    """Error of open-loop predictions against the horizon k: compounding made visible."""
    ks = np.arange(1, len(errors) + 1)
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.5))
    left.plot(ks, errors, marker=".")
    unit = {"frame": "pixel values in [0, 1]", "state": "observation units",
            "latent": "latent units"}.get(what, "its units")  # fmt: skip
    left.set(xlabel="open-loop step k (model steps from the real start)",
             ylabel=f"{what} MSE ({unit}, squared)", title=f"{what} error vs horizon")  # fmt: skip
    left.set_yscale("log")
    right.plot(ks, reward_errors, marker=".", color="tab:orange")
    right.set(
        xlabel="open-loop step k (model steps from the real start)",
        ylabel="reward MSE (reward units, squared)",
        title="reward error vs horizon",
    )
    for ax in (left, right):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plan_paths_plot(
    candidates: list[np.ndarray],
    chosen: list[np.ndarray],
    real: np.ndarray,
    goal: np.ndarray,
    path: Path,
) -> Path:
    """The lecture's picture: candidate imagined paths (faint), the chosen imagined plans
    (dashed), the path the robot really took (solid) and the goal."""
    fig, ax = plt.subplots(figsize=(5, 5))
    for line in candidates:
        ax.plot(line[:, 0], line[:, 1], color="tab:gray", alpha=0.15, lw=0.8)
    for i, line in enumerate(chosen):
        ax.plot(line[:, 0], line[:, 1], "--", color="tab:orange", lw=1.2,
                label="chosen imagined plan" if i == 0 else None)  # fmt: skip
    ax.plot(real[:, 0], real[:, 1], "-", color="tab:red", lw=2, label="real path")
    ax.plot(real[0, 0], real[0, 1], "o", color="tab:red")
    ax.plot(goal[0], goal[1], "*", color="tab:cyan", ms=16, label="goal")
    ax.set(xlabel="x", ylabel="y", title="imagined plans vs the real path")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def sweep_plot(
    lines: dict[str, list[Point]],
    x_key: str | None,
    y_label: str,
    path: Path,
    title: str,
    target: float | None = None,
) -> Path:
    """Each seed as a dot, the mean over seeds with its bootstrap 95% interval per cell (a
    line per setting of the other keys along a numeric key, or bars), the target a line."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    interval = "mean, 95% bootstrap interval over seeds"
    if x_key is None:
        (points,) = lines.values()
        labels = [str(x) for x, *_ in points]
        means = np.array([p[1] for p in points])
        low = means - np.array([p[2] for p in points])
        high = np.array([p[3] for p in points]) - means
        ax.bar(range(len(points)), means, yerr=[low, high], capsize=4, color="tab:blue",
               alpha=0.6, label=interval)  # fmt: skip
        for i, point in enumerate(points):
            ax.plot([i] * len(point[4]), point[4], "o", color="black", ms=3,
                    label="one seed" if i == 0 else None)  # fmt: skip
        ax.set_xticks(range(len(points)), labels, rotation=20, ha="right", fontsize=7)
    else:
        for label, points in lines.items():
            points = sorted(points, key=lambda p: p[0])
            xs = np.array([p[0] for p in points], dtype=float)
            means = np.array([p[1] for p in points])
            (line,) = ax.plot(xs, means, marker="o", label=f"{label or y_label} ({interval})")
            ax.fill_between(xs, [p[2] for p in points], [p[3] for p in points],
                            color=line.get_color(), alpha=0.2)  # fmt: skip
            for x, point in zip(xs, points, strict=True):
                ax.plot([x] * len(point[4]), point[4], "o", color=line.get_color(), ms=3,
                        alpha=0.6)  # fmt: skip
        ax.set_xlabel(x_key)
    if target is not None:
        ax.axhline(target, ls=":", color="tab:red", label=f"target {target:g}")
    ax.legend(fontsize=7)
    ax.set(ylabel=y_label, title=title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
